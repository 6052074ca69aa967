"""The bottom layer of the bench: what ECUs, plant, bus and bench orchestration share.

Imports only the standard library and third-party packages (never `ecu`, `plant`,
`tools` or the rest of `hil_sim`; an import-linter contract in pyproject.toml keeps
it so). One job per module:

- `hil_sim.core.dbc`: where the DBC and scenarios live, `load_dbc`, message attributes
  (E2E data ID, cycle time, signal start values);
- `hil_sim.core.e2e`: AUTOSAR E2E profile 1 protect/check (CRC-8 SAE J1850, alive counter);
- `hil_sim.core.codec`: `FrameCodec`, payload <-> physical values of one DBC message;
- `hil_sim.core.tx`: `TxLayer`, cyclic sending with start values, ranges, counters, CRC;
- `hil_sim.core.clock`: virtual (hilsim barrier) and wall clocks, `BusLostError`;
- `hil_sim.core.busargs`: python-can bus arguments and opening the bus they name;
- `hil_sim.core.faults`: the fault grammar (`FaultSpec`);
- `hil_sim.core.frames`: SocketCAN ID word and flags, the CAN FD length table, `IdFilter`, `FilterSet` and the one filter-text parser (comma lists, channel groups);
- `hil_sim.core.exitcodes`: the one exit-status scheme (0 ok, 1 check failed, 2 bad input,
  3 bench/tool failure, 4 stopped by signal);
- `hil_sim.core.process`: the process/command skeleton (`run_main`, `CommandError`,
  one-line errors, SIGTERM/SIGINT);
- `hil_sim.core.jsonsafe`: the one JSON sanitiser (NaN/inf as null, numpy values);
- `hil_sim.core.cachedir`: the one rule for the bench's cache folder (``HILSIM_CACHE_DIR``,
  ``off``, XDG), used by the fuzzy tables and `numba_jit`;
- `hil_sim.core.numba_jit`: numba's njit with the bench's on-disk cache (the compiled plant
  and VCU step);
- `hil_sim.core.config`: the typed-config mechanism (TOML -> frozen msgspec structs; unknown
  keys, wrong types, NaN/inf, out-of-range values refused with the key path in one line).
"""
