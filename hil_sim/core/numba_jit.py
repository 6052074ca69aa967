"""`numba_jit`: numba's njit with the bench's on-disk cache, the one place that hands numba
the cache folder (chosen by `hil_sim.core.cachedir`) for the compiled plant
(plant/model/fast.py) and the compiled VCU step (ecu/control/coo_fx_compiled.py)."""
from __future__ import annotations

import os

from hil_sim.core.cachedir import cache_dir


def numba_jit():
    """numba's njit with an on-disk cache (the ``numba`` folder of
    `hil_sim.core.cachedir.cache_dir`; with the cache off, or ``NUMBA_CACHE_DIR`` already set,
    numba's own choice; closure constants are part of numba's cache key, so other parameters
    compile anew). numba is imported here, at the first call."""
    if "NUMBA_CACHE_DIR" not in os.environ:
        folder = cache_dir("numba")
        if folder is not None:
            os.environ["NUMBA_CACHE_DIR"] = str(folder)
    from numba import njit

    return njit(cache=True)
