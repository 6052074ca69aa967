"""Bench tests: the fuzzy lookup tables are compiled once, before the first bench starts.

The VCU compiles its fuzzy rule sets with scikit-fuzzy at start-up unless the tables are in
the cache (``HILSIM_CACHE_DIR``, by content hash). In a fresh environment the first bench
would spend that compile inside its start-up, where the bench's wall-time limit counts it;
building the tables here first makes every bench test time the bench alone.
"""
from __future__ import annotations

import pytest

from ecu.control.fuzzy import load_table, shipped_rule_sets


@pytest.fixture(scope="session", autouse=True)
def fuzzy_tables_cached():
    for name in shipped_rule_sets():
        load_table(name)
