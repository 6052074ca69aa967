"""The campaign's outputs: campaign.csv, campaign.md and the heat map (faults x scenarios)."""
from __future__ import annotations

import csv
from pathlib import Path

from hil_sim.campaign.execute import COLUMNS

OUTCOMES = ("passed", "late or missed", "not safe", "crashed")
COLOURS = {"passed": "#2e7d32", "late or missed": "#f9a825", "not safe": "#c62828", "crashed": "#424242",
           "none": "#ffffff"}


def outcome(row: dict) -> str:
    if row.get("status") not in ("ok",):
        return "crashed"
    if _true(row.get("passed")):
        return "passed"
    if row.get("safe_ok") is False or str(row.get("safe_ok")) == "False":
        return "not safe"
    return "late or missed"


def _true(v) -> bool:
    return v is True or str(v) == "True"


def _cell(v) -> str:
    if isinstance(v, float):
        return f"{v:.3f}".rstrip("0").rstrip(".") if v == v else "nan"
    if v is True:
        return "yes"
    if v is False:
        return "no"
    return "" if v is None else str(v)


def write_csv(rows: list[dict], path: Path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(COLUMNS), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({c: r.get(c, "") for c in COLUMNS})


def write_md(name: str, rows: list[dict], path: Path, wall_s: float | None = None) -> None:
    cols = ("scenario", "controller", "seed", "fault", "dtc", "detected", "detection_ms", "limit_ms", "reaction_ok",
            "safe_ok", "completed", "max_abs_beta_deg", "max_abs_lateral_deviation_m", "passed", "criteria_ok",
            "status", "why")
    n_pass = sum(1 for r in rows if _true(r.get("passed")))
    n_criteria = sum(1 for r in rows if _true(r.get("criteria_ok")))
    lines = [f"# Campaign {name}", "",
             f"{len(rows)} runs, {n_pass} passed, {len(rows) - n_pass} not; "
             f"{n_criteria} met their scenario's [pass] criteria"
             + (f"; wall time {wall_s:.0f} s" if wall_s is not None else "") + ".", "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(_cell(r.get(c, "")).replace("|", "/") for c in cols) + " |")
    path.write_text("\n".join(lines) + "\n")


def write_heatmap(rows: list[dict], path: Path) -> Path:
    """Faults (rows) x scenarios (columns), colour = outcome of the run (the worst over
    controllers and seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    faults = list(dict.fromkeys(r["fault"] for r in rows))
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    order = ("none",) + OUTCOMES
    grid = [[0] * len(scenarios) for _ in faults]
    for r in rows:
        i, j = faults.index(r["fault"]), scenarios.index(r["scenario"])
        grid[i][j] = max(grid[i][j], order.index(outcome(r)))
    fig, ax = plt.subplots(figsize=(2.0 + 1.6 * len(scenarios), 1.2 + 0.28 * len(faults)))
    ax.imshow(grid, cmap=ListedColormap([COLOURS[o] for o in order]), vmin=0, vmax=len(order) - 1, aspect="auto")
    ax.set_xticks(range(len(scenarios)), scenarios, rotation=20, ha="right", fontsize=8)
    ax.set_yticks(range(len(faults)), faults, fontsize=7)
    ax.set_xticks([x - 0.5 for x in range(1, len(scenarios))], minor=True)
    ax.set_yticks([y - 0.5 for y in range(1, len(faults))], minor=True)
    ax.grid(which="minor", color="white", linewidth=1)
    ax.tick_params(which="minor", length=0)
    ax.legend(handles=[Patch(color=COLOURS[o], label=o) for o in OUTCOMES], loc="upper left",
              bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    ax.set_title("fault campaign: outcome per fault and scenario", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
