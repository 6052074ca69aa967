"""Run every shipped scenario (and the controller comparison) through `hil-sim bench`; keep
the headline figures in ``docs/results.toml`` and the README's results tables in step with it.

    python tools/scenario_table.py [--out runs/all] [--jobs 2] [SCENARIO ...]   # print a table
    python tools/scenario_table.py --write [--jobs 2]    # run all, rewrite docs/results.toml + README
    python tools/scenario_table.py --readme              # README tables from docs/results.toml only

The results file is what `tests/bench/test_scenarios.py` holds every run to (within the
tolerances written at its top) and what the README's tables are generated from
(`tests/bench/test_readme_results.py` fails when they drift). Runs are on the virtual clock,
so the same command gives the same figures on the same machine.
"""
from __future__ import annotations

import argparse
import json
import math
import re
import subprocess
import sys
import tomllib
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS_PATH = ROOT / "docs" / "results.toml"
README_PATH = ROOT / "README.md"

# The headline figures (summary.json keys) kept in the results file.
HEADLINE = ("passed", "completed", "max_slip_front", "max_slip_rear", "mean_traction_force_n",
            "fx_tracking_rmse_n", "fx_tracking_steady_rmse_n", "final_speed_kph", "yaw_rate_mse",
            "max_abs_beta_deg", "max_abs_lateral_deviation_m", "cones_hit")

# How close a run must come to the results file: |got - want| <= abs + rel * |want|.
# Virtual-clock runs repeat bit for bit on one machine; the margins are for another machine's
# floating point (libm, numpy, CasADi builds) carried through a closed loop, not for changes
# of behaviour: a retune shows up as a failure and is taken in with --write.
TOLERANCES = {
    "max_slip_front": {"rel": 0.10, "abs": 0.005},
    "max_slip_rear": {"rel": 0.10, "abs": 0.005},
    "mean_traction_force_n": {"rel": 0.02, "abs": 10.0},
    "fx_tracking_rmse_n": {"rel": 0.10, "abs": 5.0},
    "fx_tracking_steady_rmse_n": {"rel": 0.20, "abs": 5.0},
    "final_speed_kph": {"rel": 0.0, "abs": 1.0},
    "yaw_rate_mse": {"rel": 0.15, "abs": 2e-5},
    "max_abs_beta_deg": {"rel": 0.05, "abs": 0.1},
    "max_abs_lateral_deviation_m": {"rel": 0.05, "abs": 0.03},
    "cones_hit": {"rel": 0.0, "abs": 0.0},
}

# The controller comparison (README "Controller comparison"): every controller on these.
COMPARE_CONTROLLERS = ("wosa", "nlmpc", "flc", "smc")
COMPARE_SCENARIOS = ("dlc-high-mu", "dlc-low-mu")

# README rows: (scenario, what it shows, what the dissertation reports); the longitudinal
# rows also say whether the Fx tracking RMSE means anything (not where traction limits Fx).
LONG_ROWS = [
    ("launch-low-mu", "μ 0.3, slip limiting on", "0.49 / 1.07, ≈ 0.25 g, ≈ 50 km/h", False),
    ("launch-low-mu-no-slip-control", "", "2.5 / 5", False),
    ("launch-high-mu", "Fx adjust on", "tracking \"improved significantly\"", True),
    ("launch-high-mu-no-fx-adjust", "", "\"does not track closely\"", True),
    ("split-mu-launch", "", "–", False),
]
LAT_ROWS = [
    ("dlc-high-mu", "TV on", "tracks the reference closely, β ≈ 3°"),
    ("dlc-high-mu-tv-off", "", "deviates from the reference"),
    ("dlc-low-mu", "TV on, limited reference (5.9)", "completed; α_f ≈ 6°, α_r and β ≈ 2.5°"),
    ("dlc-low-mu-unlimited", "TV on, (5.8)", "slip angles ≈ 10°, driver struggles"),
    ("dlc-low-mu-tv-off", "", "cannot keep control"),
    ("iso3888-1", "80 km/h, μ 1, TV on", "–"),
    ("dlc-high-mu-nonlinear-surface", "5.6.5", "fails"),
    ("dlc-high-mu-deadband-surface", "5.6.5, dead band", "–"),
]

class ResultsError(Exception):
    """The results file is missing, malformed or does not cover the shipped scenarios."""


# --------------------------------------------------------------------------- runs

def run_key(scenario: str, controller: str | None) -> str:
    """Results-file key of a run: the scenario, plus ``/controller`` when it is overridden."""
    return scenario if controller is None else f"{scenario}/{controller}"


def all_runs() -> list[tuple[str, str | None]]:
    """(scenario, controller override) of every run the results file holds: each shipped
    scenario as shipped, and the comparison's other controllers on its two lane changes."""
    from hil_sim.scenario import list_scenarios, load_scenario

    runs: list[tuple[str, str | None]] = [(name, None) for name in list_scenarios()]
    for sc in COMPARE_SCENARIOS:
        own = load_scenario(sc).ecu.controller
        runs += [(sc, c) for c in COMPARE_CONTROLLERS if c != own]
    return runs


def run_bench(scenario: str, controller: str | None, out: Path, timeout_s: float = 900.0):
    """`hil-sim bench` on its own channel; returns (exit code, summary dict or {}, stderr)."""
    argv = [sys.executable, "-m", "hil_sim", "bench", "--scenario", scenario, "--out", str(out),
            "--quiet", "--no-plots", "-c", "tab" + uuid.uuid4().hex[:8]]
    if controller is not None:
        argv += ["--controller", controller]
    proc = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, timeout=timeout_s)
    p = out / "summary.json"
    return proc.returncode, (json.loads(p.read_text()) if p.exists() else {}), proc.stderr


def run_all(runs, out: Path, jobs: int):
    def one(run):
        scenario, controller = run
        key = run_key(scenario, controller)
        return key, run_bench(scenario, controller, out / key.replace("/", "--"))

    with ThreadPoolExecutor(max(1, jobs)) as pool:
        return dict(pool.map(one, runs))


# --------------------------------------------------------------------------- results file

def headline(summary: dict) -> dict:
    """The headline figures of a run (None where the metric does not apply)."""
    return {k: summary.get(k) for k in HEADLINE}


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ResultsError(f"non-finite figure {v!r}")
        return repr(float(f"{v:.6g}"))
    raise ResultsError(f"cannot write {v!r} to the results file")


def dump_results(results: dict) -> str:
    """The text of docs/results.toml for {run key: headline dict}."""
    lines = ["# Headline figures of every shipped scenario on the 5-process bench, virtual clock.",
             "# Generated by `python tools/scenario_table.py --write`; do not edit by hand.",
             "# tests/bench/test_scenarios.py runs each and checks it against these figures",
             "# within [tolerance] (|got - want| <= abs + rel * |want|); a metric missing from a",
             "# run does not apply to it (the run must report none). The README's results",
             "# tables are generated from this file (tools/scenario_table.py --readme).", "",
             "[tolerance]"]
    for k, t in TOLERANCES.items():
        lines.append(f"{k} = {{ rel = {_toml_value(float(t['rel']))}, abs = {_toml_value(float(t['abs']))} }}")
    for key in sorted(results):
        lines += ["", f'[runs."{key}"]']
        for k in HEADLINE:
            v = results[key].get(k)
            if v is not None:
                lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"


def load_results(path: Path = RESULTS_PATH) -> tuple[dict, dict]:
    """(tolerances, {run key: headline dict with None for the missing metrics})."""
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ResultsError(f"{path}: no results file (make it with tools/scenario_table.py --write)") from None
    except tomllib.TOMLDecodeError as e:
        raise ResultsError(f"{path}: {e}") from None
    tol, runs = data.get("tolerance", {}), data.get("runs", {})
    for key, r in runs.items():
        unknown = set(r) - set(HEADLINE)
        if unknown:
            raise ResultsError(f"{path}: runs.{key}: unknown figures {sorted(unknown)}")
    return tol, {key: {k: r.get(k) for k in HEADLINE} for key, r in runs.items()}


def differences(got: dict, want: dict, tolerances: dict) -> list[str]:
    """What in a run's headline figures `got` is not within tolerance of `want` (empty: all is)."""
    out = []
    for k in HEADLINE:
        g, w = got.get(k), want.get(k)
        if w is None or g is None:
            if (w is None) != (g is None):
                out.append(f"{k}: {g!r}, expected {w!r}")
            continue
        if isinstance(w, bool) or k not in tolerances:
            if g != w:
                out.append(f"{k}: {g!r}, expected {w!r}")
            continue
        t = tolerances[k]
        allowed = float(t["abs"]) + float(t["rel"]) * abs(float(w))
        if not abs(float(g) - float(w)) <= allowed:
            out.append(f"{k}: {g:.6g}, expected {w:.6g} ± {allowed:.3g}")
    return out


# --------------------------------------------------------------------------- README tables

def _slip(v) -> str:
    return "–" if v is None else f"{v:.3g}" if abs(v) >= 1 else f"{v:.2g}"


def _mse(v) -> str:
    if v is None:
        return "–"
    m, e = f"{v:.2e}".split("e")
    return f"{m}e{int(e)}"


def _yes(v) -> str:
    return "yes" if v else "**no**"


def _long_table(results: dict) -> list[str]:
    rows = ["| run | peak slip F / R (t > 0.5 s) | mean traction | Fx tracking RMSE (settled target) "
            "| final speed | dissertation |", "|---|---|---|---|---|---|"]
    for name, what, dis, tracking in LONG_ROWS:
        r = results[name]
        rmse = ("–" if not tracking or r["fx_tracking_rmse_n"] is None else
                f"{r['fx_tracking_rmse_n']:.0f} N ({r['fx_tracking_steady_rmse_n']:.0f} N)")
        traction = "–" if r["mean_traction_force_n"] is None else f"{r['mean_traction_force_n']:.0f} N"
        label = f"`{name}`" + (f" ({what})" if what else "")
        rows.append(f"| {label} | {_slip(r['max_slip_front'])} / {_slip(r['max_slip_rear'])} | {traction} "
                    f"| {rmse} | {r['final_speed_kph']:.1f} km/h | {dis} |")
    return rows


def _lat_table(results: dict) -> list[str]:
    rows = ["| run | yaw-rate MSE (7.1) | peak β | peak lateral deviation | completed | dissertation |",
            "|---|---|---|---|---|---|"]
    for name, what, dis in LAT_ROWS:
        r = results[name]
        done = _yes(r["completed"]) + ("" if r["cones_hit"] is None else f", {r['cones_hit']} cones")
        label = f"`{name}`" + (f" ({what})" if what else "")
        rows.append(f"| {label} | {_mse(r['yaw_rate_mse'])} | {r['max_abs_beta_deg']:.2f}° "
                    f"| {r['max_abs_lateral_deviation_m']:.2f} m | {done} | {dis} |")
    return rows


def _compare_table(results: dict) -> list[str]:
    def cell(sc, c, k, fmt):
        return fmt(results[run_key(sc, None if c == "wosa" else c)][k])

    rows = ["| | " + " | ".join(c.upper() for c in COMPARE_CONTROLLERS) + " |",
            "|---" * (len(COMPARE_CONTROLLERS) + 1) + "|"]
    for sc in COMPARE_SCENARIOS:
        rows.append(f"| {sc}, yaw-rate MSE | " + " | ".join(cell(sc, c, "yaw_rate_mse", _mse)
                                                           for c in COMPARE_CONTROLLERS) + " |")
    sc = COMPARE_SCENARIOS[-1]
    rows.append(f"| {sc}, peak lateral deviation | " + " | ".join(
        cell(sc, c, "max_abs_lateral_deviation_m", lambda v: f"{v:.2f} m") for c in COMPARE_CONTROLLERS) + " |")
    rows.append(f"| {sc}, peak β | " + " | ".join(
        cell(sc, c, "max_abs_beta_deg", lambda v: f"{v:.2f}°") for c in COMPARE_CONTROLLERS) + " |")
    return rows


TABLES = {"longitudinal": _long_table, "lateral": _lat_table, "compare": _compare_table}
_BLOCK = re.compile(r"(<!-- results:(\w+) begin[^>]*-->\n)(.*?)(<!-- results:\2 end -->)", re.S)


def render_readme(text: str, results: dict) -> str:
    """`text` with every ``<!-- results:NAME begin -->`` ... ``end`` block regenerated."""
    found = set()

    def sub(m):
        name = m.group(2)
        if name not in TABLES:
            raise ResultsError(f"README: unknown results block {name!r}")
        found.add(name)
        try:
            body = TABLES[name](results)
        except KeyError as e:
            raise ResultsError(f"README table {name}: no run {e} in the results file") from None
        return m.group(1) + "\n".join(body) + "\n" + m.group(4)

    out = _BLOCK.sub(sub, text)
    missing = set(TABLES) - found
    if missing:
        raise ResultsError(f"README: no results block for {sorted(missing)}")
    return out


# --------------------------------------------------------------------------- command

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*", help="scenarios to run (default: all shipped)")
    ap.add_argument("--out", default="runs/all", help="run folders go here")
    ap.add_argument("--jobs", type=int, default=2, help="bench runs at a time")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--write", action="store_true",
                      help="run every scenario and the comparison, rewrite docs/results.toml and the README tables")
    mode.add_argument("--readme", action="store_true", help="rewrite the README tables from docs/results.toml")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    try:
        if args.readme:
            _, results = load_results()
            README_PATH.write_text(render_readme(README_PATH.read_text(), results))
            return 0
        if args.write and args.scenarios:
            print("scenario_table: --write runs every scenario; give no names", file=sys.stderr)
            return 2
        runs = all_runs() if args.write else [(s, None) for s in (args.scenarios or
                                                                 [n for n, c in all_runs() if c is None])]
        done = run_all(runs, Path(args.out), args.jobs)
        bad = [f"{k} (exit {rc}: {(err.strip().splitlines() or ['no summary'])[-1]})"
               for k, (rc, s, err) in done.items() if not s or rc not in (0, 1)]
        if bad:
            print("scenario_table: bench failed: " + "; ".join(bad), file=sys.stderr)
            return 3
        if args.write:
            results = {k: headline(s) for k, (rc, s, _) in done.items()}
            text = dump_results(results)
            RESULTS_PATH.write_text(text)
            _, results = load_results()
            README_PATH.write_text(render_readme(README_PATH.read_text(), results))
            failed = [k for k, (rc, _, _) in done.items() if rc != 0]
            print(f"wrote {RESULTS_PATH.relative_to(ROOT)} ({len(results)} runs) and the README tables"
                  + (f"; pass criteria FAILED: {', '.join(failed)}" if failed else ""))
            return 1 if failed else 0
        from hil_sim import metric_registry

        cols = metric_registry.view("scenario_table")
        print("| scenario | " + " | ".join(m.title.replace("|", "\\|") for m in cols) + " |")
        print("|---" * (len(cols) + 1) + "|")
        for key, (_, s, _) in done.items():
            print(f"| {key} | " + " | ".join(m.format(s.get(m.name)) for m in cols) + " |")
        return 0
    except ResultsError as e:
        print(f"scenario_table: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
