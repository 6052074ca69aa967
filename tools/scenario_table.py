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

def main() -> int:
    from hil_sim import metric_registry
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
    cols = metric_registry.view("scenario_table")
    print("| scenario | " + " | ".join(m.title.replace("|", "\\|") for m in cols) + " |")
    print("|---" * (len(cols) + 1) + "|")
    for name, s in rows:
        print(f"| {name} | " + " | ".join(m.format(s.get(m.name)) for m in cols) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
