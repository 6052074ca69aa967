"""Speed of the compiled fuzzy lookup tables against skfuzzy's own inference.

``python -m tools.bench_fuzzy`` prints, per shipped rule set, the mean time per
call of `FuzzyRuleSet.infer_skfuzzy` and of the compiled `LookupTable`, and
the speed-up. `run_benchmark()` returns the same numbers as a dict.
"""
from __future__ import annotations

import time

import numpy as np

from ecu.control.fuzzy import FUZZY_DIR, load_rule_set, shipped_rule_sets


def _time_per_call(fn, xs) -> float:
    t0 = time.perf_counter()
    for x in xs:
        fn(*x)
    return (time.perf_counter() - t0) / len(xs)


def run_benchmark(n_skfuzzy: int = 50, n_lut: int = 5000, names: list[str] | None = None,
                  verbose: bool = True) -> dict:
    """{name: {"skfuzzy_s": t, "lut_s": t, "speedup": x}} per rule set."""
    rng = np.random.default_rng(0)
    results = {}
    for name in names or shipped_rule_sets():
        rs = load_rule_set(FUZZY_DIR / f"{name}.toml")
        lut = rs.compile()
        def points(n):
            cols = [rng.uniform(v.lo, v.hi, n) for v in rs.inputs]
            return [tuple(float(c[i]) for c in cols) for i in range(n)]
        t_sk = _time_per_call(rs.infer_skfuzzy, points(n_skfuzzy))
        t_lut = _time_per_call(lut, points(n_lut))
        results[name] = {"skfuzzy_s": t_sk, "lut_s": t_lut, "speedup": t_sk / t_lut}
        if verbose:
            print(f"{name:16s} skfuzzy {t_sk * 1e3:8.3f} ms/call   LUT {t_lut * 1e6:7.2f} us/call   "
                  f"speed-up {t_sk / t_lut:8.0f}x")
    return results


if __name__ == "__main__":
    run_benchmark()
