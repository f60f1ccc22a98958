"""The fault language: ``--fault`` text to config overrides, for one flight (``quadmj fly``) or a sweep's arms.

Fault specs (``--fault``; join several with ``&``, e.g. ``rotor:0@5x0.8&wind:2,0,0``; for ``quadmj sweep``,
``campaign`` stands for :data:`CAMPAIGN`, every kind below once):

======================  =====================================================================
``none``                the baseline
``rotor:I@TxS``         rotor I keeps fraction S of its thrust from t = T s (faults.rotor_*); ``rotor:I@T``: lost (S 0)
``rotor:I,J@TxS``       rotors I, J, ... (distinct) fail together at T s, each keeping fraction S (faults.rotor_index
                        a list); ``rotor:I,J@T``: all lost (S 0)
``dropout@T+D``         no motion capture for D s from T s (faults.mocap_dropout_*)
``stuck@T+D``           motion capture repeats its last reading for D s (faults.mocap_stuck_*)
``glitch@T:X,Y,Z``      one motion-capture position sample offset by (X, Y, Z) m (faults.mocap_glitch*)
``gust@T+D:X,Y,Z``      1 - cos gust peaking at (X, Y, Z) m/s, D s long (faults.gust_*)
``wind:X,Y,Z``          steady wind [m/s] (faults.wind)
``accel-bias:X,Y,Z``    constant accelerometer bias [m/s^2] from power-on (sensors.accel_bias; the pre-flight
                        alignment, ekf.align_s, measures it)
``gyro-bias:X,Y,Z``     constant gyro bias [rad/s] from power-on (sensors.gyro_bias)
``accel-bias@T:X,Y,Z``  an accelerometer bias that appears at T s, in flight (faults.accel_bias_*)
``gyro-bias@T:X,Y,Z``   a gyro bias that appears at T s (faults.gyro_bias_*)
``rotor-noise:S``       rotor command noise 1-sigma [N] (noise.rotor_sigma)
======================  =====================================================================

A spec only names overrides (``section.key=value``, TOML values) of the scenario; they are validated like
``--set`` when the flight's config is loaded (``quadmj fly``) or the tasks are built
(:func:`quadmj.campaign.tasks.build_tasks`). :meth:`FaultSpec.check_within` refuses a term that would start at
or after the end of the flight (it would silently never happen). The module imports nothing but the errors,
so the CLI's ``fly`` reads the language without the campaign package; :mod:`quadmj.campaign` re-exports it.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

from quadmj.errors import ConfigError, shorten

__all__ = ["FaultSpec", "Override", "FAULT_SYNTAX", "CAMPAIGN", "parse_fault", "parse_faults"]


def _shown(spec: str) -> str:
    """A spec as a message quotes it: whole when short, else its first and last terms and their count."""
    return shorten(spec, sep="&", quote=True)

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"

FAULT_SYNTAX = (
    "none | rotor:I[,J...]@T[xS] | dropout@T+D | stuck@T+D | glitch@T:X,Y,Z | gust@T+D:X,Y,Z | wind:X,Y,Z | "
    "accel-bias[@T]:X,Y,Z | gyro-bias[@T]:X,Y,Z | rotor-noise:S (join with &)"
)

# The standard campaign (``--fault campaign``): every fault kind once, timed faults at 5 s.
CAMPAIGN = (
    "none", "rotor:0@5x0.8", "rotor:0@5x0.65", "dropout@5+0.5", "stuck@5+0.5", "glitch@5:1,0,0",
    "accel-bias:0.7,0,0", "gyro-bias:0.01,0,0", "accel-bias@5:0.7,0,0", "gyro-bias@5:0.01,0,0", "gust@5+1:3,0,0",
    "wind:2,0,0", "rotor-noise:0.05",
)  # fmt: skip


class Override(str):
    """One ``section.key=value`` entry of a fault spec: a plain string that remembers the spec and term it is from.

    The config refuses a fault time whichever way it was given (:func:`quadmj.config.check_fault_times`); an
    entry that came from ``--fault`` is refused in the words the user typed (:meth:`refusal`), never by a
    config key they did not write.

    Attributes
    ----------
    spec : str
        The whole spec as written (``rotor:0@5x0.8&wind:1,0,0``).
    term : str
        Its term that set this entry (``rotor:0@5x0.8``).
    arm_of : str or None
        ``campaign`` when the spec is an arm of ``--fault campaign`` (the user typed that word, not the spec).
    """

    spec: str
    term: str
    arm_of: str | None

    def __new__(cls, text: str, spec: str, term: str, arm_of: str | None = None) -> Override:  # noqa: D102
        obj = super().__new__(cls, text)
        obj.spec, obj.term, obj.arm_of = spec, term, arm_of
        return obj

    def __reduce__(self):  # pickled to the sweep's workers with its origin
        return (Override, (str(self), self.spec, self.term, self.arm_of))

    def origin(self) -> str:
        """How the user gave this entry: ``--fault 'rotor:0@5x0.8'`` or ``--fault campaign (its arm ...)``."""
        if self.arm_of:
            return f"--fault {self.arm_of} (its arm {_shown(self.spec)})"
        return f"--fault {_shown(self.spec)}"

    def refusal(self, t: float, duration: float) -> ConfigError:
        """The error for this entry's start time ``t`` [s] refused on a ``duration`` s flight, in the user's words."""
        what = "" if self.term == self.spec else f": {shorten(self.term, quote=True)}"
        if t < 0:
            return ConfigError(f"{self.origin()}{what} starts at {t:g} s; a fault starts at a time >= 0 s")
        hint = ""
        if self.arm_of == "campaign":
            last = max(t for s in CAMPAIGN for _, t in parse_fault(s).timed)
            hint = f"; the standard set's faults start up to {last:g} s: fly longer than that (--duration)"
        return ConfigError(f"{self.origin()}{what} starts at {t:g} s, not before the end of the {duration:g} s "
                           f"flight: it would never happen{hint}")  # fmt: skip


@dataclass(frozen=True)
class FaultSpec:
    """One arm of a campaign: a named fault and the config overrides that produce it.

    Attributes
    ----------
    label : str
        The spec as written (``none`` for the baseline); the ``fault`` column of the results.
    overrides : tuple of str
        ``section.key=value`` entries (TOML values) applied on top of the scenario.
    onset : float
        When the fault starts [s] (0 for faults present from the start: wind, biases, noise).
    timed : tuple of (str, float)
        Each timed term (rotor, dropout, stuck, glitch, gust) with its start time [s], in the order written.
    """

    label: str
    overrides: tuple[str, ...] = ()
    onset: float = 0.0
    timed: tuple[tuple[str, float], ...] = ()

    def check_within(self, duration: float) -> None:
        """Refuse a timed term that starts at or after the end of a ``duration`` s flight.

        Raises
        ------
        ConfigError
            Naming the term and its start time (such a fault would never happen, and no one would be told).
        """
        for term, t in self.timed:
            if t >= duration:
                arm_of = next((getattr(o, "arm_of", None) for o in self.overrides), None)
                raise Override("", self.label, term, arm_of).refusal(t, duration)


def _num(text: str, what: str, spec: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ConfigError(f"--fault {_shown(spec)}: {what} {text!r} is not a number") from None
    if not math.isfinite(v):
        raise ConfigError(f"--fault {_shown(spec)}: {what} must be finite, got {text!r}")
    return v


def _vec(text: str, what: str, spec: str) -> str:
    parts = text.split(",")
    if len(parts) != 3:
        raise ConfigError(f"--fault {_shown(spec)}: {what} must be X,Y,Z, got {text!r}")
    return "[" + ", ".join(repr(_num(p, what, spec)) for p in parts) + "]"


def _time(text: str, what: str, spec: str) -> float:
    v = _num(text, what, spec)
    if v < 0:
        raise ConfigError(f"--fault {_shown(spec)}: {what} must be >= 0 s, got {v}")
    return v


def _duration(text: str, spec: str) -> float:
    v = _num(text, "duration", spec)
    if not v > 0:
        raise ConfigError(f"--fault {_shown(spec)}: duration must be > 0 s, got {v}")
    return v


def _rotors(text: str, part: str, spec: str) -> list[int]:
    """The rotor indices of a ``rotor:`` term (``I`` or ``I,J,...``): distinct integers >= 0, at least one."""
    where = f"--fault {_shown(spec)}" + ("" if part == spec else f": {shorten(part, quote=True)}")
    items = [x.strip() for x in text.split(",")] if text.strip() else []
    if not items:
        raise ConfigError(f"{where}: names no rotor; give rotor:I@T or rotor:I,J@T (rotors from 0)")
    bad = next((x for x in items if not x.isdigit()), None)
    if bad is not None:
        raise ConfigError(f"{where}: rotor index {bad!r} is not an integer >= 0 (rotors from 0)")
    rotors = [int(x) for x in items]
    twice = next((i for i in rotors if rotors.count(i) > 1), None)
    if twice is not None:
        raise ConfigError(f"{where}: names rotor {twice} twice; each rotor of a set once")
    return rotors


def _timed(t: float, *entries: tuple[str, str | None]) -> tuple[list[str], float]:
    """Overrides ``faults.<key>=<TOML value>`` of the entries given (value None: left out), onset ``t`` [s]."""
    return [f"faults.{k}={v}" for k, v in entries if v is not None], t


def _parse_one(part: str, spec: str) -> tuple[list[str], float]:
    """Overrides and onset [s] of one fault term."""
    if part == "none":
        return [], 0.0
    if m := re.fullmatch(rf"rotor:([^@]*)@({_NUM})(?:x({_NUM}))?", part):  # no xS: the rotors are lost (S = 0)
        rotors = _rotors(m[1], part, spec)
        t = _time(m[2], "start time", spec)
        s = _num(m[3], "thrust fraction", spec) if m[3] is not None else 0.0
        if not 0 <= s <= 1:
            raise ConfigError(f"--fault {_shown(spec)}: the remaining thrust fraction must be in [0, 1], got {s}")
        index = str(rotors[0]) if len(rotors) == 1 else "[" + ", ".join(map(str, rotors)) + "]"
        return [f"faults.rotor_index={index}", f"faults.rotor_start={t!r}", f"faults.rotor_scale={s!r}"], t
    if m := re.fullmatch(rf"(dropout|stuck)@({_NUM})(?:\+({_NUM}))?", part):
        key = "mocap_dropout" if m[1] == "dropout" else "mocap_stuck"
        t = _time(m[2], "start time", spec)
        dur = None if m[3] is None else repr(_duration(m[3], spec))
        return _timed(t, (f"{key}_start", repr(t)), (f"{key}_duration", dur))
    if m := re.fullmatch(rf"glitch@({_NUM})(?::(.+))?", part):
        t = _time(m[1], "glitch time", spec)
        off = None if m[2] is None else _vec(m[2], "glitch offset", spec)
        return _timed(t, ("mocap_glitch_time", repr(t)), ("mocap_glitch", off))
    if m := re.fullmatch(rf"gust@({_NUM})(?:\+({_NUM}))?(?::(.+))?", part):
        t = _time(m[1], "gust start", spec)
        dur = None if m[2] is None else repr(_duration(m[2], spec))
        speed = None if m[3] is None else _vec(m[3], "gust speed", spec)
        return _timed(t, ("gust_start", repr(t)), ("gust_duration", dur), ("gust_speed", speed))
    if m := re.fullmatch(rf"(accel|gyro)-bias@({_NUM}):(.+)", part):
        t = _time(m[2], "bias onset", spec)
        return _timed(t, (f"{m[1]}_bias_start", repr(t)), (f"{m[1]}_bias_step", _vec(m[3], f"{m[1]}-bias", spec)))
    if m := re.fullmatch(r"(wind|accel-bias|gyro-bias):(.+)", part):
        key = {"wind": "faults.wind", "accel-bias": "sensors.accel_bias", "gyro-bias": "sensors.gyro_bias"}[m[1]]
        return [f"{key}={_vec(m[2], m[1], spec)}"], 0.0
    if m := re.fullmatch(r"rotor-noise:(.+)", part):
        s = _num(m[1], "rotor noise sigma", spec)
        if s < 0:
            raise ConfigError(f"--fault {_shown(spec)}: rotor noise sigma must be >= 0 N, got {s}")
        return [f"noise.rotor_sigma={s!r}"], 0.0
    raise ConfigError(f"--fault {_shown(spec)}: cannot parse {shorten(part, quote=True)}; expected {FAULT_SYNTAX}")


def parse_faults(specs: Sequence[str]) -> list[FaultSpec]:
    """Parse ``--fault`` options (``campaign`` expands to :data:`CAMPAIGN`; none given: the baseline only)."""
    out: list[tuple[str, str | None]] = []
    for s in specs or ["none"]:
        out += [(c, "campaign") for c in CAMPAIGN] if s.strip() == "campaign" else [(s, None)]
    return [parse_fault(s, arm_of) for s, arm_of in out]


def parse_fault(spec: str, arm_of: str | None = None) -> FaultSpec:
    """Parse a fault spec (see the module docstring) into its config overrides.

    Raises
    ------
    ConfigError
        Unknown syntax, non-finite numbers, negative times, a thrust fraction outside [0, 1], a ``rotor:`` term
        naming no rotor or one rotor twice (an index beyond the airframe's rotors is refused with the airframe:
        :class:`quadmj.faults.FaultSchedule`).
    """
    text = spec.strip()
    if not text:
        raise ConfigError(f"--fault: empty spec; expected {FAULT_SYNTAX}")
    overrides: list[str] = []
    onsets: list[float] = []
    timed: list[tuple[str, float]] = []
    for part in text.split("&"):
        part = part.strip()
        over, onset = _parse_one(part, text)
        overrides += [Override(o, text, part, arm_of) for o in over]
        if part != "none":
            onsets.append(onset)
        if "@" in part:  # the timed kinds are written KIND@T...
            timed.append((part, onset))
    keys = [o.split("=", 1)[0] for o in overrides]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise ConfigError(f"--fault {_shown(text)}: sets {', '.join(dup)} twice")
    onset = min(onsets) if onsets else 0.0
    # Always-on terms (wind, bias, noise) start at 0 s, so a mixed spec's onset is 0.
    return FaultSpec(text, tuple(overrides), onset, tuple(timed))
