"""Plot selection and comparison figures: the right files, each a figure with its data drawn."""
from __future__ import annotations

import pytest

from hil_sim.plots import bar_chart, make_plots, overlay_plots
from hil_sim.recording import read_recording

from pngcheck import assert_plotted, cycle_colours_drawn, read_png
from recsynth import SCENARIO_PATH, write_synthetic


def test_auto_picks_lateral_set_for_steering_scenario(tmp_path):
    scen = {**SCENARIO_PATH, "driver": {"longitudinal": {"mode": "speed", "speed_kph": 72.0},
                                        "lateral": {"mode": "path", "path": "dlc-120"}}}
    rec = read_recording(write_synthetic(tmp_path / "lat.mcap", scenario=scen))
    files = make_plots(rec, tmp_path / "png")
    names = {f.name for f in files}
    assert names == {"lat_yaw_rate.png", "lat_path.png", "lat_slip_angles.png", "lat_mz_ftv.png",
                     "lat_tv_torques.png", "lat_ay.png"}
    for f in files:
        assert_plotted(f, min_width=1000)                 # 10 in at 110 dpi, data lines drawn
    # an empty figure of the same size shows no data: the check can fail
    from matplotlib.figure import Figure
    blank = tmp_path / "blank.png"
    fig = Figure(figsize=(10, 3))
    fig.subplots().set_xlabel("t [s]")
    fig.savefig(blank, dpi=110)
    assert cycle_colours_drawn(blank) == set()
    with pytest.raises(ValueError, match="plot kind"):
        make_plots(rec, tmp_path / "png", kind="nonsense")


def test_overlays_and_bar_chart(tmp_path):
    rec = read_recording(write_synthetic(tmp_path / "a.mcap"))
    files = overlay_plots([("wosa", rec), ("smc", rec)], tmp_path / "cmp")
    assert [f.name for f in files] == ["overlay_yaw_rate.png", "overlay_beta.png", "overlay_ay.png",
                                       "overlay_vy.png"]
    table = [{"scenario": "dlc-high-mu", "controller": "wosa", "yaw_rate_mse": 1e-3},
             {"scenario": "dlc-high-mu", "controller": "smc", "yaw_rate_mse": None},
             {"scenario": "dlc-low-mu", "controller": "wosa", "yaw_rate_mse": 2e-3}]
    for f in files:
        assert_plotted(f, min_width=1000)
    out = bar_chart(table, "yaw_rate_mse", tmp_path / "cmp" / "mse.png")
    assert cycle_colours_drawn(out) == {0}          # one bar colour: wosa (smc has no value: "n/a")
    two = bar_chart({"a": 1.0, "b": 2.0}, "x", tmp_path / "b.png")
    assert cycle_colours_drawn(two) == {0, 1}        # one colour per bar
    img = read_png(two)
    assert img.shape[1] >= 600                      # at least 6 in at 110 dpi
    # controller -> summary dict, as hil_sim.compare passes it
    summaries = {"wosa": {"scenario": "dlc", "controller": "wosa", "yaw_rate_mse": 1e-3},
                 "smc": {"scenario": "dlc", "controller": "smc", "yaw_rate_mse": None}}
    assert cycle_colours_drawn(bar_chart(summaries, "yaw_rate_mse", tmp_path / "c.png")) == {0}
    from hil_sim.plots import _rows
    assert [r["yaw_rate_mse"] for r in _rows(summaries)] == [1e-3, None]
    files = overlay_plots([("wosa", rec)], tmp_path / "cmp", prefix="dlc-high-mu")
    assert files[0].name == "dlc-high-mu-overlay_yaw_rate.png"
