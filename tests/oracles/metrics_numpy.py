"""NumPy oracle of the flight metrics (production: :class:`quadmj.metrics.MetricsAccumulator`, streamed).

:func:`compute_metrics` is ``quadmj.metrics.compute_metrics`` as it was before the metrics were streamed: whole-log
NumPy expressions, the log in memory. The accumulator must give the same keys and values for any split of the log
into chunks (tests/unit/test_metrics_stream.py).
"""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2


def nees_band(dof: int, prob: float = 0.95) -> tuple[float, float]:
    """Two-sided ``prob`` chi-square band of a single NEES sample with ``dof`` degrees of freedom."""
    a = (1 - prob) / 2
    return float(chi2.ppf(a, dof)), float(chi2.ppf(1 - a, dof))


def compute_metrics(
    log: dict, qpos_adr: int, nx: int, settle_time: float, wall_time: float, status: str,
    helix_radius: float | None = None,
) -> dict:  # fmt: skip
    """Metrics of a (possibly partial) flight log.

    Parameters
    ----------
    log : dict
        Arrays per :mod:`quadmj.telemetry`'s schema.
    qpos_adr : int
        Position of the free joint in qpos.
    nx : int
        Tangent dimension (the NEES degrees of freedom).
    settle_time : float
        Tracking and estimation statistics start here [s].
    wall_time : float
        Seconds the control loop took (for the real-time factor).
    status : str
        How the run ended.
    helix_radius : float, optional
        To express the error relative to the helix radius.

    A diverged flight's log may hold huge or non-finite values: its metrics come out inf / NaN (null in
    JSON) without floating-point warnings, so the CLI's one-line error stays one line.
    """
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _metrics(log, qpos_adr, nx, settle_time, wall_time, status, helix_radius)


def _metrics(
    log: dict, qpos_adr: int, nx: int, settle_time: float, wall_time: float, status: str,
    helix_radius: float | None,
) -> dict:  # fmt: skip
    t = log["t"]
    n = len(t)
    a = qpos_adr
    out: dict = {"status": status, "steps": int(n), "sim_time_s": float(t[-1] + (t[1] - t[0])) if n > 1 else 0.0}
    if n < 2:
        return out
    dt = float(t[1] - t[0])
    p = log["state"][:, a : a + 3]
    pe = log["est"][:, a : a + 3]
    pr = log["ref"][:, a : a + 3]
    err = p - pr
    eerr = pe - p
    after = t >= settle_time
    out["settle_time_s"] = settle_time
    if after.any():
        out["stats_from_s"] = float(t[after][0])
        out["stats_window"] = "after settle"
    else:
        # Nothing flown after the settle time: the statistics cover the whole flight, and say so.
        after = np.ones(n, bool)
        out["stats_from_s"] = float(t[0])
        out["stats_window"] = (
            f"whole flight: run.settle_time = {settle_time:g} s is not shorter than the {out['sim_time_s']:g} s flown"
        )
    e = err[after]
    out["pos_rmse_m"] = float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
    out["pos_rmse_axis_m"] = np.sqrt(np.mean(e**2, axis=0)).tolist()
    out["pos_max_err_m"] = float(np.max(np.linalg.norm(e, axis=1)))
    out["pos_max_err_axis_m"] = np.max(np.abs(e), axis=0).tolist()
    out["z_mean_err_m"] = float(np.mean(e[:, 2]))
    # The seed's relative error (actual - commanded) / commanded, where the command is not near zero.
    rel = np.full_like(err, np.nan)
    big = np.abs(pr) > 0.1 * np.maximum(np.abs(pr).max(axis=0), 1e-9)
    rel[big] = err[big] / pr[big]
    rel_after = rel[after]
    out["rel_err_max_axis"] = [float(np.nanmax(np.abs(c))) if np.isfinite(c).any() else None for c in rel_after.T]
    if helix_radius:
        out["pos_rmse_rel_radius"] = out["pos_rmse_m"] / helix_radius
    ee = eerr[after]
    out["est_pos_rmse_m"] = float(np.sqrt(np.mean(np.sum(ee**2, axis=1))))
    out["est_pos_rmse_axis_m"] = np.sqrt(np.mean(ee**2, axis=0)).tolist()
    nees = log["nees"][after]
    nees = nees[np.isfinite(nees)]
    lo, hi = nees_band(nx)
    out["nees_dof"] = nx
    out["nees_mean"] = float(np.mean(nees)) if len(nees) else None
    out["nees_band"] = [lo, hi]
    out["nees_band_frac"] = float(np.mean((nees >= lo) & (nees <= hi))) if len(nees) else None
    nis = log["nis"][after]
    dof = log["nis_dof"][after]
    ok = np.isfinite(nis) & (dof > 0)
    out["nis_mean_normalized"] = float(np.mean(nis[ok] / dof[ok])) if ok.any() else None
    out["nis_rejected"] = int(np.sum(log["rejected"]))
    out["energy_J"] = float(log["energy"][-1])
    out["mean_power_W"] = float(np.mean(log["power"]))
    u = log["ctrl"]
    du = u - log["u_ref"]
    out["control_effort_N2s"] = float(np.sum(u**2) * dt)
    out["feedback_effort_N2s"] = float(np.sum(du**2) * dt)
    out["wall_time_s"] = wall_time
    out["rtf"] = float(out["sim_time_s"] / wall_time) if wall_time > 0 else None
    return out
