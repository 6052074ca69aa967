"""The one JSON sanitiser (hil_sim.core.jsonsafe)."""
import json
import math
from pathlib import Path

import numpy as np

from hil_sim.core.jsonsafe import json_default, jsonable


def test_jsonable_replaces_nan_and_inf_at_any_depth():
    value = {"a": math.nan, 1: [math.inf, np.float64(-np.inf), (2.5, np.float32(1.5))],
             "arr": np.array([1.0, np.nan]), "n": np.int64(3), "b": b"\x01\xff", "p": Path("/x")}
    out = jsonable(value)
    assert out == {"a": None, "1": [None, None, [2.5, 1.5]], "arr": [1.0, None], "n": 3,
                   "b": "01ff", "p": "/x"}
    json.dumps(out, allow_nan=False)          # strict JSON


def test_json_default_for_the_encoder():
    text = json.dumps({"n": np.int32(7), "s": {1}, "a": np.arange(2)}, default=json_default)
    assert json.loads(text) == {"n": 7, "s": [1], "a": [0, 1]}
