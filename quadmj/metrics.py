"""Flight metrics, computed against the true state (only here and in the log does truth appear).

``metrics.json`` names at least: ``status``, ``pos_rmse_m``, ``pos_max_err_m`` (after the settle time),
``z_mean_err_m``, ``est_pos_rmse_m``, ``nees_mean``, ``nees_band_frac``, ``nis_rejected``,
``energy_J``, ``rtf``. Sweeps, reports and CI checks read these names. ``stats_window`` says which part of
the flight the tracking and estimation statistics cover: ``"after settle"`` (from ``stats_from_s``), or the
whole flight when nothing was flown after ``run.settle_time`` (a short or diverged flight).

One implementation, streamed: :class:`MetricsAccumulator` takes the log chunk by chunk (a flight's
segments, or a run directory's chunks) in memory that does not grow with the flight, and gives what the
whole-log NumPy expressions give (sums compensated, so the split does not matter; maxima exact);
:func:`compute_metrics` is one accumulator fed the whole log. Memory: a few dozen numbers, plus per axis
the Pareto frontier of the relative-error candidates (:class:`MetricsAccumulator`), a handful of points.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from quadmj.chisq import chi2_ppf
from quadmj.errors import RunLogError

__all__ = ["compute_metrics", "nees_band", "MetricsAccumulator", "METRICS_ARRAYS"]

METRICS_ARRAYS = ("t", "state", "est", "ref", "nees", "nis", "nis_dof", "rejected", "energy", "power", "ctrl", "u_ref")
"""The log arrays the metrics read (a chunk given to :meth:`MetricsAccumulator.add` holds at least these)."""
_REL_FLOOR = 1e-9  # [m]: the relative error's threshold is 0.1 x max(max |p_ref|, this)


def nees_band(dof: int, prob: float = 0.95) -> tuple[float, float]:
    """Two-sided ``prob`` chi-square band of a single NEES sample with ``dof`` degrees of freedom."""
    a = (1 - prob) / 2
    return float(chi2_ppf(a, dof)), float(chi2_ppf(1 - a, dof))


def compute_metrics(
    log: Mapping[str, np.ndarray], qpos_adr: int, nx: int, settle_time: float, wall_time: float, status: str,
    helix_radius: float | None = None,
) -> dict:  # fmt: skip
    """Metrics of a (possibly partial) flight log held in memory: one :class:`MetricsAccumulator` fed all of it.

    Parameters
    ----------
    log : Mapping[str, numpy.ndarray]
        Arrays per :mod:`quadmj.runlog.schema` (at least :data:`METRICS_ARRAYS`).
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
        To express the error relative to the helix radius [m].

    A diverged flight's log may hold huge or non-finite values: its metrics come out inf / NaN (null in
    JSON) without floating-point warnings, so the CLI's one-line error stays one line.
    """
    acc = MetricsAccumulator(qpos_adr, nx, settle_time, helix_radius)
    acc.add(log)
    return acc.result(wall_time, status)


class _Sum:
    """A running sum of scalars or arrays, compensated (Neumaier) so that the split into chunks does not matter.

    Each chunk's partial sum (NumPy's pairwise) is added with its rounding error carried; non-finite sums
    (a diverged flight) are left as they are, inf and NaN as whole-log NumPy gives them.
    """

    def __init__(self, shape: tuple[int, ...] = ()) -> None:
        self.s = np.zeros(shape)
        self.c = np.zeros(shape)

    def add(self, x: np.ndarray | float) -> None:
        s = self.s
        t = s + x
        self.c = self.c + np.where(np.abs(s) >= np.abs(x), (s - t) + x, (x - t) + s)
        self.s = t

    @property
    def value(self) -> np.ndarray:
        return np.where(np.isfinite(self.s), self.s + self.c, self.s)


def _max(old: np.ndarray | None, new: np.ndarray) -> np.ndarray:
    """The running maximum, NaN-propagating like ``np.max``."""
    return new if old is None else np.maximum(old, new)


def _frontier(a: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Pareto frontier of the pairs (a_i, r_i): a pair is dropped when another has a >= and r >= its own.

    Returned with ``a`` decreasing and ``r`` strictly increasing; for any threshold T, the largest r among
    the pairs with a > T is the same over the frontier as over all pairs.
    """
    order = np.lexsort((-r, -a))  # a decreasing, ties by r decreasing
    a, r = a[order], r[order]
    best = np.maximum.accumulate(np.r_[-np.inf, r[:-1]])
    keep = r > best
    return a[keep], r[keep]


class _Window:
    """Sums and maxima over the rows of one statistics window (after the settle time, or the whole flight)."""

    def __init__(self) -> None:
        self.n = 0
        self.from_s: float | None = None  # time of its first row [s]
        self.e2 = _Sum()  # sum of |p - p_ref|^2 [m^2]
        self.e2_axis = _Sum((3,))
        self.ez = _Sum()  # sum of the z error [m]
        self.emax: np.ndarray | None = None  # max |p - p_ref| [m]
        self.emax_axis: np.ndarray | None = None
        self.ee2 = _Sum()  # sum of |p_est - p|^2 [m^2]
        self.ee2_axis = _Sum((3,))
        self.nees = _Sum()
        self.nees_n = 0
        self.nees_in = 0  # NEES samples inside the chi-square band
        self.nis = _Sum()  # sum of NIS / dof where the filter updated
        self.nis_n = 0
        # Relative error per axis: the frontier of the (|p_ref|, |err / p_ref|) candidates, and the largest
        # |p_ref| among candidates whose ratio is finite (whether a finite one is above the final threshold).
        self.rel_a = [np.empty(0) for _ in range(3)]
        self.rel_r = [np.empty(0) for _ in range(3)]
        self.rel_fin_a = np.full(3, -np.inf)

    def add(self, t, err, eerr, pr, nees, nis, dof, floor: np.ndarray, band: tuple[float, float]) -> None:
        """Add rows: times (n,), tracking and estimation errors (n, 3) [m], reference positions (n, 3) [m], ..."""
        n = len(t)
        if n == 0:
            return
        if self.from_s is None:
            self.from_s = float(t[0])
        self.n += n
        sq = err**2
        self.e2.add(np.sum(np.sum(sq, axis=1)))
        self.e2_axis.add(np.sum(sq, axis=0))
        self.ez.add(np.sum(err[:, 2]))
        self.emax = _max(self.emax, np.max(np.linalg.norm(err, axis=1)))
        self.emax_axis = _max(self.emax_axis, np.max(np.abs(err), axis=0))
        esq = eerr**2
        self.ee2.add(np.sum(np.sum(esq, axis=1)))
        self.ee2_axis.add(np.sum(esq, axis=0))
        fin = nees[np.isfinite(nees)]
        self.nees.add(np.sum(fin))
        self.nees_n += len(fin)
        self.nees_in += int(np.sum((fin >= band[0]) & (fin <= band[1])))
        ok = np.isfinite(nis) & (dof > 0)
        self.nis.add(np.sum(nis[ok] / dof[ok]))
        self.nis_n += int(np.sum(ok))
        for j in range(3):
            a = np.abs(pr[:, j])
            # A row at or below the floor is below the final threshold too (it only grows): never a candidate.
            cand = a > floor[j]
            a = a[cand]
            r = np.abs(err[cand, j] / pr[cand, j])
            finite = np.isfinite(r)
            if finite.any():
                self.rel_fin_a[j] = max(self.rel_fin_a[j], float(np.max(a[finite])))
            keep = ~np.isnan(r)  # NaN ratios are skipped by the whole-log nanmax; inf ones count
            fa, fr = _frontier(np.r_[self.rel_a[j], a[keep]], np.r_[self.rel_r[j], r[keep]])
            live = fa > floor[j]
            self.rel_a[j], self.rel_r[j] = fa[live], fr[live]

    def rel_max(self, threshold: np.ndarray) -> list[float | None]:
        """Per axis, the largest |err / p_ref| over the rows with |p_ref| > ``threshold`` (None: no finite one)."""
        out: list[float | None] = []
        for j in range(3):
            thr = threshold[j]
            if not self.rel_fin_a[j] > thr:  # also False for a NaN threshold (a NaN reference)
                out.append(None)
                continue
            out.append(float(np.max(self.rel_r[j][self.rel_a[j] > thr])))
        return out


class MetricsAccumulator:
    """Flight metrics accumulated chunk by chunk, equal to the whole-log expressions for any split.

    Parameters
    ----------
    qpos_adr : int
        Position of the free joint in qpos (the position is ``state[:, qpos_adr : qpos_adr + 3]``).
    nx : int
        Tangent dimension (the NEES degrees of freedom).
    settle_time : float
        Tracking and estimation statistics start at the first row with ``t >= settle_time`` [s].
    helix_radius : float, optional
        To express the error relative to the helix radius [m].

    Notes
    -----
    Two windows are accumulated, the rows after the settle time and (until the first such row) the whole
    flight, since only the end of the flight tells which one the statistics cover. The relative error's
    threshold, 0.1 x the flight's largest |p_ref| per axis, is known only at the end too: per axis the
    accumulator keeps the Pareto frontier of the (|p_ref|, |err / p_ref|) pairs seen (a pair is dropped when
    another has both larger; below 0.1 x the largest |p_ref| so far a pair can never count), which holds the
    exact answer for any final threshold in a few points for a flight (at worst, all the rows a ratio grows
    on as |p_ref| shrinks).
    """

    def __init__(self, qpos_adr: int, nx: int, settle_time: float, helix_radius: float | None = None) -> None:
        self.qpos_adr = int(qpos_adr)
        self.nx = int(nx)
        self.settle_time = float(settle_time)
        self.helix_radius = helix_radius
        self.band = nees_band(self.nx)
        self.n = 0
        self._t: list[float] = []  # the first two times [s] (the control step)
        self._t_last = np.nan
        self._after = _Window()
        self._whole: _Window | None = _Window()  # dropped once a row after the settle time is seen
        self._pr_max: np.ndarray | None = None  # max |p_ref| per axis [m], NaN-propagating
        self._rejected = _Sum()
        self._power = _Sum()
        self._u2 = _Sum()
        self._du2 = _Sum()
        self._energy_last = np.nan

    @property
    def steps(self) -> int:
        """Rows added so far."""
        return self.n

    def add(self, chunk: Mapping[str, np.ndarray]) -> None:
        """Add the next rows of the log (in flight order): at least the arrays of :data:`METRICS_ARRAYS`.

        Raises
        ------
        RunLogError
            The chunk lacks one of :data:`METRICS_ARRAYS`.
        """
        missing = [k for k in METRICS_ARRAYS if k not in chunk]
        if missing:
            raise RunLogError(f"the metrics need the log arrays {missing}")
        t = np.asarray(chunk["t"])
        n = len(t)
        if n == 0:
            return
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            self._add(chunk, t, n)

    def _add(self, chunk: Mapping[str, np.ndarray], t: np.ndarray, n: int) -> None:
        a = self.qpos_adr
        p = np.asarray(chunk["state"])[:, a : a + 3]
        pe = np.asarray(chunk["est"])[:, a : a + 3]
        pr = np.asarray(chunk["ref"])[:, a : a + 3]
        self.n += n
        self._t.extend(float(x) for x in t[: max(0, 2 - len(self._t))])
        self._t_last = float(t[-1])
        self._pr_max = _max(self._pr_max, np.max(np.abs(pr), axis=0))
        floor = 0.1 * np.maximum(self._pr_max, _REL_FLOOR)
        err, eerr = p - pr, pe - p
        nees, nis, dof = (np.asarray(chunk[k]) for k in ("nees", "nis", "nis_dof"))
        after = t >= self.settle_time
        if self._whole is not None and not after.any():
            self._whole.add(t, err, eerr, pr, nees, nis, dof, floor, self.band)
        elif self._whole is not None:
            self._whole = None  # the statistics will cover the rows after the settle time
        if after.any():
            sel = slice(None) if after.all() else after
            self._after.add(t[sel], err[sel], eerr[sel], pr[sel], nees[sel], nis[sel], dof[sel], floor, self.band)
        self._rejected.add(np.sum(chunk["rejected"]))
        self._power.add(np.sum(chunk["power"]))
        u = np.asarray(chunk["ctrl"])
        self._u2.add(np.sum(u**2))
        self._du2.add(np.sum((u - np.asarray(chunk["u_ref"])) ** 2))
        self._energy_last = float(np.asarray(chunk["energy"])[-1])

    def result(self, wall_time: float, status: str) -> dict:
        """The metrics of the rows added, as :func:`compute_metrics` gives them for the whole log.

        Parameters
        ----------
        wall_time : float
            Seconds the control loop took (for the real-time factor; 0 or less: none).
        status : str
            How the run ended.
        """
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return self._result(wall_time, status)

    def _result(self, wall_time: float, status: str) -> dict:
        n = self.n
        dt = self._t[1] - self._t[0] if n > 1 else 0.0
        out: dict = {"status": status, "steps": int(n), "sim_time_s": float(self._t_last + dt) if n > 1 else 0.0}
        if n < 2:
            return out
        out["settle_time_s"] = self.settle_time
        w = self._after
        if w.n:
            out["stats_from_s"] = w.from_s
            out["stats_window"] = "after settle"
        else:
            # Nothing flown after the settle time: the statistics cover the whole flight, and say so.
            w = self._whole
            out["stats_from_s"] = w.from_s
            out["stats_window"] = (
                f"whole flight: run.settle_time = {self.settle_time:g} s is not shorter than the "
                f"{out['sim_time_s']:g} s flown"
            )
        m = w.n
        out["pos_rmse_m"] = float(np.sqrt(w.e2.value / m))
        out["pos_rmse_axis_m"] = np.sqrt(w.e2_axis.value / m).tolist()
        out["pos_max_err_m"] = float(w.emax)
        out["pos_max_err_axis_m"] = w.emax_axis.tolist()
        out["z_mean_err_m"] = float(w.ez.value / m)
        # The seed's relative error (actual - commanded) / commanded, where the command is not near zero.
        out["rel_err_max_axis"] = w.rel_max(0.1 * np.maximum(self._pr_max, _REL_FLOOR))
        if self.helix_radius:
            out["pos_rmse_rel_radius"] = out["pos_rmse_m"] / self.helix_radius
        out["est_pos_rmse_m"] = float(np.sqrt(w.ee2.value / m))
        out["est_pos_rmse_axis_m"] = np.sqrt(w.ee2_axis.value / m).tolist()
        lo, hi = self.band
        out["nees_dof"] = self.nx
        out["nees_mean"] = float(w.nees.value / w.nees_n) if w.nees_n else None
        out["nees_band"] = [lo, hi]
        out["nees_band_frac"] = float(w.nees_in / w.nees_n) if w.nees_n else None
        out["nis_mean_normalized"] = float(w.nis.value / w.nis_n) if w.nis_n else None
        out["nis_rejected"] = int(self._rejected.value)
        out["energy_J"] = self._energy_last
        out["mean_power_W"] = float(self._power.value / n)
        out["control_effort_N2s"] = float(self._u2.value * dt)
        out["feedback_effort_N2s"] = float(self._du2.value * dt)
        out["wall_time_s"] = wall_time
        out["rtf"] = float(out["sim_time_s"] / wall_time) if wall_time > 0 else None
        return out
