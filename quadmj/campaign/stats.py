"""Campaign statistics: a flight's fault response, estimator consistency across runs, the per-fault table.

- :func:`position_error` and :func:`fault_response`: per flight, in the worker (peak error after the fault,
  time back within :data:`RECOVERY_TOL_M`);
- :func:`consistency`: ANEES / ANIS across the runs of one arm with their chi-square bands (Bar-Shalom,
  Li & Kirubarajan, *Estimation with Applications to Tracking and Navigation*, Sec. 5.4);
- :func:`campaign_table`: per fault, survivals, peak error and recovery statistics over the survivors.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from quadmj.campaign.tasks import FlightSummary, SweepResult
from quadmj.chisq import chi2_ppf
from quadmj.flight.sim import Status

__all__ = [
    "RECOVERY_TOL_M",
    "Consistency",
    "position_error",
    "fault_response",
    "consistency",
    "by_fault",
    "campaign_table",
]

RECOVERY_TOL_M = 0.05  # "back on track": position error within 5 cm [m]


def position_error(log: dict, qpos_adr: int) -> np.ndarray:
    """(N,) norm of the true position error against the reference [m]."""
    s = log["state"][:, qpos_adr : qpos_adr + 3]
    r = log["ref"][:, qpos_adr : qpos_adr + 3]
    return np.linalg.norm(s - r, axis=1)


def fault_response(t: np.ndarray, err: np.ndarray, onset: float, tol: float = RECOVERY_TOL_M) -> dict:
    """Peak error after the fault and the time it takes to come back within ``tol`` for good.

    Parameters
    ----------
    t : numpy.ndarray
        (N,) times [s].
    err : numpy.ndarray
        (N,) position error norm [m].
    onset : float
        Fault start [s].
    tol : float
        Recovery tolerance [m].

    Returns
    -------
    dict
        ``fault_peak_err_m`` (max error from onset on [m]) and ``recovery_time_s``: from onset to the first
        sample after the last one beyond ``tol`` [s]; 0 when the error never leaves ``tol``; NaN when it is
        still beyond ``tol`` at the end of the (possibly partial) log.
    """
    after = t >= onset
    if not after.any():
        return {"fault_peak_err_m": math.nan, "recovery_time_s": math.nan}
    ta, ea = t[after], err[after]
    peak = float(np.max(ea)) if np.isfinite(ea).all() else math.inf
    out_of = ~(ea <= tol)
    if not out_of.any():
        rec = 0.0
    elif out_of[-1]:
        rec = math.nan
    else:
        last = int(np.flatnonzero(out_of)[-1])
        rec = float(ta[last + 1] - onset)
    return {"fault_peak_err_m": peak, "recovery_time_s": rec}


@dataclass(frozen=True)
class Consistency:
    """Estimator consistency across the runs of one arm, per time step of the decimated series.

    With ``R`` runs alive at a time step, ``R x ANEES x dof`` is chi-square with ``R dof`` degrees of freedom
    for a consistent filter, so ANEES lies in ``chi2_ppf([0.025, 0.975], R dof) / (R dof)`` 95 % of the
    time; ANIS likewise with the summed NIS degrees of freedom.

    Attributes
    ----------
    t : numpy.ndarray
        (M,) time [s].
    runs : numpy.ndarray
        (M,) runs with a finite NEES at that time.
    anees, anees_lo, anees_hi : numpy.ndarray
        (M,) average NEES / dof across runs and its 95 % band.
    anis, anis_lo, anis_hi : numpy.ndarray
        (M,) summed NIS / summed dof and its band (NaN where no run had an update).
    t_min : float
        The fractions count samples from here on [s].
    nees_frac, nis_frac : float
        Fraction of the counted samples inside the band.
    """

    t: np.ndarray
    runs: np.ndarray
    anees: np.ndarray
    anees_lo: np.ndarray
    anees_hi: np.ndarray
    anis: np.ndarray
    anis_lo: np.ndarray
    anis_hi: np.ndarray
    t_min: float
    nees_frac: float
    nis_frac: float


def _band(dof: np.ndarray, prob: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    a = (1 - prob) / 2
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.where(dof > 0, dof, np.nan)
        return chi2_ppf(a, d) / d, chi2_ppf(1 - a, d) / d


def consistency(summaries: Sequence[FlightSummary], t_min: float = 0.0) -> Consistency:
    """ANEES and ANIS across the runs of one arm (runs shorter than the longest count while they last).

    Parameters
    ----------
    summaries : sequence of FlightSummary
        Runs of one arm, same stride and duration.
    t_min : float
        Count band fractions from this time on [s] (the filter's start-up transient is left out); 0 when
        no sample is that late.
    """
    runs = [s for s in summaries if len(s.t)]
    if not runs:
        z = np.zeros(0)
        return Consistency(z, z, z, z, z, z, z, z, t_min, math.nan, math.nan)
    m = max(len(s.t) for s in runs)
    t = next(s.t for s in runs if len(s.t) == m)
    dof = max(s.dof for s in runs)
    nees = np.full((len(runs), m), np.nan)
    nis = np.zeros((len(runs), m))
    nisd = np.zeros((len(runs), m))
    for i, s in enumerate(runs):
        k = len(s.t)
        nees[i, :k] = s.nees
        ok = np.isfinite(s.nis) & (s.nis_dof > 0)
        nis[i, :k] = np.where(ok, s.nis, 0.0)
        nisd[i, :k] = np.where(ok, s.nis_dof, 0.0)
    alive = np.isfinite(nees)
    r = alive.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        anees = np.nansum(nees, axis=0) / np.where(r > 0, r * dof, np.nan)
        D = nisd.sum(axis=0)
        anis = nis.sum(axis=0) / np.where(D > 0, D, np.nan)
    lo, hi = _band(r * dof)
    nlo, nhi = _band(D)
    if not np.any(t >= t_min):
        t_min = 0.0  # as the metrics do: a flight shorter than its settle time counts whole
    cnt = (t >= t_min) & (r > 0)
    nees_frac = float(np.mean((anees[cnt] >= lo[cnt]) & (anees[cnt] <= hi[cnt]))) if cnt.any() else math.nan
    cn = cnt & (D > 0)
    nis_frac = float(np.mean((anis[cn] >= nlo[cn]) & (anis[cn] <= nhi[cn]))) if cn.any() else math.nan
    return Consistency(t, r, anees, lo, hi, anis, nlo, nhi, t_min, nees_frac, nis_frac)


def by_fault(result: SweepResult) -> dict[str, list[FlightSummary]]:
    """The summaries per fault arm, arms in task order (an arm with no summary back maps to an empty list)."""
    groups: dict[str, list[FlightSummary]] = {}
    for task in result.tasks:
        groups.setdefault(task.fault.label, [])
    for s in result.summaries:
        groups.setdefault(s.fault, []).append(s)
    return groups


def _nanstat(values: list, fn) -> float | None:
    a = np.array([v for v in values if v is not None], float)
    a = a[np.isfinite(a)]
    return float(fn(a)) if len(a) else None


def campaign_table(result: SweepResult) -> list[dict]:
    """Per fault: runs, survivals, peak position error and time to return within 5 cm (survivors).

    ``recovered`` counts survivors back within 5 cm by the end; recovery statistics are over those.
    """
    rows = []
    for label, group in by_fault(result).items():
        ok = [s for s in group if s.status == Status.OK]
        peaks = [s.metrics.get("fault_peak_err_m") for s in ok]
        recs = [s.metrics.get("recovery_time_s") for s in ok]
        rmse = [s.metrics.get("pos_rmse_m") for s in ok]
        recovered = [r for r in recs if r is not None and math.isfinite(r)]
        rows.append({
            "fault": label,
            "runs": len(group),
            "survived": len(ok),
            "survival": len(ok) / len(group) if group else math.nan,
            "onset_s": next((s.metrics.get("fault_onset_s") for s in group if s.metrics), None),
            "peak_err_median_m": _nanstat(peaks, np.median),
            "peak_err_max_m": _nanstat(peaks, np.max),
            "recovered": len(recovered),
            "recovery_median_s": _nanstat(recovered, np.median),
            "recovery_max_s": _nanstat(recovered, np.max),
            "pos_rmse_median_m": _nanstat(rmse, np.median),
            # plan flights: the goal reached, the energy spent, the keep-outs kept (survivors)
            "goal_err_median_m": _nanstat([s.metrics.get("goal_err_m") for s in ok], np.median),
            "goal_err_max_m": _nanstat([s.metrics.get("goal_err_m") for s in ok], np.max),
            "energy_median_J": _nanstat([s.metrics.get("energy_J") for s in ok], np.median),
            "clearance_min_m": _nanstat([s.metrics.get("min_clearance_m") for s in ok], np.min),
            "keepout_entered": sum(1 for s in ok if s.metrics.get("keepout_entered")),
            "statuses": {st: sum(1 for s in group if s.status == st) for st in sorted({s.status for s in group})},
            **_relaxed(group),
        })  # fmt: skip
    return rows


def _relaxed(group: list[FlightSummary]) -> dict:
    """Rotor losses flown down in a relaxed hover: landed, crashed, and their metrics; {} with neither.

    ``landed`` counts ``rotor_lost_landed`` (touchdown at most the landing bound), ``crashed`` the
    ``rotor_lost_crashed`` flights (on the ground faster than that: no landing). The deviation, settle and spin
    statistics are over the landed flights, as a campaign's errors are over its survivors; the touchdown speed's
    maximum is over the landed ones and, apart, over the crashed ones.
    """
    land = [s for s in group if s.status == Status.ROTOR_LOST_LANDED]
    crash = [s for s in group if s.status == Status.ROTOR_LOST_CRASHED]
    if not land and not crash:
        return {}
    m = [s.metrics for s in land]
    return {
        "landed": len(land),
        "crashed": len(crash),
        "relaxed_peak_dev_median_m": _nanstat([x.get("relaxed_peak_dev_m") for x in m], np.median),
        "relaxed_peak_dev_max_m": _nanstat([x.get("relaxed_peak_dev_m") for x in m], np.max),
        "relaxed_settle_median_s": _nanstat([x.get("relaxed_settle_s") for x in m], np.median),
        "spin_rate_median_rad_s": _nanstat([x.get("spin_rate_rad_s") for x in m], np.median),
        "touchdown_speed_max_m_s": _nanstat([x.get("touchdown_speed_m_s") for x in m], np.max),
        "crashed_touchdown_max_m_s": _nanstat([s.metrics.get("touchdown_speed_m_s") for s in crash], np.max),
        "rotor_lost_delay_max_s": _nanstat([s.metrics.get("rotor_lost_delay_s") for s in land + crash], np.max),
    }
