"""Run every shipped scenario through `hil-sim bench` and print a markdown table
of the key figures (the README's results tables come from this).

    python tools/scenario_table.py [--out runs/all] [--jobs 2] [SCENARIO ...]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

COLS = [("passed", "pass"), ("max_slip_front", "peak slip F"), ("max_slip_rear", "peak slip R"),
        ("mean_traction_force_n", "mean Fx [N]"), ("fx_tracking_rmse_n", "Fx RMSE [N]"),
        ("fx_tracking_steady_rmse_n", "Fx RMSE settled [N]"),
        ("final_speed_kph", "final [km/h]"), ("max_abs_beta_deg", "peak |beta| [deg]"),
        ("yaw_rate_mse", "yaw MSE"), ("max_abs_lateral_deviation_m", "lat. dev. [m]"),
        ("max_abs_ay_g", "peak |Ay| [g]"), ("cones_hit", "cones"), ("completed", "completed"),
        ("realtime_factor", "RTF")]


def fmt(v):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def main() -> int:
    from hil_sim.scenario import list_scenarios

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*")
    ap.add_argument("--out", default="runs/all")
    ap.add_argument("--jobs", type=int, default=1)
    args = ap.parse_args()
    names = args.scenarios or list_scenarios()
    out = Path(args.out)

    def one(item):
        i, name = item
        run = out / name
        subprocess.run([sys.executable, "-m", "hil_sim", "bench", "--scenario", name, "--out", str(run),
                        "--quiet", "--no-plots", "-c", f"tab{i}"], capture_output=True, text=True, cwd=ROOT)
        p = run / "summary.json"
        return name, json.loads(p.read_text()) if p.exists() else {}

    with ThreadPoolExecutor(args.jobs) as pool:
        rows = list(pool.map(one, enumerate(names)))
    print("| scenario | " + " | ".join(c for _, c in COLS) + " |")
    print("|---" * (len(COLS) + 1) + "|")
    for name, s in rows:
        print(f"| {name} | " + " | ".join(fmt(s.get(k)) for k, _ in COLS) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
