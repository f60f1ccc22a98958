"""The receding-horizon gain window: TVLQR gains computed ahead of the vehicle, segment by segment.

A real vehicle computes its gains ahead of itself. The flight is flown in *segments* of ``S`` control steps;
the gains of the segment ``[k0, k1)`` come from the backward Riccati recursion (seed eqs. 13-15) over the
*window* ``[k0, k1 + W)``, whose terminal cost is the DARE solution at the window's end (the infinite-horizon
cost-to-go there, so a long window's gains equal the full-horizon schedule's). Every row is the same
computation as the full schedule's: the reference rows come from :class:`quadmj.reference.ReferenceSource`
(bit-identical to the whole-flight reference for a fixed heading), the linearization at each reference point
is MuJoCo's (:meth:`quadmj.plant.linearize.Linearizer.along`), done once per point and kept while the window still
covers it, and only the recursion is re-run over the window. The window length ``W`` is chosen from the closed
loop: the recursion forgets its terminal cost at the closed loop's contraction rate, so the gains within
``W`` steps of the window's start agree with the full-horizon ones (the README states the measured difference
on helix A).

Memory and work per segment are bounded by ``S + W`` steps whatever the flight's length. With
``horizon="full"`` the window is the whole flight: one backward recursion over the whole reference, computed
once (the option for short flights).

The reference can be replaced from a step on (:meth:`GainWindow.replace`): rows from that step are dropped and
later segments are computed along the new reference. That is the interface in-flight re-planning uses.

:class:`SegmentFeed` computes the segments ahead on a worker thread (the second core) while the loop flies the
current one; the numbers do not depend on the thread (each segment is a function of the reference only).
"""

from __future__ import annotations

import dataclasses
import queue
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from quadmj.config import LQRConfig, Riccati
from quadmj.control.riccati import augment_integral, dare_gain, riccati_augmented, riccati_ode
from quadmj.control.weights import bryson_weights
from quadmj.errors import ConfigError
from quadmj.plant import Plant
from quadmj.plant.linearize import Linearizer, interpolate_knots
from quadmj.reference import Reference, ReferenceSource

__all__ = ["Segment", "GainWindow", "SegmentFeed", "segment_bounds", "join_references", "owned", "blank_segment",
           "write_rows", "remap_controls", "remap_rows", "without_actuator"]  # fmt: skip


# A window whose last rows repeat its last pair exactly (a hover, a plan's final hold) takes their gains at the
# DARE's fixed point when the recursion's first step from the DARE solution moves it by at most this, relative
# (riccati_augmented's fixed_rtol): the DARE is solved to 1e-13 relative (DARE_RTOL)
FIXED_RTOL = 1e-10


@dataclass(frozen=True)
class Segment:
    """The reference rows and gains of control steps ``k0 .. k1-1``.

    Attributes
    ----------
    k0, k1 : int
        First step and the step after the last.
    ref : Reference
        Reference rows of these steps (``ref.t[0] = k0 dt``).
    L : numpy.ndarray
        (k1 - k0, nu, nz) gains, ``du_k = L_k [dx_k; xi_k]``.
    window_end : int
        The step after the window's last (its terminal cost sits there); ``n`` for the full horizon.
    spectral_radius : numpy.ndarray
        Spectral radius of the closed loop ``A_k + B_k L_k`` at every ``rho_every``-th step of the segment
        (:class:`GainWindow`; ``lqr.rho_every``, default 250).
    compute_s : float
        Wall time spent on this segment: reference, linearization and recursion [s].
    compute_cpu_s : float
        The CPU time of the thread that computed it, over the same work [s] (wall time less the waits for the GIL
        and for a core on a busy host).
    """

    k0: int
    k1: int
    ref: Reference
    L: np.ndarray
    window_end: int
    spectral_radius: np.ndarray
    compute_s: float
    compute_cpu_s: float = 0.0


def segment_bounds(n: int, size: int, first: int | None = None, grow: float | None = None,
                   unit: int = 1) -> list[tuple[int, int]]:  # fmt: skip
    """Split ``n`` steps into segments of ``size`` (the first of ``first`` steps when given).

    With ``grow``, the segments after the first grow from it by that factor each until they reach ``size``, each a
    whole number of ``unit`` steps (``size`` being one), so every boundary after the first lies a whole number of
    units after it: the worker computing segment ``i + 1`` while the loop flies segment ``i`` then keeps ahead from
    the start, the loop flying a step in about ``grow`` times the window's work for one.
    """
    out, k = [], 0
    step = first or size
    while k < n:
        out.append((k, min(n, k + step)))
        k = out[-1][1]
        step = size if grow is None else min(size, max(unit, unit * int(step * grow // unit)))
    return out


class GainWindow:
    """TVLQR gains over a receding window ahead of the vehicle.

    Parameters
    ----------
    plant : Plant
        The controller's model (linearized by finite differences of MuJoCo).
    source : ReferenceSource
        The flight's reference.
    cfg : LQRConfig
        Weights, integral action, terminal cost and Riccati form (``cfg.horizon``, ``cfg.window_s``).
    nsub : int
        Physics steps per control step.
    window_steps : int or None
        ``W``: recursion steps beyond each segment's end (``None``: the whole flight, the full schedule).
    memo_bytes : float
        Computed segments are kept for re-use while they fit in this many bytes [B].
    progress : callable, optional
        ``progress(k, n)`` during long linearizations (the full schedule's).
    lin_every : int, optional
        Linearize MuJoCo at every ``lin_every``-th reference row (and the last of each batch) and interpolate
        ``(A_k, B_k)`` between (:func:`~quadmj.plant.linearize.interpolate_knots`; 1: every row, exact).
        Default ``cfg.lin_every``; in-flight re-planning passes its own (``guidance.replan_lin_every``).
    lin_tol : float, optional
        A row to linearize whose state and feed-forward differ from the last linearized row's by at most this
        (each component, in its own units) re-uses that linearization (0: exact repeats only, a hover's).
        Default ``cfg.lin_tol``.
    rho_every : int, optional
        The closed loop's spectral radius (a diagnostic, ``Segment.spectral_radius``) at every ``rho_every``-th
        row of a segment (a 19 x 19 eigenvalue problem each). Default ``cfg.rho_every``; re-planning passes its
        period (one per take-over).
    """

    def __init__(
        self, plant: Plant, source: ReferenceSource, cfg: LQRConfig, nsub: int, window_steps: int | None,
        memo_bytes: float = 0.0, progress=None, lin_every: int | None = None, rho_every: int | None = None,
        lin_tol: float | None = None,
    ) -> None:  # fmt: skip
        if window_steps is not None and window_steps < 1:
            raise ConfigError(f"the gain window must span at least one control step, got {window_steps}")
        lin_every = cfg.lin_every if lin_every is None else lin_every
        lin_tol = cfg.lin_tol if lin_tol is None else lin_tol
        if lin_every < 1:
            raise ConfigError(f"lin_every must be >= 1, got {lin_every}")
        if not lin_tol >= 0:
            raise ConfigError(f"lin_tol must be >= 0, got {lin_tol}")
        self.lin_every, self.lin_tol = int(lin_every), float(lin_tol)
        self.rho_every = max(1, int(cfg.rho_every if rho_every is None else rho_every))
        self.plant, self.source, self.cfg, self.nsub = plant, source, cfg, int(nsub)
        self.window_steps = window_steps
        self.dt = source.dt
        self.Q, self.R = bryson_weights(plant, cfg, self.dt)
        if cfg.terminal not in ("dare", "q"):
            raise ConfigError(f"lqr.terminal must be 'dare' or 'q', got {cfg.terminal!r}")
        self._lin = Linearizer(plant)
        self._lock = threading.Lock()
        self._progress = progress
        # Segments already computed, kept while they fit in memo_bytes: a second flight along the same
        # reference (a sweep's next seed) re-uses them instead of computing them again.
        self.memo_bytes = float(memo_bytes)
        self._memo: dict[tuple[int, int], Segment] = {}
        self._memo_size = 0.0
        self._dare_last: tuple[tuple[bytes, bytes], np.ndarray] | None = None  # last terminal point, its DARE
        # The cached rows' (A_k, B_k) in the first c1 - c0 rows of two buffers that grow to the largest span asked
        # (segment plus window, S + W rows): a new segment moves the window's rows it keeps to the front and
        # linearizes into the rows after them, instead of concatenating the whole cache (7.7 MB a segment on os4).
        self._Abuf = np.empty((0, plant.nx, plant.nx))
        self._Bbuf = np.empty((0, plant.nx, plant.nu))
        self._clear()

    @property
    def n(self) -> int:
        """Control steps of the flight."""
        return self.source.n

    @property
    def full(self) -> bool:
        """True when the window is the whole flight."""
        return self.window_steps is None or self.window_steps >= self.source.n

    def _clear(self) -> None:
        self._c0 = self._c1 = 0  # cached rows: steps c0 .. c1-1
        self._ref: Reference | None = None  # their reference rows, one block; their (A_k, B_k): _A, _B
        self._L_full: np.ndarray | None = None  # the full horizon's gains, once computed

    @property
    def _A(self) -> np.ndarray:
        """(c1 - c0, nx, nx) the cached rows' A_k (a view of the buffer)."""
        return self._Abuf[: self._c1 - self._c0]

    @property
    def _B(self) -> np.ndarray:
        """(c1 - c0, nx, nu) the cached rows' B_k (a view of the buffer)."""
        return self._Bbuf[: self._c1 - self._c0]

    def replace(self, k_from: int, source: ReferenceSource) -> None:
        """Fly ``source`` from step ``k_from`` on: cached rows from there are dropped, later segments follow it.

        Steps before ``k_from`` keep their rows (a segment already handed to the loop is not changed). The
        new source must have the same step and length.
        """
        if source.dt != self.source.dt or source.n != self.source.n:
            raise ConfigError("a replacement reference must keep the flight's control step and length")
        with self._lock:
            self.source = source
            self._L_full = None
            self._memo.clear()
            self._memo_size = 0.0
            if k_from <= self._c0:
                self._clear()
            elif k_from < self._c1:
                keep = k_from - self._c0
                self._ref = _rows(self._ref, 0, keep)
                self._c1 = k_from

    def _extend(self, k0: int, e: int) -> None:
        """Make the cache hold steps ``k0 .. e-1`` (drop rows before ``k0``, compute the missing ones)."""
        if k0 < self._c0 or k0 > self._c1:  # a jump back or past the cache: start over
            self._clear()
            self._c0 = self._c1 = k0
        if k0 > self._c0:
            drop, keep = k0 - self._c0, self._c1 - k0
            self._ref = _rows(self._ref, drop, len(self._ref.t)) if keep > 0 else None
            self._Abuf[:keep] = self._Abuf[drop : drop + keep]
            self._Bbuf[:keep] = self._Bbuf[drop : drop + keep]
            self._c0 = k0
        if e > self._c1:
            new = self.source.window(self._c1, e)
            have, size = self._c1 - self._c0, e - self._c0
            if size > len(self._Abuf):  # grow to the span asked, keeping the cached rows
                for name in ("_Abuf", "_Bbuf"):
                    old = getattr(self, name)
                    buf = np.empty((size, *old.shape[1:]))
                    buf[:have] = old[:have]
                    setattr(self, name, buf)
            A, B = self._Abuf[have:size], self._Bbuf[have:size]
            self._linearize(new, A, B)
            if self.source.dead:  # a lost actuator: the gains are re-solved without it (its input does nothing)
                B[:, :, list(self.source.dead)] = 0.0
            self._ref = new if self._ref is None else join_references([self._ref, new])
            self._c1 = e

    def _linearize(self, ref: Reference, A: np.ndarray, B: np.ndarray) -> None:
        """MuJoCo's (A_k, B_k) at each row, into ``A`` and ``B``: at the knots, the cubic between.

        The knots are every ``lin_every``-th row and the last. A knot whose row repeats the last linearized one within
        ``lin_tol`` re-uses its linearization: the linearization is a function of the row's state and feed-forward
        alone, so with ``lin_tol = 0`` (a hover's repeated rows) the re-use is exact.
        """
        st, u = ref.state, ref.u
        n = len(st)
        knots = np.unique(np.r_[np.arange(0, n, self.lin_every), n - 1])
        src = _repeats(np.concatenate([st[knots], u[knots]], axis=1), self.lin_tol)  # each knot's linearized knot
        new = np.flatnonzero(src == np.arange(len(knots)))
        A1, B1 = self._lin.along(st[knots[new]], u[knots[new]], self.nsub, self._progress)
        slot = np.cumsum(src == np.arange(len(knots))) - 1  # position of each knot's source among the new ones
        KA, KB = A1[slot[src]], B1[slot[src]]
        if len(knots) == n:
            A[:], B[:] = KA, KB
            return
        interpolate_knots(knots, KA, KB, A, B)

    def segment(self, k0: int, k1: int) -> Segment:
        """Reference rows and gains of steps ``k0 .. k1-1`` (``k1 - k0 >= 1``)."""
        tic, cpu = time.perf_counter(), time.thread_time()
        n = self.n
        if not 0 <= k0 < k1 <= n:
            raise ValueError(f"segment {k0}..{k1} outside 0..{n}")
        with self._lock:
            hit = self._memo.get((k0, k1))
            if hit is not None:
                return dataclasses.replace(hit, compute_s=0.0, compute_cpu_s=0.0)
            if self.full:
                if self._L_full is None:
                    self._extend(0, n)
                    self._L_full = self._gains(0, n)
                rows = slice(k0, k1)
                L = self._L_full[rows]
                ref = _rows(self._ref, k0, k1)
                A, B = self._A[rows], self._B[rows]
                end = n
            else:
                end = min(n, k1 + int(self.window_steps))
                self._extend(k0, end)
                L = self._gains(k0, end)[: k1 - k0]
                ref = _rows(self._ref, 0, k1 - k0)
                A, B = self._A[: k1 - k0], self._B[: k1 - k0]
            idx = np.arange(0, k1 - k0, self.rho_every)
            Az, Bz = self._augment(A[idx], B[idx])
            rho = np.abs(np.linalg.eigvals(Az + Bz @ L[idx])).max(axis=1)
            seg = Segment(k0, k1, ref, np.ascontiguousarray(L), end, rho, time.perf_counter() - tic,
                          time.thread_time() - cpu)  # fmt: skip
            size = float(seg.L.nbytes + ref.state.nbytes + ref.u.nbytes + ref.acc.nbytes + 3 * ref.t.nbytes)
            if self._memo_size + size <= self.memo_bytes:
                self._memo[(k0, k1)] = seg
                self._memo_size += size
        return seg

    def _augment(self, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The controller's pairs: with the position integral when it has integral action."""
        return augment_integral(A, B, self.dt) if self.cfg.integral else (A, B)

    def _gains(self, k0: int, e: int) -> np.ndarray:
        """Gains over the cached steps ``k0 .. e-1`` (the cache starts at ``k0``), terminal cost at ``e - 1``."""
        i0, i1 = k0 - self._c0, e - self._c0
        A, B = self._A[i0:i1], self._B[i0:i1]
        Q, R = self.Q, self.R
        if self.cfg.terminal == "dare":
            Ae, Be = self._augment(A[-1], B[-1])
            key = (Ae.tobytes(), Be.tobytes())
            try:
                # The same terminal point as the last window's (a hover, a plan's end): its cost-to-go, exactly.
                QT = self._dare_last[1] if self._dare_last is not None and self._dare_last[0] == key else None
                if QT is None:
                    QT = dare_gain(Ae, Be, Q, R)[1]
                    self._dare_last = (key, QT)
            except (np.linalg.LinAlgError, ValueError) as exc:
                t_end = (e - 1) * self.dt
                raise ConfigError(
                    f"no stabilizing terminal cost at t = {t_end:.3f} s of the reference: {exc}"
                ) from None
        else:
            QT = Q.copy()
        m = len(A)
        if self.cfg.riccati == Riccati.DISCRETE:
            # The augmented recursion without forming the augmented pairs (compiled, releases the GIL).
            L = np.empty((m, B.shape[2], Q.shape[0]))
            fixed = FIXED_RTOL if self.cfg.terminal == "dare" else 0.0  # QT is the last pair's own DARE solution
            if riccati_augmented(A, B, self.dt, 3 if self.cfg.integral else 0, Q, R, QT, L, fixed) < 0:
                raise ConfigError("the Riccati recursion met an input weight that is not positive definite")
            return L
        Az, Bz = self._augment(A, B)
        nz = Az.shape[1]
        grid = self.dt * np.arange(m + 1)
        L, _ = riccati_ode((Az - np.eye(nz)) / self.dt, Bz / self.dt, Q / self.dt, R / self.dt, QT, grid)
        return L


def _repeats(rows: np.ndarray, tol: float) -> np.ndarray:
    """Each row's source: the last row not re-used when the row is within ``tol`` of it (each component), else itself.

    ``tol = 0``: exact repeats only (a run of equal rows goes back to its first).
    """
    src = np.empty(len(rows), dtype=np.int64)
    if tol == 0.0:  # exact repeats: a run of equal rows goes back to its first
        new = np.ones(len(rows), dtype=bool)
        new[1:] = np.any(rows[1:] != rows[:-1], axis=1)
        first = np.flatnonzero(new)
        return first[np.cumsum(new) - 1]
    last = 0
    for i in range(len(rows)):
        if i and np.abs(rows[i] - rows[last]).max() <= tol:
            src[i] = last
        else:
            src[i] = last = i
    return src


def _rows(ref: Reference, i0: int, i1: int) -> Reference:
    """Rows ``i0 .. i1-1`` of a reference (copies, so a cache trim cannot change a segment handed out)."""
    return Reference(
        t=ref.t[i0:i1].copy(), dt=ref.dt, state=np.ascontiguousarray(ref.state[i0:i1]), u=np.ascontiguousarray(
            ref.u[i0:i1]), acc=ref.acc[i0:i1].copy(), tilt=ref.tilt[i0:i1].copy(), kind=ref.kind, params=ref.params,
        residual=ref.residual,
    )  # fmt: skip


def join_references(refs: Sequence[Reference]) -> Reference:
    """One reference from consecutive row blocks (a single block is returned as it is)."""
    if len(refs) == 1:
        return refs[0]
    r0 = refs[0]
    return Reference(
        t=np.concatenate([r.t for r in refs]), dt=r0.dt, state=np.concatenate([r.state for r in refs]),
        u=np.concatenate([r.u for r in refs]), acc=np.concatenate([r.acc for r in refs]),
        tilt=np.concatenate([r.tilt for r in refs]), kind=r0.kind, params=r0.params,
        residual=max(r.residual for r in refs),
    )  # fmt: skip


class SegmentFeed:
    """The flight's segments, computed in order ahead of the loop (on a worker thread when ``threaded``).

    Parameters
    ----------
    window : GainWindow
        Where segments come from.
    bounds : sequence of (int, int)
        The segments' step ranges, in flight order.
    ahead : int
        Segments computed beyond the one being flown (bounded memory).
    threaded : bool
        Compute on a worker thread (the compiled recursion, linearization and MuJoCo calls release the GIL,
        so it runs on the second core); otherwise each :meth:`get` computes its segment in the caller.
    first : Segment, optional
        Segment 0 already computed (by ``prepare``).

    Notes
    -----
    An exception on the worker (an infeasible reference found ahead, for instance) is raised by the
    :meth:`get` of that segment, in the loop's thread.
    """

    def __init__(
        self, window: GainWindow, bounds: Sequence[tuple[int, int]], ahead: int = 2, threaded: bool = True,
        first: Segment | None = None,
    ) -> None:  # fmt: skip
        self.window = window
        self.bounds = list(bounds)
        self.threaded = threaded
        self.wait_s = 0.0  # time the loop waited for a segment [s]
        self.compute_s = 0.0  # worker time spent computing segments [s]
        self.compute_cpu_s = 0.0  # the worker thread's CPU time over the same [s]
        self._first = first
        self._next = 0
        self._q: queue.Queue = queue.Queue(maxsize=max(1, ahead))
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._work, args=(1 if first is not None else 0,),
                                            name="quadmj-gain-window", daemon=True)  # fmt: skip
            self._thread.start()

    def _work(self, start: int) -> None:
        for i in range(start, len(self.bounds)):
            if self._stop.is_set():
                return
            try:
                item: object = self.window.segment(*self.bounds[i])
            except BaseException as exc:  # noqa: BLE001 - handed to the loop's thread
                item = exc
            while not self._stop.is_set():
                try:
                    self._q.put(item, timeout=0.1)
                    break
                except queue.Full:
                    continue
            if isinstance(item, BaseException):
                return

    def get(self) -> Segment:
        """The next segment in flight order (waits for the worker when it is behind)."""
        i = self._next
        if i >= len(self.bounds):
            raise IndexError("no segment left")
        self._next += 1
        if i == 0 and self._first is not None:
            seg = self._first
        elif self._thread is None:
            seg = self.window.segment(*self.bounds[i])
        else:
            tic = time.perf_counter()
            item = self._q.get()
            self.wait_s += time.perf_counter() - tic
            if isinstance(item, BaseException):
                raise item
            seg = item
        self.compute_s += seg.compute_s
        self.compute_cpu_s += seg.compute_cpu_s
        return seg

    def replace(self, k_from: int, source: ReferenceSource) -> None:
        """Fly ``source`` from step ``k_from`` on: segments not yet handed out are recomputed along it.

        The worker is stopped, what it computed ahead is dropped, the window replaces its reference
        (:meth:`GainWindow.replace`) and the worker starts again from the next segment. A segment already
        handed out is the caller's to redo from ``k_from`` (``window.segment(k_from, k1)``).
        """
        threaded = self._thread is not None
        self.close()
        self.window.replace(k_from, source)
        self._q = queue.Queue(maxsize=self._q.maxsize)
        self._stop = threading.Event()
        if threaded and self._next < len(self.bounds):
            self._thread = threading.Thread(target=self._work, args=(self._next,), name="quadmj-gain-window",
                                            daemon=True)  # fmt: skip
            self._thread.start()

    def close(self) -> None:
        """Stop the worker (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            while True:  # unblock a worker waiting on a full queue
                try:
                    self._q.get_nowait()
                except queue.Empty:
                    break
            self._thread.join(timeout=30)
            self._thread = None


def owned(seg: Segment) -> Segment:
    """A segment with its own row arrays (take-overs write into them; the window's cache stays as it was)."""
    r = seg.ref
    ref = Reference(t=r.t.copy(), dt=r.dt, state=r.state.copy(), u=r.u.copy(), acc=r.acc.copy(), tilt=r.tilt.copy(),
                    kind=r.kind, params=r.params, residual=r.residual)  # fmt: skip
    return Segment(seg.k0, seg.k1, ref, seg.L.copy(), seg.window_end, seg.spectral_radius, seg.compute_s,
                   seg.compute_cpu_s)  # fmt: skip


def blank_segment(plant: Plant, source: ReferenceSource, integral: bool, k0: int, k1: int) -> Segment:
    """A segment of steps ``k0 .. k1-1`` whose rows are all to come from elsewhere (NaN until written)."""
    n, dt = k1 - k0, source.dt
    nz = plant.nx + (3 if integral else 0)
    ref = Reference(t=dt * np.arange(k0, k1), dt=dt, state=np.full((n, plant.ns), np.nan),
                    u=np.full((n, plant.nu), np.nan), acc=np.full((n, 3), np.nan), tilt=np.full(n, np.nan),
                    kind=source.flat.kind, params=source.flat.params, residual=0.0)  # fmt: skip
    return Segment(k0, k1, ref, np.full((n, plant.nu, nz), np.nan), k1, np.zeros(1), 0.0)


def write_rows(seg: Segment, src: Segment) -> None:
    """Copy ``src``'s rows and gains into ``seg`` (in place: the compiled loop's views see them)."""
    j0, j1 = src.k0 - seg.k0, src.k1 - seg.k0
    if not (0 <= j0 < j1 <= seg.k1 - seg.k0):
        raise ValueError(f"take-over rows {src.k0}..{src.k1} outside the segment {seg.k0}..{seg.k1}")
    seg.ref.state[j0:j1] = src.ref.state
    seg.ref.u[j0:j1] = src.ref.u
    seg.ref.acc[j0:j1] = src.ref.acc
    seg.ref.tilt[j0:j1] = src.ref.tilt
    seg.L[j0:j1] = src.L


def remap_controls(seg: Segment, P: np.ndarray, plant: Plant, j0: int) -> Segment:
    """A copy of ``seg`` whose rows ``j0..`` command ``P u`` (a re-allocation, e.g. without a lost rotor).

    Gains ``P L``, feed-forward ``P u_ref``, the reference activations mapped alike (:func:`remap_rows`).
    """
    ref = dataclasses.replace(seg.ref, u=seg.ref.u.copy(), state=seg.ref.state.copy())
    out = dataclasses.replace(seg, L=seg.L.copy(), ref=ref)
    remap_rows(out, P, plant, j0, len(out.L))
    return out


def remap_rows(seg: Segment, P: np.ndarray, plant: Plant, j0: int, j1: int) -> None:
    """Rows ``j0 .. j1-1`` of ``seg`` commanding ``P u`` instead of ``u``, in place (a segment the flight owns)."""
    rows = slice(j0, j1)
    seg.L[rows] = np.einsum("ab,kbz->kaz", P, seg.L[rows])
    seg.ref.u[rows] = seg.ref.u[rows] @ P.T
    if plant.na:
        a0 = plant.model.nq + plant.model.nv
        full = np.zeros((j1 - j0, plant.nu))
        full[:, plant.act_ids] = seg.ref.state[rows, a0:]
        seg.ref.state[rows, a0:] = (full @ P.T)[:, plant.act_ids]


def without_actuator(window: GainWindow, seg: Segment, j0: int,
                     col: int | tuple[int, ...]) -> tuple[Segment, GainWindow] | None:  # fmt: skip
    """Segment ``seg`` flown without actuator(s) ``col`` (lost rotors) from its row ``j0`` on, and the next window.

    None when the others cannot fly the reference (an :class:`~quadmj.errors.InfeasibleReference`). The window is
    ``window``'s reference and settings with the actuator dead: its allocation zero and its input column zeroed,
    so the gains are re-solved (the Riccati recursion) for the actuators left.
    """
    from quadmj.errors import InfeasibleReference

    src = window.source.replaced(window.source.flat, own_data=True, dead=col if isinstance(col, tuple) else (col,))
    win = GainWindow(window.plant, src, window.cfg, window.nsub, window.window_steps)
    try:
        new = win.segment(seg.k0 + j0, seg.k1)
    except InfeasibleReference:
        return None
    out = owned(seg)
    write_rows(out, new)
    return out, win
