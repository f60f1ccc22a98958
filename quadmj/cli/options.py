"""What the commands share before any work: the flight options, their scenario config, ``X,Y,Z`` and progress.

- :func:`add_flight_options` / :func:`scenario_from_args`: ``--model --seed --duration --sensors --paper
  --config --set`` of ``fly``, ``fly convex``, ``compare`` and ``sweep``, resolved to one
  :class:`quadmj.config.ScenarioConfig` (the flags override ``--set``);
- :func:`add_fault_option`: ``fly --fault SPEC``, one flight's fault in the sweep's language
  (:mod:`quadmj.faultspec`; resolved and recorded by :func:`quadmj.flight.setup.resolve`);
- :func:`parse_vec3`: a position or velocity option ``X,Y,Z`` (``--goal 3,2,1.5``; a negative first
  coordinate needs ``=``, as argparse reads ``-3,5,2`` as an option: ``--goal=-3,5,2``);
- :class:`Progress`, :func:`sweep_progress`: the progress bars (:mod:`quadmj.flight.progress`).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import numpy as np

from quadmj.config import ScenarioConfig, SensorSuite
from quadmj.errors import ConfigError
from quadmj.faultspec import FAULT_SYNTAX
from quadmj.flight.progress import Progress, sweep_progress
from quadmj.flight.setup import FlightRequest, resolve

__all__ = [
    "Progress",
    "sweep_progress",
    "add_flight_options",
    "scenario_from_args",
    "add_fault_option",
    "parse_vec3",
]


def add_flight_options(p: argparse.ArgumentParser, refused: Sequence[str] = ()) -> None:
    """Options shared by ``fly``, ``sweep`` and ``compare``.

    ``refused``: options (``"seed"``, ``"duration"``) the command refuses in words (``sweep`` takes ``--seeds``; a
    plan's flight lasts its ``--tf``): parsed, so that the refusal names them, but not listed in ``--help``.
    """
    def shown(text: str, name: str) -> str:
        return argparse.SUPPRESS if name in refused else text

    p.add_argument("--model", default=None, help="MJCF path or shipped airframe (os4, x250, cf2); default: scenario's")
    p.add_argument("--seed", type=int, default=None, help=shown("root seed of every random stream", "seed"))
    p.add_argument("--duration", type=float, default=None, help=shown("flight length [s]", "duration"))
    p.add_argument("--sensors", choices=[s.value for s in SensorSuite], default=None, help="measurement suite")
    p.add_argument("--paper", action="store_true",
                   help="the seed's setting: no drag, full-state measurement, its 16-state EKF")  # fmt: skip
    p.add_argument(
        "--config",
        action="append",
        default=None,
        help="a TOML file of overrides (same sections as the scenarios); repeatable, applied in order",
    )
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override one entry, e.g. lqr.pos_max=0.01"
    )


def scenario_from_args(name: str | None, args: argparse.Namespace, extra: Sequence[str] = ()) -> ScenarioConfig:
    """Scenario config from a name and the shared flight options, resolved by :func:`quadmj.flight.setup.resolve`.

    Parameters
    ----------
    name : str or None
        Shipped scenario name or TOML path; None starts from the defaults.
    args : argparse.Namespace
        Parsed :func:`add_flight_options`.
    extra : sequence of str
        ``KEY=VALUE`` entries a command sets itself, applied after the user's ``--set`` and before the flags.

    Raises
    ------
    ConfigError
        As :func:`quadmj.config.load_scenario`, and a ``--paper`` contradicted by ``--set`` or ``--sensors``.
    """
    req = FlightRequest(scenario=name, model=args.model, seed=args.seed, duration=args.duration, sensors=args.sensors,
                        paper=args.paper, config=tuple(args.config or ()), set=(*args.set, *extra))  # fmt: skip
    return resolve(req).cfg


def add_fault_option(p: argparse.ArgumentParser) -> None:
    """``--fault SPEC`` of ``fly`` and ``fly convex``: the flight's one fault, in the sweep's language."""
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help=f"fly with a fault, given once (join several with &): {FAULT_SYNTAX}")  # fmt: skip


def parse_vec3(name: str, text: str) -> np.ndarray:
    """Parse ``X,Y,Z`` into a finite (3,) array; :class:`ConfigError` names the option otherwise."""
    parts = text.split(",")
    try:
        vec = np.array([float(p) for p in parts])
    except ValueError as exc:
        raise ConfigError(f"--{name} {text!r}: expected X,Y,Z numbers") from exc
    if vec.shape != (3,) or not np.all(np.isfinite(vec)):
        raise ConfigError(f"--{name} {text!r}: expected 3 finite numbers X,Y,Z")
    return vec
