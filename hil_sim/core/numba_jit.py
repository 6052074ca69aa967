"""`numba_jit`: numba's njit with the bench's on-disk cache, the one place that picks the cache
directory for the compiled plant (plant/model/fast.py) and the compiled VCU step
(ecu/control/coo_fx_compiled.py)."""
from __future__ import annotations

import os
from pathlib import Path


def numba_jit():
    """numba's njit with an on-disk cache (``$HILSIM_CACHE_DIR/numba`` or numba's own place;
    ``HILSIM_CACHE_DIR=off`` leaves numba's default; closure constants are part of numba's
    cache key, so other parameters compile anew). numba is imported here, at the first call."""
    if "NUMBA_CACHE_DIR" not in os.environ:
        env = os.environ.get("HILSIM_CACHE_DIR")
        if not (env and env.lower() in ("off", "0", "none")):
            base = Path(env) if env else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "eawd-hil-sim"
            os.environ["NUMBA_CACHE_DIR"] = str(base / "numba")
    from numba import njit

    return njit(cache=True)
