"""Typed errors of quadmj: one small tree, each subclassing a builtin.

The CLI turns any :class:`QuadmjError` into one readable line and exit code 2;
anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

__all__ = [
    "QuadmjError",
    "ConfigError",
    "ModelError",
    "UncontrollableError",
    "ReferenceError_",
    "InfeasibleReference",
    "GuidanceError",
    "GuidanceInfeasible",
    "GuidanceInaccurate",
    "DivergenceError",
    "RunLogError",
    "Terminated",
    "shorten",
]

SHOWN_CHARS = 120  # an input echoed in a message is at most about this long (a 5000-term --fault was a 65 kB line)


def shorten(text: str, limit: int = SHOWN_CHARS, sep: str | None = None, quote: bool = False) -> str:
    """``text`` as a message shows it: whole when short, else its first and last terms (or ends) and its size.

    Parameters
    ----------
    text : str
        What the user gave.
    limit : int
        Longest text shown whole [characters].
    sep : str, optional
        The separator of its terms (``&`` for a fault spec): a long text is shown as its first and last
        terms and their count; without one (or with terms too long), as its two ends and its length.
    quote : bool
        Quote what is shown (``repr``), the size outside the quotes: ``'a&...&z' (5000 terms, 80000 characters)``.
    """
    text = str(text)
    q = repr if quote else str
    if len(text) <= limit:
        return q(text)
    if sep:
        terms = text.split(sep)
        first, last = terms[0].strip(), terms[-1].strip()
        if len(terms) > 2 and len(first) + len(last) <= limit:
            return f"{q(f'{first}{sep}...{sep}{last}')} ({len(terms)} terms, {len(text)} characters)"
    half = max(8, limit // 2 - 10)
    return f"{q(f'{text[:half]}...{text[-half:]}')} ({len(text)} characters)"



class QuadmjError(Exception):
    """Root of every error a user can cause; printed as one line by the CLI."""


class ConfigError(QuadmjError, ValueError):
    """A scenario, option or argument is malformed, unknown or out of range."""


class ModelError(QuadmjError, ValueError):
    """An MJCF file is missing, malformed, or is not a multirotor quadmj can fly."""


class UncontrollableError(ModelError):
    """The airframe's linearization is not stabilizable; the message names the lost directions."""


class ReferenceError_(QuadmjError, ValueError):  # noqa: N801 - avoid shadowing builtin ReferenceError
    """A reference trajectory is malformed."""


class InfeasibleReference(ReferenceError_):
    """A reference demands more thrust or tilt than the airframe has; names the limit and the time."""


class GuidanceError(QuadmjError, ValueError):
    """A guidance problem is malformed (NaN, bad shapes, inconsistent bounds)."""


class GuidanceInfeasible(GuidanceError):
    """The convex guidance problem has no solution; the message gives the likely cause."""


class GuidanceInaccurate(GuidanceError):
    """The solver returned an inaccurate or non-lossless solution."""


class DivergenceError(QuadmjError, RuntimeError):
    """The simulation diverged (NaN/inf state, MuJoCo warning or fly-away); the partial log is kept."""


class RotorLost(DivergenceError):
    """A rotor stopped giving thrust (found by the rotor monitor) and the others cannot control the vehicle.

    Also raised when the relaxed hover flew the vehicle down but it touched down faster than a landing allows
    (status ``rotor_lost_crashed``).
    """


class RunLogError(QuadmjError, ValueError):
    """A run directory or its files are missing, truncated or unreadable."""


class Terminated(KeyboardInterrupt):
    """The process was asked to end by a signal (SIGTERM from ``kill``, systemd or a scheduler; SIGHUP).

    A :class:`KeyboardInterrupt`, so every path that finalizes a run on Ctrl-C finalizes it on these too;
    the run's status is ``terminated`` and the CLI exits with ``128 + signum`` (143 for SIGTERM).
    Raised in the main thread by :mod:`quadmj.signals`.

    Attributes
    ----------
    signum : int
        The signal's number.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = int(signum)

    @property
    def name(self) -> str:
        """The signal's name (``SIGTERM``)."""
        import signal

        try:
            return signal.Signals(self.signum).name
        except ValueError:
            return f"signal {self.signum}"

    @property
    def exit_code(self) -> int:
        """The shell's code for a process ended by this signal: 128 + signum."""
        return 128 + self.signum

    def __str__(self) -> str:
        return f"terminated by {self.name}"
