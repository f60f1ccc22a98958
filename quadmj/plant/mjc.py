"""MuJoCo's C API for compiled code: the few functions the hot loop calls, callable from numba.

The Python bindings cost about a microsecond per call and hold the GIL; a control step makes some
forty of them. Here the same shared library the bindings loaded (``mujoco/libmujoco.so.*``) is made
visible to LLVM and each function is declared as a numba external function, so compiled code (the role
modules listed in :mod:`quadmj.jitcache`) calls MuJoCo directly, with cached machine code (symbols are
resolved by name when a cached kernel loads, so ASLR does not matter).

Pointers are passed as integers: ``model._address`` / ``data._address`` for ``mjModel*`` / ``mjData*``
and ``array.ctypes.data`` for ``mjtNum*`` (C-contiguous float64). The caller keeps the Python
objects alive for as long as the kernel runs.
"""

from __future__ import annotations

import ctypes
import glob
import os
import threading
from collections.abc import Iterator
from contextlib import contextmanager

import llvmlite.binding as llvm
import mujoco
from numba import types

__all__ = [
    "LIBRARY",
    "mj_step",
    "mj_forward",
    "mj_forwardSkip",
    "mj_Euler",
    "mj_implicit",
    "mjd_transitionFD",
    "mj_inverse",
    "mj_kinematics",
    "mj_comPos",
    "mj_comVel",
    "mj_passive",
    "mj_rne",
    "mj_solveM",
    "mj_differentiatePos",
    "mj_integratePos",
    "STAGE_VEL",
    "timers_off",
    "timers_enabled",
]


def _library() -> str:
    """Path of the libmujoco shared object shipped next to the bindings (the one they link)."""
    pkg = os.path.dirname(mujoco.__file__)
    found = sorted(glob.glob(os.path.join(pkg, f"libmujoco.so.{mujoco.__version__}")))
    found = found or sorted(glob.glob(os.path.join(pkg, "libmujoco.so*")))
    if not found:
        raise ImportError(f"no libmujoco shared library next to the mujoco bindings in {pkg}")
    return found[0]


LIBRARY = _library()
# dlopen of an already loaded path returns the same handle: one MuJoCo, shared with the bindings.
llvm.load_library_permanently(LIBRARY)

_p = types.intp  # mjModel*, mjData*, mjtNum* as addresses
_f = types.float64
_i = types.intc
_void = types.void

mj_step = types.ExternalFunction("mj_step", _void(_p, _p))
mj_forward = types.ExternalFunction("mj_forward", _void(_p, _p))
mj_forwardSkip = types.ExternalFunction("mj_forwardSkip", _void(_p, _p, _i, _i))
mj_Euler = types.ExternalFunction("mj_Euler", _void(_p, _p))
mj_implicit = types.ExternalFunction("mj_implicit", _void(_p, _p))
# void mjd_transitionFD(m, d, mjtNum eps, mjtBool flg_centered, mjtNum* A, mjtNum* B, mjtNum* C, mjtNum* D)
mjd_transitionFD = types.ExternalFunction("mjd_transitionFD", _void(_p, _p, _f, types.uint8, _p, _p, _p, _p))
mj_inverse = types.ExternalFunction("mj_inverse", _void(_p, _p))
# The stages of mj_inverse that qfrc_inverse depends on in a model without constraints, tendons or flexes
# (quadmj.plant.compiled.inverse_rows): the kinematics, the CoM-based quantities and velocities, the passive forces
# and the recursive Newton-Euler pass; void mj_rne(m, d, int flg_acc, mjtNum* result).
mj_kinematics = types.ExternalFunction("mj_kinematics", _void(_p, _p))
mj_comPos = types.ExternalFunction("mj_comPos", _void(_p, _p))
mj_comVel = types.ExternalFunction("mj_comVel", _void(_p, _p))
mj_passive = types.ExternalFunction("mj_passive", _void(_p, _p))
mj_rne = types.ExternalFunction("mj_rne", _void(_p, _p, _i, _p))
# void mj_solveM(m, d, mjtNum* x, const mjtNum* y, int n)
mj_solveM = types.ExternalFunction("mj_solveM", _void(_p, _p, _p, _p, _i))
# void mj_differentiatePos(m, mjtNum* qvel, mjtNum dt, const mjtNum* qpos1, const mjtNum* qpos2)
mj_differentiatePos = types.ExternalFunction("mj_differentiatePos", _void(_p, _p, _f, _p, _p))
# void mj_integratePos(m, mjtNum* qpos, const mjtNum* qvel, mjtNum dt)
mj_integratePos = types.ExternalFunction("mj_integratePos", _void(_p, _p, _p, _f))

STAGE_VEL = int(mujoco.mjtStage.mjSTAGE_VEL)

# ---------------------------------------------------------------------- MuJoCo's profiling timers
# The Python bindings install ``mjcb_time`` (a clock read for every stage timer in ``mjData.timer``). On a
# one-body model those clock reads are about a quarter of a step and of ``mjd_transitionFD`` (measured by
# ``quadmj bench``: ``mujoco_us_timers_on``). quadmj never reads ``mjData.timer``, so a flight switches the
# callback off while it runs and restores it afterwards.
_time_cb = ctypes.c_void_p.in_dll(ctypes.CDLL(LIBRARY), "mjcb_time")
_lock = threading.Lock()
_depth = 0
_saved: int | None = None


def timers_enabled() -> bool:
    """Whether MuJoCo's profiling timer callback ``mjcb_time`` is installed."""
    return bool(_time_cb.value)


@contextmanager
def timers_off() -> Iterator[None]:
    """Run a block with MuJoCo's profiling timers off (``mjcb_time = NULL``); re-entrant and thread-safe.

    Physics is unchanged: the callback only feeds ``mjData.timer`` statistics.
    """
    global _depth, _saved
    with _lock:
        if _depth == 0:
            _saved = _time_cb.value
            _time_cb.value = None
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                _time_cb.value = _saved
