"""How a config entry declares its type and range, and is checked: the schema language of :mod:`quadmj.config`.

Every numeric entry of the scenario dataclasses (:mod:`quadmj.config_sections`) is a :func:`num` field (its
:class:`Range` in the field's metadata), every string a :func:`text` field; :func:`check_entry` refuses a value
outside its declaration in one line naming the key, the value and the range.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from quadmj.errors import ConfigError

__all__ = ["Range", "num", "text", "check_entry"]


@dataclass(frozen=True)
class Range:
    """Allowed values of one numeric config entry (of each element of a tuple entry); always finite.

    Attributes
    ----------
    lo, hi : float or None
        Bounds (None: unbounded on that side).
    lo_open, hi_open : bool
        True when the bound itself is excluded.
    unit : str
        Unit shown in messages.
    """

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    unit: str = ""

    def __contains__(self, v: float) -> bool:
        if not math.isfinite(v):
            return False
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return False
        return not (self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi))

    def __str__(self) -> str:
        u = f" {self.unit}" if self.unit else ""
        lo, hi = _fmt(self.lo), _fmt(self.hi)
        if self.lo is not None and self.hi is not None:
            return f"in {'(' if self.lo_open else '['}{lo}, {hi}{')' if self.hi_open else ']'}{u}"
        if self.lo is not None:
            return f"{'>' if self.lo_open else '>='} {lo}{u}"
        if self.hi is not None:
            return f"{'<' if self.hi_open else '<='} {hi}{u}"
        return f"a finite number{u}"


def _fmt(v: float | None) -> str:
    if v is None:
        return ""
    return str(v) if isinstance(v, int) else f"{v:g}"


def num(
    default: Any, *, ge: float | None = None, gt: float | None = None, le: float | None = None,
    lt: float | None = None, unit: str = "",
) -> Any:  # fmt: skip
    """A numeric config field with its declared range (``ge``/``gt`` below, ``le``/``lt`` above)."""
    rng = Range(gt if gt is not None else ge, lt if lt is not None else le, gt is not None, lt is not None, unit)
    return field(default=default, metadata={"range": rng})


def text(default: str, *, nonempty: bool = False, choices: tuple[str, ...] = ()) -> Any:
    """A string config field: optionally non-empty, optionally one of ``choices``."""
    return field(default=default, metadata={"nonempty": nonempty, "choices": choices})


def check_entry(f: dataclasses.Field, value: Any, key: str) -> None:
    """Refuse ``value`` of config field ``f`` (named ``key``) outside its declared range, in one line.

    Raises
    ------
    ConfigError
        Naming the key, the value and the allowed range.
    """
    rng = f.metadata.get("range")
    if rng is not None:
        items = value if isinstance(value, tuple) else (value,)
        for i, x in enumerate(items):
            k = f"{key}[{i}]" if isinstance(value, tuple) else key
            if isinstance(x, bool) or not isinstance(x, int | float):
                raise ConfigError(f"{k} must be a number, got {x!r}")
            if not math.isfinite(x):
                raise ConfigError(f"{k} must be finite, got {x!r}")
            if x not in rng:
                raise ConfigError(f"{k} must be {rng}, got {x!r}")
    if isinstance(value, str):
        if f.metadata.get("nonempty") and not value.strip():
            raise ConfigError(f"{key} must be a non-empty string, got {value!r}")
        choices = f.metadata.get("choices")
        if choices and value not in choices:
            raise ConfigError(f"{key} = {value!r} is not one of {list(choices)}")
