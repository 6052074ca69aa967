"""Plant performance benchmark (no bus): `run_benchmark() -> dict`.

Measures (1) the bare integrator step (inlined derivative, Heun RK2, 1 ms) and (2) the full
plant loop of `PlantSim` (driver, inverters, road, sensors-free) on the dlc-high-mu
scenario, with truth evaluation every 10 ms as the process does. The realtime factor is
simulated time / wall time; the requirement is >= 20 (one 1 ms step in < 50 us).
`python -m tools.bench_plant` prints the result.
"""
from __future__ import annotations

import time


def run_benchmark(sim_seconds: float = 5.0, scenario: str = "dlc-high-mu") -> dict:
    from hil_sim.core.dbc import scenarios_dir
    from plant.model.fast import make_stepper
    from plant.model.vehicle import initial_state
    from plant.params import load_params
    from plant.setup import load_setup
    from plant.sim import PlantSim

    p = load_params()
    adv = make_stepper(p)
    n = int(sim_seconds / p.integrator.outer_step_s)
    s = initial_state(p, 33.3)
    u = (0.01, 20.0, 1.0, 20.0, -1.0, 1.0, 1.0, 1.0, 1.0)
    t0 = time.perf_counter()
    for _ in range(n):
        s = adv(s, u, 1)
    raw = time.perf_counter() - t0

    sim = PlantSim(load_setup(scenarios_dir() / f"{scenario}.toml"), params=p)
    t0 = time.perf_counter()
    for _ in range(n // 10):
        tq = sim.driver.pedal_pct / 100.0 * p.driver.pedal_full_force_n * p.tyre.radius_m / 16.0
        sim.set_torque_override(tq, 0.0, tq, 0.0)
        sim.step(10)
        sim.truth()
    full = time.perf_counter() - t0
    sim_t = n * p.integrator.outer_step_s
    return {
        "steps": n,
        "sim_time_s": sim_t,
        "integrator_us_per_step": 1e6 * raw / n,
        "integrator_realtime_factor": sim_t / raw,
        "plant_us_per_step": 1e6 * full / n,
        "plant_realtime_factor": sim_t / full,
        "realtime_factor": sim_t / full,          # the headline figure: the plant loop
        "method": f"{p.integrator.method} x{p.integrator.substeps}, h = {p.integrator.outer_step_s * 1e3:g} ms",
    }


def main() -> int:
    r = run_benchmark()
    print(f"plant benchmark ({r['method']}, {r['steps']} steps):")
    print(f"  integrator only : {r['integrator_us_per_step']:6.1f} us/step  realtime x{r['integrator_realtime_factor']:.1f}")
    print(f"  plant loop      : {r['plant_us_per_step']:6.1f} us/step  realtime x{r['plant_realtime_factor']:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
