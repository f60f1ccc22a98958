"""Signals that end a run: SIGTERM and SIGHUP end it the way Ctrl-C (SIGINT) does, and never tear its write-up.

``kill``, systemd, containers and job schedulers send SIGTERM; a closed terminal sends SIGHUP. Python's own
disposition for them ends the process at once, with no ``metrics.json`` and ``meta.json`` left ``running``.
With :func:`install` (the CLI's ``main``) or :func:`handled` (the Python API), each raises
:class:`~quadmj.errors.Terminated` in the main thread — a :class:`KeyboardInterrupt`, so every path that
finalizes a run on Ctrl-C finalizes it on these — and SIGINT raises :class:`KeyboardInterrupt` as before.

Two rules keep a run's write-up whole, whatever the instant of the signal:

- **One signal ends a run.** Once one has been raised, later ones (a second ``kill``, systemd's repeat) are
  noted and not raised: the flight's ``except`` clause has begun writing the run up, and a second
  exception there would leave ``meta.json`` ``running``.
- **A signal is not lost in a callback.** One that lands where an exception would be printed and dropped
  (numba's LLVM object-cache hook, a ctypes callback; the import system's module-lock weakref callback; a
  finalizer) is sent again 10 ms later, when the callback is over.
- **A deferred block is not entered by a signal.** :func:`deferred` holds a signal that arrives inside it
  (an atomic file's write and rename, the recording) until the block ends, then raises it: no stray
  ``.tmp`` file, no half-written ``flight.rrd``.

A disposition the process was started with as *ignored* (``nohup``'s SIGHUP, a background job's SIGINT) is
left ignored. Outside the main thread nothing is installed (Python runs handlers in the main thread only) and
:func:`deferred` does nothing.
"""

from __future__ import annotations

import contextlib
import functools
import os
import signal
import threading
from collections.abc import Callable, Iterator

from quadmj.errors import Terminated

__all__ = ["TERMINATING", "install", "handled", "handling", "deferred", "received", "exception_for", "reset"]

RESEND_S = 0.01  # a signal that landed in a foreign callback is sent again this much later [s]

# The signals that end a run with status "terminated" (SIGINT ends it with "interrupted").
TERMINATING: tuple[int, ...] = (signal.SIGTERM, signal.SIGHUP)
_HANDLED: tuple[int, ...] = (signal.SIGINT, *TERMINATING)


class _State:
    """What this process's handler has seen (main-thread only, so no lock)."""

    def __init__(self) -> None:
        self.received: int | None = None  # the first signal handled
        self.raised = False  # an exception for a signal has been raised: later signals are noted only
        self.pending: int | None = None  # a signal held by a deferred block
        self.depth = 0  # deferred blocks entered (nested)


_STATE = _State()


def exception_for(signum: int) -> KeyboardInterrupt:
    """The exception a signal raises: :class:`KeyboardInterrupt` for SIGINT, else :class:`Terminated`."""
    return KeyboardInterrupt() if signum == signal.SIGINT else Terminated(signum)


def _in_foreign_callback(frame) -> bool:
    """Whether ``frame`` is in a callback whose exceptions its caller prints as "Exception ignored" and drops.

    numba's LLVM object-cache hook (llvmlite's ``_raw_object_cache_notify``, run through ctypes while the compiled
    loop's functions are loaded or compiled), the import system's module-lock weakref callback (``cb`` in
    ``importlib._bootstrap``) and finalizers (``__del__``): the frame itself, or any frame below one of them.
    """
    frame = _interrupted(frame)
    if frame is None:
        return False
    if str(frame.f_globals.get("__name__", "")).startswith("llvmlite"):
        return True
    # The frame itself or any frame it was called from: an exception raised deep inside a finalizer still ends at
    # the finalizer's boundary (a SIGTERM in numba's event code, under llvmlite's ObjectRef.__del__, was printed
    # as "Exception ignored" with its traceback and dropped).
    f = frame
    while f is not None:
        mod, name = str(f.f_globals.get("__name__", "")), f.f_code.co_name
        if name == "__del__" or (mod == "importlib._bootstrap" and name == "cb") or (
                mod.startswith("llvmlite") and name.startswith("_raw_object_cache")):  # fmt: skip
            return True
        f = f.f_back
    return False


def _interrupted(frame):
    """The frame a signal interrupted, seen past this handler's own frames.

    A re-sent signal can land while the handler that re-sends it is still running (starting the timer's thread
    waits on it: more than :data:`RESEND_S` on a loaded machine); raised there, it would be raised inside the
    foreign callback the first one landed in. It is judged by the frame the outermost handler interrupted.
    """
    f = frame
    while f is not None:
        if f.f_code is _handler.__code__:
            frame = f.f_back
        f = f.f_back
    return frame


def _handler(signum: int, frame) -> None:
    st = _STATE
    if st.received is None:
        st.received = signum
    if st.raised:
        return  # the run is being written up already: a second exception would tear it
    if st.depth > 0:
        if st.pending is None:
            st.pending = signum
        return
    if _in_foreign_callback(frame):
        # Raised here it would be swallowed and the run would fly on: the signal again once the callback is over.
        threading.Timer(RESEND_S, os.kill, (os.getpid(), signum)).start()
        return
    st.raised = True
    raise exception_for(signum)


def _main() -> bool:
    return threading.current_thread() is threading.main_thread()


def install() -> dict[int, object]:
    """Install the handler for SIGINT, SIGTERM and SIGHUP (each not ignored already); the old dispositions.

    Returns
    -------
    dict
        ``{signum: previous handler}`` of the signals changed (empty outside the main thread).
    """
    old: dict[int, object] = {}
    if not _main():
        return old
    for s in _HANDLED:
        prev = signal.getsignal(s)
        if prev == signal.SIG_IGN or prev is _handler:
            continue  # nohup's SIGHUP, a background job's SIGINT: the caller's choice stays
        old[s] = signal.signal(s, _handler)
    return old


def reset() -> None:
    """Forget the signals seen (a new run may be ended by the next one)."""
    global _STATE
    _STATE = _State()


@contextlib.contextmanager
def handled() -> Iterator[None]:
    """The handler installed for the block (the Python API's ``fly`` and ``sweep``); the old ones restored after.

    Nested uses (the API called from the CLI) change nothing: the outermost one installs and restores.
    """
    old = install()
    outer = bool(old)
    if outer:
        reset()
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if outer:
            reset()


def handling(fn: Callable) -> Callable:
    """Decorate a public entry point (``quadmj.fly``, ``quadmj.sweep``): it runs inside :func:`handled`."""

    @functools.wraps(fn)
    def run(*args, **kwargs):
        with handled():
            return fn(*args, **kwargs)

    return run


class deferred(contextlib.AbstractContextManager):  # noqa: N801 - used as a function: ``with deferred():``
    """A block a signal does not enter: one arriving inside is raised when the block ends.

    For the steps of a run's write-up that must be whole (a file written and renamed into place, the
    recording). When the block ends with an exception of its own, that exception propagates and the held
    signal is dropped (the process is ending either way; :func:`received` still names it).
    """

    def __enter__(self) -> deferred:
        self._on = _main()
        if self._on:
            _STATE.depth += 1
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if not self._on:
            return
        st = _STATE
        st.depth -= 1
        if st.depth == 0 and st.pending is not None:
            signum, st.pending = st.pending, None
            if exc_type is None and not st.raised:
                st.raised = True
                raise exception_for(signum)


def received() -> int | None:
    """The first signal this process's handler saw since :func:`install` (or :func:`reset`), None if none."""
    return _STATE.received
