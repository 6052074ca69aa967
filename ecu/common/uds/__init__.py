"""UDS (ISO 14229-1) diagnostics of the ECUs on ISO-TP (ISO 15765-2).

`tables` reads ``ecu/data/uds.toml``; `server` is the protocol (bytes in, bytes
out); `transport` the ISO-TP link on can-isotp; `node` puts both into an ECU's
runtime (`attach_uds`).
"""
