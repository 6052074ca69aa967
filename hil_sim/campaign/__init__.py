"""Fault campaigns and the ``hil_bench`` pytest fixture's engine (issue 11 items 4-7).

- `runs`: run one bench through the bench package's Python API (`run_bench`) and read it back
  (`BenchRun`: summary, events, decoded signals, truth, trace hash);
- `expect`: expectations from the fault reaction table and the assertion helpers;
- `matrix`: the campaign matrix file (TOML) -> the list of runs (`Job`);
- `execute`: the local and Dask executors (every run isolated in its own process and folder);
- `report`: campaign.csv, campaign.md and the heat map;
- `command`: ``hil-sim campaign``.
"""
