"""eAWD vehicle plant (replaces CarSim): vehicle body, tyres, two eAWD units, sensors, driver,
road; `python -m plant --scenario NAME` runs it as a clocked participant of the bench.

- plant/data/vehicle.toml, plant/params.py: the one parameter file and its loader
- plant/model/: pure models (tyre.py, body.py, eawd.py, road.py, vehicle.py = composition;
  fast.py = the same derivative inlined for speed)
- plant/integrator.py: fixed-step Heun RK2 on the 1 ms grid (choice and checks there)
- plant/sim.py: PlantSim, the plant loop without I/O; plant/driver.py, plant/paths.py,
  plant/sensors.py, plant/inverter.py
- plant/io.py, plant/process.py: the CAN side and the process; plant/truth.py: TRUTH_FIELDS
- the plant benchmark is tools/bench_plant.py (not part of the plant)
"""
