"""`numba_jit`: numba's njit with the bench's on-disk cache, the one place that hands numba
the cache folder (chosen by `hil_sim.core.cachedir`) for the compiled plant
(plant/model/fast.py) and the compiled VCU step (ecu/control/coo_fx_compiled.py); and whether
this process declared that it runs numba's code anyway (`set_numba_host`, `numba_host`)."""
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


_HOST = [False]          # set_numba_host's declaration, False until a host makes it


def set_numba_host(on: bool) -> bool:
    """Declare (``on``) or withdraw that this process runs numba-compiled code anyway: the
    in-process bench (and so the campaign's forks, which run it) when the plant's compiled
    path is on. Optional compiled steps of other parts (the VCU's CooFx,
    ecu/control/coo_fx_compiled.py) then cost no numba start-up of their own, so they are
    on by default. Made by the host before any node starts, so it never depends on which
    module imported numba first. Returns the previous declaration (to restore it)."""
    old = _HOST[0]
    _HOST[0] = bool(on)
    return old


def numba_host() -> bool:
    """`set_numba_host`'s declaration for this process (False when none was made)."""
    return _HOST[0]
