"""What ``quadmj fly``, ``fly convex`` and ``compare`` share: their options for :func:`quadmj.fly`, the summary.

- :func:`request_options`: the parsed flight and viewer options as :func:`quadmj.fly`'s keywords (the CLI is a
  parser over the API: the same call, the same run directory);
- :func:`summary_table`: the flight's metrics in a few lines.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from quadmj.faultspec import FaultSpec
from quadmj.runlog import Run

__all__ = ["check_viewer", "request_options", "REQUEST_KEYS", "printer", "summary_table", "replan_line"]

# request_options' keys that are flight options (the rest are the viewer's and the output's)
REQUEST_KEYS = ("model", "seed", "duration", "set", "sensors", "config", "paper", "fault")


def check_viewer(args: argparse.Namespace):
    """The checked viewer options (:class:`quadmj.viz.options.ViewerOptions`) of a flying command, before any work.

    Raises
    ------
    quadmj.errors.ConfigError
        A bad ``--host`` (empty, not resolving in time, not this machine's), ``--port`` or ``--speed``.
    """
    from quadmj.viz.options import viewer_options

    return viewer_options(args)


def request_options(args: argparse.Namespace) -> dict:
    """The shared flight options (:func:`quadmj.cli.options.add_flight_options`) and the viewer's, as keywords.

    ``--fault`` given twice is refused rather than joined: in ``quadmj sweep`` the same options are two arms
    flown apart, and the command lines of the two commands should not mean different things.
    """
    from quadmj.errors import ConfigError

    faults = list(getattr(args, "fault", None) or [])
    if len(faults) > 1:
        joined = "&".join(s.strip() for s in faults)
        raise ConfigError(f"--fault given {len(faults)} times: a flight has one fault arm; join faults with & "
                          f"(--fault '{joined}'), or fly the arms apart with quadmj sweep")  # fmt: skip
    return dict(
        model=args.model, seed=args.seed, duration=args.duration, set=tuple(args.set), sensors=args.sensors,
        config=tuple(args.config or ()), paper=args.paper, fault=faults[0] if faults else None,
        viewer=getattr(args, "viewer", "none") or "none", host=getattr(args, "host", None),
        port=getattr(args, "port", None), speed=getattr(args, "speed", None),
        linger=not getattr(args, "no_linger", False), recording=not getattr(args, "no_rrd", False),
        quiet=getattr(args, "quiet", False),
    )  # fmt: skip


def printer(describe=None, extra=None):
    """``on_flown`` for :func:`quadmj.fly`: print a flight's head line, its summary and its run directory.

    ``describe(run)`` replaces the head line (None: the default one); ``extra(run)`` gives lines printed after
    the summary. Both see every flight of the command, a scenario picked in the viewer included.
    """

    def show(run: Run) -> None:
        m = run.meta
        cfg = m.get("config", {})
        head = describe(run) if describe is not None else None
        if head is not None:
            print(head)
        else:
            print(f"{run.scenario}: {cfg.get('reference', {}).get('kind', '?')} on {Path(m.get('model', '')).name}, "
                  f"{cfg.get('run', {}).get('duration', 0):g} s at {m.get('control_rate_hz', 0):g} Hz, sensors "
                  f"{cfg.get('sensors', {}).get('suite', '?')}")  # fmt: skip
        print(summary_table(run.metrics or {}, _fault(m)))
        for line in extra(run) if extra is not None else ():
            print(line)
        print(f"run directory: {run.path}", flush=True)

    return show


def _fault(meta) -> FaultSpec | None:
    f = meta.get("fault")
    return None if not f else FaultSpec(f.get("label", "?"), tuple(f.get("overrides", ())), f.get("onset_s"))


def summary_table(m, fault: FaultSpec | None = None) -> str:
    """A short human summary of a flight's metrics ``m``; ``fault`` (``--fault``) is named under its status."""

    def mm(key: str) -> str:
        v = m.get(key)
        return "-" if v is None else f"{1000 * v:.2f} mm"

    def num(key: str, fmt: str = ".3g") -> str:
        v = m.get(key)
        return "-" if v is None else format(v, fmt)

    rows = [
        ("status", m.get("status", "?")),
        *([("fault", _fault_line(fault))] if fault is not None else []),
        (f"position RMSE ({_window(m)})", mm("pos_rmse_m")),
        ("max position error", mm("pos_max_err_m")),
        ("mean z error", mm("z_mean_err_m")),
        ("EKF position RMSE", mm("est_pos_rmse_m")),
        (f"NEES mean (dof {m.get('nees_dof', '?')})", num("nees_mean")),
        ("NEES in 95% band", num("nees_band_frac", ".2f")),
        ("NIS rejections", num("nis_rejected", "d")),
        ("rotor energy", num("energy_J", ".1f") + " J"),
        ("real-time factor", num("rtf", ".1f")),
    ]
    if _window(m) != "after settle":
        rows.append(("statistics", m["stats_window"]))  # say why they are not "after settle"
    if m.get("goal_err_m") is not None:  # a plan flight
        moved = f", goal moved {m['goal_changes']}x" if m.get("goal_changes") else ""
        rows.append((f"goal error at t_f + 0.5 s{moved}", mm("goal_err_m")))
    if m.get("align_accel_bias_m_s2") is not None:  # the ground phase's estimate, the filter's bias prior
        b = ", ".join(f"{v:.3f}" for v in m["align_accel_bias_m_s2"])
        rows.append(("accel bias from alignment", f"({b}) m/s^2"))
    if m.get("wrench_adapt_s"):  # the filter met a force its model lacked (adapt.adapt_wrench_noise)
        rows.append(("EKF wrench level raised", f"{m['wrench_adapt_s']:.2f} s"))
    if m.get("wrench_drift_s"):  # ... or a force that keeps changing a little (the slow drift level)
        rows.append(("EKF drift level raised", f"{m['wrench_drift_s']:.2f} s"))
    if m.get("bias_alarms"):  # ... or a sensor error that appeared in flight (adapt.bias_test)
        rows.append(("EKF bias alarms", str(m["bias_alarms"])))
    if m.get("rotor_lost_index") is not None:  # a rotor found lost (the monitor), and what the flight did then
        delay = m.get("rotor_lost_delay_s")
        found = "" if delay is None else f", found {delay:.3f} s after the fault"
        rows.append(("rotor lost", f"{m['rotor_lost_index']}{found}"))
    if m.get("touchdown_speed_m_s") is not None:  # flown down in the relaxed hover (heading given up)
        spin, settle = m.get("spin_rate_rad_s"), m.get("relaxed_settle_s")
        rows.append(("relaxed hover", f"spin {'-' if spin is None else f'{spin:+.2f}'} rad/s, margin "
                                      f"{100 * m['relaxed_margin']:.0f} %"))  # fmt: skip
        rows.append(("largest distance from the held point", mm("relaxed_peak_dev_m")))
        rows.append(("settled within 0.2 m", "never" if settle is None else f"{settle:.2f} s after the loss"))
        rows.append(("touchdown speed", f"{m['touchdown_speed_m_s']:.2f} m/s"))
    if "min_clearance_m" in m:  # keep-out zones
        entered = " (entered a keep-out)" if m.get("keepout_entered") else ""
        rows.append(("least keep-out clearance", mm("min_clearance_m") + entered))
    w = max(len(r[0]) for r in rows)
    out = "\n".join(f"  {a:<{w}}  {b}" for a, b in rows)
    if m.get("replans") is not None:
        out += "\n" + replan_line(m)
    return out


def replan_line(m: dict) -> str:
    """One line on a re-planned flight's re-plans: count, outcomes and times."""
    zones = ""
    if m.get("replan_scvx"):
        zones = f", {m['replan_scvx']} by SCvx, {m['replan_kept']} kept (a keep-out in the way)"
    return (
        f"  re-plans {m['replans']} at {m['replan_hz']:g} Hz (latency {1000 * m['replan_latency_s']:.0f} ms): "
        f"{m['replan_free_tf']} free-t_f, {m['replan_holds']} held, "
        f"{m['replan_fallback_clarabel']} by Clarabel{zones}; "
        f"{m['replan_ms_median'] or 0:.2f} ms median, {m['replan_ms_max'] or 0:.2f} ms max (solve "
        f"{m['replan_solve_ms_median'] or 0:.2f} ms median); deadline {m['goal_deadline_s']:.2f} s; "
        f"loop waited {m['replan_wait_s']:.3f} s"
    )


def _fault_line(fault: FaultSpec) -> str:
    """The fault as written (its times are in it; its config entries are in meta.json)."""
    return "none (the baseline)" if fault.label == "none" else fault.label


def _window(m: dict) -> str:
    """What the tracking statistics cover, in a few words (``after settle`` or ``whole flight: ...``)."""
    w = m.get("stats_window", "after settle")
    return "whole flight" if w.startswith("whole flight") else w
