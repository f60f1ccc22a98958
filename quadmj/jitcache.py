"""numba's on-disk cache for compiled code spread over the role modules.

Each role owns its compiled step (the plant its state algebra and drag wrench, the linearizer its finite
differences, the estimator its Kalman stages, the controller its TVLQR law, the sensors their model, the loop
the order of the steps). numba keys a function's cache by its *own* source file only: the compiled loop inlines
the estimator's stages, so editing ``quadmj/estimation/stages.py`` alone would leave a stale loop in the cache.
Here every compiled module of quadmj shares one source stamp — a hash of all of them — so a change to any one
invalidates the cache of every compiled function, and the cache stays valid across modules.

Role modules decorate with :func:`njit` from here (numba's, with ``cache=True`` by default); importing this
module registers the locator before any of them is compiled or loaded, and sets numba's LLVM level to
:data:`OPT_LEVEL` when ``NUMBA_OPT`` is not set (the same loop speed for three quarters of the compile time;
``NUMBA_OPT`` set by the user is kept).
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
from enum import IntEnum
from pathlib import Path

import numba
import numpy as np
from numba.core import caching

__all__ = ["COMPILED", "njit", "group_stamp", "table", "OPT_LEVEL"]

# LLVM's optimization level for quadmj's compiled code (NUMBA_OPT) unless the user has chosen one. Measured on the
# 2-core AMD EPYC, 2026-12-25 (docs/results/performance.md): a cold compile of a first flight takes 143 s of CPU at
# -O1 against 186 s at numba's default -O3, and `quadmj bench --only loop` reads the same at both (loop_ratio
# 1.05-1.09 against 1.07-1.15 in alternated runs, the flights bit for bit the same: no fast-math at any level).
# -O0 is not a choice: numba cannot cache the loop it compiles there (MuJoCo's functions stay dynamic globals).
OPT_LEVEL = 1
if "NUMBA_OPT" not in os.environ:
    os.environ["NUMBA_OPT"] = str(OPT_LEVEL)  # in the environment, so numba's own re-reads of it keep it
    numba.core.config.reload_config()

_ROOT = Path(__file__).resolve().parent

# Every module of quadmj with compiled code, relative to the package (the group that shares one stamp).
COMPILED: tuple[str, ...] = (
    "dense.py",
    "plant/mjc.py",
    "plant/compiled.py",
    "plant/linearize.py",
    "estimation/kalman.py",
    "estimation/pack.py",  # the enums the compiled stages fold in (as faults.py's)
    "estimation/adapt.py",
    "estimation/jacobians.py",
    "estimation/late.py",
    "estimation/stages.py",
    "estimation/rotor_monitor.py",
    "control/riccati.py",
    "control/relaxed_kernel.py",
    "control/tracking.py",
    "sensors.py",
    "flight/loop.py",
    "faults.py",
    "guidance/ipm_algebra.py",
    "guidance/ipm.py",
    "guidance/fast.py",
    "bench.py",  # compiles the filter's two calls per step (bench_filter)
)
_FILES = tuple(str(_ROOT / f) for f in COMPILED)


@functools.lru_cache(maxsize=8)
def _stamp(stats: tuple) -> str:
    h = hashlib.sha256()
    for path in _FILES:
        with open(path, "rb") as f:
            h.update(path.encode())
            h.update(f.read())
    return h.hexdigest()


def group_stamp() -> str:
    """Hash of every compiled module's source (re-read when any file's size or modification time changes)."""
    stats = tuple((os.stat(p).st_mtime_ns, os.stat(p).st_size) for p in _FILES)
    return _stamp(stats)


class _GroupMixin:
    """A locator whose source stamp is the whole group's for quadmj's compiled modules."""

    @classmethod
    def from_function(cls, py_func, py_file):  # noqa: D102 - numba's locator protocol
        if os.path.realpath(py_file) not in _REAL:
            return None
        return super().from_function(py_func, py_file)

    def get_source_stamp(self):  # noqa: D102
        return group_stamp()


class _GroupUserProvided(_GroupMixin, caching.UserProvidedCacheLocator):
    """``NUMBA_CACHE_DIR`` set: the user's folder, the group's stamp."""


class _GroupInTree(_GroupMixin, caching.InTreeCacheLocator):
    """The package's own ``__pycache__``, the group's stamp."""


class _GroupUserWide(_GroupMixin, caching.UserWideCacheLocator):
    """A read-only install: the user-wide cache folder, the group's stamp."""


_REAL = {os.path.realpath(p) for p in _FILES}

_load_index = caching.IndexDataCacheFile._load_index


def _load_index_tolerant(self):
    """The index loader of numba, for which an index that cannot be unpickled is an empty one (then rewritten).

    numba checks the source stamp only after unpickling the index, and the index pickles the compiled signatures'
    types: an index written by code that had a type this code no longer has (a renamed record of a pack) raised
    ``AttributeError`` on import instead of recompiling.
    """
    try:
        return _load_index(self)
    except (AttributeError, ImportError, EOFError, pickle.UnpicklingError, TypeError, ValueError):
        return {}


caching.IndexDataCacheFile._load_index = _load_index_tolerant
_LOCATORS = [_GroupUserProvided, _GroupInTree, _GroupUserWide]
for _cls in reversed(_LOCATORS):
    if _cls not in caching.CacheImpl._locator_classes:
        caching.CacheImpl._locator_classes.insert(0, _cls)


def table(names: type[IntEnum], dtype: type, **values: float) -> np.ndarray:
    """The settings array a pack hands to compiled code, built by name from its table ``names``.

    Compiled code reads it as ``arr[Names.FIELD]`` (numba folds the enum member to a constant), so a setting
    has one name on both sides and no position is written twice. Every member must be given, and only members.

    Raises
    ------
    ValueError
        Naming the missing or unknown fields (a programming error, not a user's).
    """
    want = {m.name.lower() for m in names}
    missing, unknown = sorted(want - values.keys()), sorted(values.keys() - want)
    if missing or unknown:
        raise ValueError(f"{names.__name__}: missing {missing}, unknown {unknown}")
    out = np.empty(len(names), dtype=dtype)
    for m in names:
        out[m] = values[m.name.lower()]
    return out


def njit(*args, **kwargs):
    """Numba's ``njit`` with ``cache=True`` unless told otherwise (the group's stamp keeps it valid)."""
    kwargs.setdefault("cache", True)
    return numba.njit(*args, **kwargs)
