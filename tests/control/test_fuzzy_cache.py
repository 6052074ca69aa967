"""The on-disk cache of compiled fuzzy tables returns exactly what skfuzzy compiles,
and a changed rule file is recompiled, never served stale."""
import numpy as np

from ecu.control import fuzzy


def test_cache_hit_equals_fresh_compile_and_change_invalidates(tmp_path, monkeypatch):
    monkeypatch.setenv("HILSIM_CACHE_DIR", str(tmp_path / "cache"))
    src = fuzzy.FUZZY_DIR / "split_ax.toml"
    rule = tmp_path / "split_ax.toml"
    rule.write_text(src.read_text())
    fresh = fuzzy.load_rule_set(rule).compile(41)
    first = fuzzy.compile_cached(rule, 41)             # compiles and stores
    assert len(list((tmp_path / "cache" / "fuzzy").glob("*.npz"))) == 1
    second = fuzzy.compile_cached(rule, 41)            # served from the cache
    np.testing.assert_array_equal(first.values, fresh.values)
    np.testing.assert_array_equal(second.values, fresh.values)
    np.testing.assert_array_equal(second.grids[0], fresh.grids[0])
    # change the rules: a new key, so a new compilation with different values
    text = rule.read_text()
    rule.write_text(text.replace('universe = [0.3', 'universe = [0.25', 1) if 'universe = [0.3' in text
                    else text + "\n# changed\n")
    third = fuzzy.compile_cached(rule, 41)
    assert len(list((tmp_path / "cache" / "fuzzy").glob("*.npz"))) == 2
    np.testing.assert_array_equal(third.values, fuzzy.load_rule_set(rule).compile(41).values)


def test_cache_can_be_disabled(tmp_path, monkeypatch):
    monkeypatch.setenv("HILSIM_CACHE_DIR", "off")
    assert fuzzy.cache_dir() is None
    table = fuzzy.compile_cached(fuzzy.FUZZY_DIR / "split_ax.toml", 21)
    assert table.values.shape == (21,)


def test_a_cache_hit_loads_no_scikit_fuzzy_and_a_gap_is_never_cached(tmp_path, monkeypatch):
    """The coverage check runs when a table is compiled (then cached); a cache hit of the same
    content skips it and so never imports scikit-fuzzy (half a second of every ECU start). A
    rule set whose sets leave a gap is refused whether a cache is there or not."""
    import os
    import subprocess
    import sys

    import pytest

    env = dict(os.environ, HILSIM_CACHE_DIR=str(tmp_path / "cache"))
    code = ("import sys; from ecu.control.fuzzy import load_table; load_table('split_ax'); "
            "print('skfuzzy' in sys.modules)")
    run = lambda: subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                 check=True).stdout.strip()
    assert run() == "True"           # compiled: scikit-fuzzy's inference and the coverage check
    assert run() == "False"          # the cached table: no scikit-fuzzy at all
    gap = tmp_path / "gap.toml"
    text = (fuzzy.FUZZY_DIR / "split_ax.toml").read_text()
    gap.write_text(text.replace("universe = [-8.0, 8.0]", "universe = [-80.0, 80.0]", 1))
    monkeypatch.setenv("HILSIM_CACHE_DIR", str(tmp_path / "cache"))
    for _ in range(2):               # the first call must not have cached it for the second
        with pytest.raises(fuzzy.FuzzyDefinitionError, match="no set covers"):
            fuzzy.compile_cached(gap, 21)
    assert not list((tmp_path / "cache").glob("**/gap-*.npz"))
