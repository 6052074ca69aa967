"""What the ECUs share (docs/design.md §5 "ECU runtime"), one job per module:

(E2E, the frame codec, the TX layer and the clocks are in the bottom layer
`hil_sim.core`, shared with the plant and the bench.)

- `ecu.common.rx`: RX supervision (timeouts, E2E and counter checks, debounce);
- `ecu.common.dtc`: fault memory; `ecu.common.modes`: normal/degraded/safe with reasons;
- `ecu.common.diagnostics`: RX status -> DTCs and mode requests;
- `ecu.common.runtime`: periodic tasks, RX before tasks, task timing, events;
- `ecu.common.process`: command line, bus, clock and exit codes of an ECU process.
"""
