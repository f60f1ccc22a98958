"""The receding-horizon gain window: the compiled recursion, windowed references and gains against the whole flight's.

Oracles: the NumPy recursion (``tests/oracles/riccati_numpy.py``), the whole-flight reference
(:func:`quadmj.reference.build_reference`) and the full-horizon schedule (``lqr.horizon = "full"``).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from quadmj.config import LQRConfig, ReferenceConfig, ReferenceKind, YawPolicy, load_scenario
from quadmj.control.gain_window import GainWindow, SegmentFeed, segment_bounds
from quadmj.control.riccati import augment_integral, riccati_augmented, riccati_recursion
from quadmj.errors import InfeasibleReference
from quadmj.plant import Plant
from quadmj.plant.linearize import interpolate_knots
from quadmj.reference import FlatOutputs, ReferenceSource, build_reference, flat_outputs
from tests.oracles.riccati_numpy import riccati_recursion as riccati_numpy

DT = 0.002


def test_compiled_recursion_matches_the_numpy_oracle() -> None:
    """A random time-varying system: gains and cost-to-go agree with the plain NumPy recursion to rounding."""
    rng = np.random.default_rng(3)
    N, n, m = 40, 7, 3
    A = np.eye(n) + 0.05 * rng.standard_normal((N, n, n))
    B = 0.1 * rng.standard_normal((N, n, m))
    Q, R, QT = np.diag(rng.uniform(0.5, 2, n)), np.diag(rng.uniform(0.5, 2, m)), 3 * np.eye(n)
    L, P = riccati_recursion(A, B, Q, R, QT)
    L0, P0 = riccati_numpy(A, B, Q, R, QT)
    np.testing.assert_allclose(L, L0, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(P, P0, rtol=1e-10, atol=1e-12)


def _source(os4: Plant, duration: float, **ref) -> ReferenceSource:
    cfg = ReferenceConfig(**ref)
    return ReferenceSource(os4, flat_outputs(cfg), duration, DT, cfg.tilt_max_deg)


@pytest.mark.parametrize("yaw", [YawPolicy.FIXED, YawPolicy.TANGENT])
def test_reference_windows_are_the_whole_flights_rows(os4: Plant, yaw: YawPolicy) -> None:
    """Windows of any split give the whole-grid rows: bit for bit with a fixed heading.

    A tangent heading is unwrapped from each window's start, so it may differ by whole turns; the attitude
    (a quaternion of the heading) then differs by rounding only.
    """
    kw = {"kind": ReferenceKind.HELIX, "radius": 1.5, "period": 6.0, "climb_rate": 0.1, "yaw_policy": yaw}
    src = _source(os4, 4.0, **kw)
    whole = build_reference(os4, flat_outputs(ReferenceConfig(**kw)), 4.0, DT)
    cuts = [0, 1, 137, 138, 900, 1733, src.n]
    state = np.concatenate([src.window(a, b).state for a, b in zip(cuts[:-1], cuts[1:], strict=True)])
    u = np.concatenate([src.window(a, b).u for a, b in zip(cuts[:-1], cuts[1:], strict=True)])
    if yaw == YawPolicy.FIXED:
        np.testing.assert_array_equal(state, whole.state)
        np.testing.assert_array_equal(u, whole.u)
    else:
        np.testing.assert_allclose(state, whole.state, rtol=0, atol=1e-9)
        np.testing.assert_allclose(u, whole.u, rtol=0, atol=1e-8)


@pytest.mark.parametrize("airframe", ["tests/data/x2_style.xml", "x250"])
def test_windows_are_exact_for_any_com_offset(airframe: str) -> None:
    """The halo follows the CoM: off the body origin (x2-style, 5 cm) the force reaches as far as the angular
    acceleration in every iteration, at the origin (x250) only through the rates; both give whole-grid rows
    bit for bit on a minimum-jerk move (any reach beyond the halo changes rows by rounding or more)."""
    plant = Plant.from_path(airframe)
    kw = {"kind": ReferenceKind.POINT, "position": (0.0, 0.0, 1.0), "goal": (0.6, -0.4, 1.1), "move_time": 2.0}
    cfg = ReferenceConfig(**kw)
    src = ReferenceSource(plant, flat_outputs(cfg), 2.5, DT, cfg.tilt_max_deg)
    whole = build_reference(plant, flat_outputs(cfg), 2.5, DT)
    offset = bool(np.any(plant.com_offset != 0))
    assert offset == (airframe != "x250")
    smooth = 2 + 2 * (src.win // 2)
    assert src.halo == 1 + (src.iterations * smooth + 8 if offset else src.iterations + smooth + 8)  # 1: the guess
    cuts = [0, 1, 97, 98, 400, 733, src.n]
    for key in ("state", "u"):
        rows = np.concatenate([getattr(src.window(a, b), key) for a, b in zip(cuts[:-1], cuts[1:], strict=True)])
        np.testing.assert_array_equal(rows, getattr(whole, key))


def test_window_gains_converge_to_the_full_horizon(os4: Plant) -> None:
    """Helix A's gains over a 1 s window differ from the full-horizon schedule's by < 1e-6 (relative).

    The recursion forgets its terminal cost at the closed loop's contraction rate; the DARE terminal cost makes
    even a short window close (measured: 2e-4 at 0.1 s, 2e-6 at 0.5 s, 1.2e-7 at 1 s, 1e-8 at 2 s). At the
    flight's end both windows end on the same terminal cost.
    """
    cfg = load_scenario("helix-a", overrides=["run.duration=8"])
    src = ReferenceSource(os4, flat_outputs(cfg.reference), 8.0, DT, cfg.reference.tilt_max_deg)
    full = GainWindow(os4, src, cfg.lqr, 1, None).segment(0, src.n)
    win = GainWindow(os4, src, cfg.lqr, 1, 500)
    bounds = segment_bounds(src.n, 1300)
    segs = [win.segment(a, b) for a, b in bounds]
    L = np.concatenate([s.L for s in segs])
    rel = np.linalg.norm(L - full.L, axis=(1, 2)) / np.linalg.norm(full.L, axis=(1, 2))
    assert rel.max() < 1e-6
    assert rel.max() > 0  # the window is not secretly the full horizon
    np.testing.assert_array_equal(np.concatenate([s.ref.state for s in segs]), full.ref.state)
    assert [s.window_end for s in segs] == [min(src.n, b + 500) for _, b in bounds]


def test_a_window_as_long_as_the_flight_is_the_full_schedule(os4: Plant) -> None:
    """With W >= N the window mode takes the full-horizon path: the same gains exactly."""
    cfg = load_scenario("helix-a", overrides=["run.duration=1"])
    src = ReferenceSource(os4, flat_outputs(cfg.reference), 1.0, DT)
    a = GainWindow(os4, src, cfg.lqr, 1, None).segment(0, src.n)
    b = GainWindow(os4, src, cfg.lqr, 1, 10 * src.n)
    np.testing.assert_array_equal(np.concatenate([b.segment(x, y).L for x, y in segment_bounds(src.n, 123)]), a.L)


def test_replace_flies_the_new_reference_from_its_step_on(os4: Plant) -> None:
    """The re-planning interface: rows before the step keep the old reference, rows from it follow the new one."""
    lqr = LQRConfig()
    old = _source(os4, 3.0, kind=ReferenceKind.HOVER, position=(0.0, 0.0, 1.0))
    new = _source(os4, 3.0, kind=ReferenceKind.HOVER, position=(0.0, 0.0, 1.5))
    win = GainWindow(os4, old, lqr, 1, 200)
    s0 = win.segment(0, 500)
    win.segment(500, 1000)  # cached rows reach 1200
    win.replace(700, new)
    s1 = win.segment(500, 1000)
    z = os4.qpos_adr + 2
    np.testing.assert_array_equal(s1.ref.state[:200, z], 1.0)
    np.testing.assert_array_equal(s1.ref.state[200:, z], 1.5)
    assert np.array_equal(s0.ref.state[:, z], np.full(500, 1.0))
    fresh = GainWindow(os4, new, lqr, 1, 200).segment(1000, 1400)
    # past the splice: the new reference's gains (to rounding: the two caches' knots sit on different rows, and the
    # cubic between knots sums four weights whose total is 1 to rounding)
    got = win.segment(1000, 1400).L
    assert np.abs(got - fresh.L).max() <= 1e-10 * np.abs(fresh.L).max()


def test_the_threaded_feed_gives_the_same_segments(os4: Plant) -> None:
    """Segments computed on the worker thread are the ones computed in the caller (a function of the reference)."""
    cfg = load_scenario("helix-a", overrides=["run.duration=2"])
    src = ReferenceSource(os4, flat_outputs(cfg.reference), 2.0, DT)
    bounds = segment_bounds(src.n, 300)
    out = []
    for threaded in (True, False):
        feed = SegmentFeed(GainWindow(os4, src, cfg.lqr, 1, 150, memo_bytes=0), bounds, threaded=threaded)
        out.append([feed.get() for _ in bounds])
        feed.close()
    for a, b in zip(*out, strict=True):
        np.testing.assert_array_equal(a.L, b.L)
        np.testing.assert_array_equal(a.ref.u, b.ref.u)


def test_an_infeasible_reference_ahead_is_raised_by_the_feed(os4: Plant) -> None:
    """A reference that becomes infeasible after the first segments: the worker's typed error reaches the loop's
    thread at the segment that holds it, naming the time; the segments before it come through."""

    def fn(t: np.ndarray):
        n = len(t)
        acc = np.zeros((n, 3))
        acc[t >= 1.5, 0] = 40.0  # 4 g sideways from t = 1.5 s: beyond any tilt limit
        return np.tile([0.0, 0.0, 1.0], (n, 1)), np.zeros((n, 3)), acc

    src = ReferenceSource(os4, FlatOutputs(fn=fn, kind="test"), 3.0, DT)
    bounds = segment_bounds(src.n, 400)  # 0.8 s segments: 1.5 s lies in the second (with the 0.2 s window)
    feed = SegmentFeed(GainWindow(os4, src, LQRConfig(), 1, 100), bounds, threaded=True)
    try:
        assert feed.get().k0 == 0
        with pytest.raises(InfeasibleReference, match=r"at t = 1\.[45]\d* s"):
            feed.get()
    finally:
        feed.close()


def test_the_contact_screen_never_misses_a_contact(tmp_path) -> None:
    """The compiled inverse dynamics cannot see contacts; the screen picks the rows that could have one. Over random
    poses near and far from the floor, every pose MuJoCo finds in contact is among them, and far rows are not.
    (The shipped OS4's geoms do not collide at all: here every geom of its scene is made to.)"""
    import mujoco

    from quadmj.reference import _ContactScreen

    spec = mujoco.MjSpec.from_file(Plant.from_path("os4").source)
    for g in spec.geoms:
        g.contype, g.conaffinity = 1, 1
    f = tmp_path / "colliding.xml"
    f.write_text(spec.to_xml())
    os4 = Plant.from_path(str(f))
    screen = _ContactScreen(os4)
    assert not screen.every_row
    rng = np.random.default_rng(7)
    n = 3000
    p = np.c_[rng.uniform(-3, 3, (n, 2)), rng.uniform(-0.3, 2.0, n)]
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    m, d = os4.model, mujoco.MjData(os4.model)
    qa = os4.qpos_adr
    touching = []
    for k in range(n):
        d.qpos[qa : qa + 3], d.qpos[qa + 3 : qa + 7] = p[k], q[k]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        if d.ncon:
            touching.append(k)
    flagged = set(screen.rows(p).tolist())
    assert touching and set(touching) <= flagged
    assert len(flagged) < 0.5 * n  # it screens: most rows are far from everything
    assert not np.any(np.isin(np.flatnonzero(p[:, 2] > 1.0), list(flagged)))


def test_the_feed_follows_a_replaced_reference(os4: Plant) -> None:
    """After ``SegmentFeed.replace`` the segments still to come follow the new reference, whatever the worker had
    computed ahead; the ones handed out before are unchanged."""
    lqr = LQRConfig()
    old = _source(os4, 2.0, kind=ReferenceKind.HOVER, position=(0.0, 0.0, 1.0))
    new = _source(os4, 2.0, kind=ReferenceKind.HOVER, position=(0.5, 0.0, 1.2))
    bounds = segment_bounds(old.n, 200)
    for threaded in (True, False):
        feed = SegmentFeed(GainWindow(os4, old, lqr, 1, 100), bounds, ahead=3, threaded=threaded)
        try:
            first = feed.get()
            time.sleep(0.2 if threaded else 0.0)  # let the worker run ahead along the old reference
            feed.replace(200, new)
            rest = [feed.get() for _ in bounds[1:]]
        finally:
            feed.close()
        assert np.all(first.ref.state[:, os4.qpos_adr + 2] == 1.0)
        for seg in rest:
            np.testing.assert_array_equal(seg.ref.state[:, os4.qpos_adr : os4.qpos_adr + 3],
                                          np.tile([0.5, 0.0, 1.2], (len(seg.ref.t), 1)))  # fmt: skip


def test_a_ramped_helix_starts_at_rest_and_joins_the_path() -> None:
    """reference.ramp_time: at rest at the helix's first point, derivatives consistent on the warped clock, and on the
    helix at full speed, half a ramp behind, once the ramp is over."""
    from quadmj.reference import helix, ramped

    base = helix((0.0, 0.0), 2.0, 20.0, 0.05, 1.0)
    T = 4.0
    fn = ramped(base, T)
    p, v, a = fn(np.array([-0.004, 0.0]))
    np.testing.assert_allclose(p, base(np.zeros(2))[0], atol=1e-15)
    np.testing.assert_allclose(v, 0.0, atol=1e-15)
    np.testing.assert_allclose(a, 0.0, atol=1e-15)
    t = np.linspace(0.01, 7.99, 3000)
    h = 1e-5
    pp, vp, _ = fn(t + h)
    pm, vm, _ = fn(t - h)
    _, v0, a0 = fn(t)
    np.testing.assert_allclose((pp - pm) / (2 * h), v0, atol=1e-7)
    np.testing.assert_allclose((vp - vm) / (2 * h), a0, atol=1e-6)
    late = t > T
    bp, bv, ba = base(t[late] - T / 2)
    np.testing.assert_allclose(fn(t[late])[0], bp, atol=1e-12)
    np.testing.assert_allclose(fn(t[late])[1], bv, atol=1e-12)


def test_a_ramped_helix_flies() -> None:
    """Helix A from rest over a 4 s ramp: the reference starts at rest and the flight tracks it within 5 mm."""
    from quadmj.flight.setup import prepare
    from quadmj.flight.sim import fly

    cfg = load_scenario("helix-a", overrides=["run.duration=12", "reference.ramp_time=4.0"])
    plant = Plant.from_path(cfg.run.model)
    setup = prepare(plant, cfg)
    nq = plant.model.nq
    np.testing.assert_allclose(setup.first.ref.state[0, nq : nq + 3], 0.0, atol=1e-12)  # at rest
    assert np.abs(setup.first.ref.state[0, nq + 3 : nq + 6]).max() < 1e-3  # rates from the smoothed attitude
    res = fly(setup)
    assert res.status == "ok" and res.metrics["pos_rmse_m"] < 0.005


@pytest.mark.parametrize("ni", [0, 3])
def test_the_augmented_recursion_is_the_recursion_on_the_formed_pairs(ni: int) -> None:
    """:func:`riccati_augmented` (structure used, never formed) gives the gains of the recursion on
    :func:`augment_integral`'s pairs to rounding; an input weight that is not positive definite is refused."""
    rng = np.random.default_rng(7)
    N, nx, m, dt = 60, 10, 3, 0.01
    A = np.eye(nx) + 0.05 * rng.standard_normal((N, nx, nx))
    B = 0.1 * rng.standard_normal((N, nx, m))
    nz = nx + ni
    Q, R = np.diag(rng.uniform(0.5, 2, nz)), np.diag(rng.uniform(0.5, 2, m))
    QT = 3 * np.eye(nz)
    Az, Bz = augment_integral(A, B, dt) if ni else (A, B)
    L0, _ = riccati_recursion(np.ascontiguousarray(Az), np.ascontiguousarray(Bz), Q, R, QT)
    L = np.empty((N, m, nz))
    assert riccati_augmented(A, B, dt, ni, Q, R, QT, L) == 0
    np.testing.assert_allclose(L, L0, rtol=1e-10, atol=1e-12 * np.abs(L0).max())
    assert riccati_augmented(A, B, dt, ni, Q, -R, QT, L) == -1


def test_a_repeated_tail_is_taken_at_the_fixed_point_of_its_dare(os4: Plant) -> None:
    """Rows at a window's end that repeat its last pair (a hold) get the gains of the DARE there, as the recursion
    through them would to the DARE's residual; where QT is not that pair's fixed point every row is recursed."""
    from quadmj.control.riccati import dare_gain
    from quadmj.control.weights import bryson_weights

    lin = GainWindow(os4, _source(os4, 1.0), LQRConfig(), 1, 10)._lin
    s0, u0 = os4.hover_state([0.0, 0.0, 1.0]), os4.hover_ctrl
    rng = np.random.default_rng(5)
    head = 40
    st = np.tile(s0, (head, 1))
    st[:, 7:10] += 0.3 * rng.standard_normal((head, 3))  # a varying head: other velocities
    A1, B1 = lin.along(np.vstack([st, s0]), np.vstack([np.tile(u0, (head, 1)), u0]), 1)
    N = head + 300
    A = np.ascontiguousarray(np.concatenate([A1[:head], np.repeat(A1[head:], N - head, axis=0)]))
    B = np.ascontiguousarray(np.concatenate([B1[:head], np.repeat(B1[head:], N - head, axis=0)]))
    Q, R = bryson_weights(os4, LQRConfig(), DT)
    Ae, Be = augment_integral(A[-1], B[-1], DT)
    QT = dare_gain(Ae, Be, Q, R)[1]
    every, fixed = np.empty((N, os4.nu, os4.nx + 3)), np.empty((N, os4.nu, os4.nx + 3))
    assert riccati_augmented(A, B, DT, 3, Q, R, QT, every) == 0
    assert riccati_augmented(A, B, DT, 3, Q, R, QT, fixed, 1e-10) == 0
    np.testing.assert_allclose(fixed, every, rtol=1e-9, atol=1e-9 * np.abs(every).max())
    np.testing.assert_array_equal(fixed[head:], np.broadcast_to(fixed[-1], fixed[head:].shape))
    assert not np.array_equal(fixed[:head], np.broadcast_to(fixed[-1], fixed[:head].shape))
    # Q as the terminal cost is no fixed point: the first step moves it, and the rows are recursed as without
    assert riccati_augmented(A, B, DT, 3, Q, R, Q, every) == 0
    assert riccati_augmented(A, B, DT, 3, Q, R, Q, fixed, 1e-10) == 0
    np.testing.assert_array_equal(fixed, every)
    assert np.abs(every[-1] - every[head]).max() > 1e-3 * np.abs(every).max()  # the recursion moved the gains


def test_a_hold_is_solved_on_a_short_grid_with_the_whole_grids_rows(os4: Plant) -> None:
    """A window whose flat outputs repeat (a hover, a plan's final hold) solves the fixed point on a short grid and
    gives the rows the whole grid gives, bit for bit; a window that moves is solved on its whole grid."""

    def fn(t):
        T, d = 2.0, 0.2  # a smooth step of 0.2 m along x over 2 s (a quintic, at rest at both ends), then a hold
        s = np.clip(t / T, 0.0, 1.0)
        inside = (t > 0) & (t < T)
        h = d * s**3 * (10 - 15 * s + 6 * s**2)
        dh = np.where(inside, d * 30 * s**2 * (1 - s) ** 2 / T, 0.0)
        ddh = np.where(inside, d * 60 * s * (1 - s) * (1 - 2 * s) / T**2, 0.0)
        z = np.zeros(len(t))
        return np.c_[h, z, 1 + z], np.c_[dh, z, z], np.c_[ddh, z, z]

    src = ReferenceSource(os4, FlatOutputs(fn=fn, kind="test"), 4.0, DT)
    grids = []
    solve = src._flatness

    def spy(p, *args):
        grids.append(len(p))
        return solve(p, *args)

    src._flatness = spy
    moving, hold = src.window(0, 600), src.window(1200, 2000)
    assert grids[0] > src._short and grids[1] == src._short  # the hold on the short grid only
    src._short = 10**9  # no grid is short enough: every window on its whole grid
    for got, (a, b) in ((moving, (0, 600)), (hold, (1200, 2000))):
        want = src.window(a, b)
        for f in ("t", "state", "u", "acc"):
            np.testing.assert_array_equal(getattr(got, f), getattr(want, f))
    assert np.all(hold.state == hold.state[0])


def test_knot_interpolation_is_exact_at_knots_and_for_cubics() -> None:
    """The cubic through four knots: a knot's row is its linearization, and entries cubic in the row number are
    reproduced everywhere (uneven knots, the short last interval included)."""
    n = 103
    knots = np.r_[np.arange(0, n, 25), n - 1]
    k = np.arange(n, dtype=float)
    cubic = 0.3 + 0.01 * k - 2e-4 * k**2 + 1e-6 * k**3
    full_A = cubic[:, None, None] * np.ones((n, 2, 2))
    full_B = -cubic[:, None, None] * np.ones((n, 2, 1))
    A, B = np.empty_like(full_A), np.empty_like(full_B)
    interpolate_knots(knots, full_A[knots], full_B[knots], A, B)
    np.testing.assert_array_equal(A[knots], full_A[knots])
    np.testing.assert_allclose(A, full_A, rtol=1e-12)
    np.testing.assert_allclose(B, full_B, rtol=1e-12)
    # knots that hold one linearization (a hover's re-used one) give it to every row between, exactly
    KA, KB = full_A[knots].copy(), full_B[knots].copy()
    KA[2:], KB[2:] = KA[2], KB[2]
    interpolate_knots(knots, KA, KB, A, B)
    i = np.searchsorted(np.arange(n), knots[2 + 1])  # the rows whose four nearest knots all hold it
    np.testing.assert_array_equal(A[i:], np.broadcast_to(KA[2], A[i:].shape))
    np.testing.assert_array_equal(B[i:], np.broadcast_to(KB[2], B[i:].shape))


@pytest.mark.parametrize("scenario, bound", [("helix-a", 5e-6), ("helix-b", 2e-5)])
def test_knot_linearization_moves_the_gains_within_the_stated_bound(os4: Plant, scenario: str, bound: float) -> None:
    """The default window (MuJoCo linearized every ``lqr.lin_every`` = 25 rows, the cubic between) against every
    row linearized: the gains' relative difference stays within the bound docs/guide/lqg.md states (measured 1.8e-6
    on helix A, 9.1e-6 on helix B), and it is not zero (the knots are in use)."""
    cfg = load_scenario(scenario, overrides=["run.duration=6"])
    src = ReferenceSource(os4, flat_outputs(cfg.reference), 6.0, DT, cfg.reference.tilt_max_deg)
    assert cfg.lqr.lin_every == 25
    coarse = GainWindow(os4, src, cfg.lqr, 1, 500)
    exact = GainWindow(os4, src, replace(cfg.lqr, lin_every=1), 1, 500)
    bounds = segment_bounds(src.n, 1000)
    Lc = np.concatenate([coarse.segment(a, b).L for a, b in bounds])
    Le = np.concatenate([exact.segment(a, b).L for a, b in bounds])
    rel = np.linalg.norm(Lc - Le, axis=(1, 2)) / np.linalg.norm(Le, axis=(1, 2))
    assert 0 < rel.max() < bound


@pytest.mark.parametrize("model", ["os4", "x250", "cf2"])
def test_the_reference_inverse_without_collisions_is_the_full_models(model: str) -> None:
    """The reference's fixed point runs MuJoCo's inverse dynamics on a copy of the model without collision detection
    and sensors, by its stages (:func:`quadmj.reference_contact.inverse_by_stages`): along a contact-free helix its
    rows are those of ``mj_inverse`` on the full model to rounding (1e-12 of each column's scale; the stages change
    rows by 1e-15, the collision-free copy not at all)."""
    import mujoco

    plant = Plant.from_path(model)
    cfg = ReferenceConfig(kind=ReferenceKind.HELIX, radius=1.0, period=5.0, climb_rate=0.1, height=1.0)
    fast = ReferenceSource(plant, flat_outputs(cfg), 2.0, DT)
    full = ReferenceSource(plant, flat_outputs(cfg), 2.0, DT)
    full._inv_model, full._inv_data, full._inv_stages = plant.model, mujoco.MjData(plant.model), False
    assert fast._inv_model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT and fast._inv_stages
    a, b = fast.window(0, fast.n), full.window(0, full.n)
    for key in ("state", "u"):
        x, y = getattr(a, key), getattr(b, key)
        assert np.all(np.abs(x - y) <= 1e-12 * np.abs(y).max(axis=0).clip(1.0)), key


def test_the_row_buffer_gives_each_segment_as_a_fresh_window_does(os4: Plant) -> None:
    """The window keeps its (A_k, B_k) rows in one buffer (moved to the front, grown, cut by ``replace``): segments in
    flight order, a longer segment, a jump back and a replaced reference give the gains a fresh window computes for
    the same segment, bit for bit (every row linearized, so a row's pair depends on that row alone and not on where
    its batch's knots fell)."""
    cfg = load_scenario("helix-a", overrides=["run.duration=2"])
    lqr = replace(cfg.lqr, lin_every=1)
    src = ReferenceSource(os4, flat_outputs(cfg.reference), 2.0, DT, cfg.reference.tilt_max_deg)
    hover = _source(os4, 2.0, kind=ReferenceKind.HOVER, position=(1.0, 0.0, 1.0))
    win = GainWindow(os4, src, lqr, 1, 60)
    for k0, k1 in [(0, 50), (50, 300), (300, 350), (350, 700), (120, 200), (200, 260)]:
        fresh = GainWindow(os4, src, lqr, 1, 60).segment(k0, k1)
        np.testing.assert_array_equal(win.segment(k0, k1).L, fresh.L)
    win.replace(300, hover)
    for k0, k1 in [(260, 400), (400, 600)]:
        fresh = GainWindow(os4, src, lqr, 1, 60)
        fresh.segment(260, 400)
        fresh.replace(300, hover)
        np.testing.assert_array_equal(win.segment(k0, k1).L, fresh.segment(k0, k1).L)


def test_segments_grow_from_the_first_by_the_factor_in_whole_units() -> None:
    """Growing segments: each at most ``grow`` times the one before, whole multiples of ``unit``, up to ``size``,
    covering every step once; without ``grow`` every segment after the first is ``size``."""
    assert segment_bounds(10000, 2500, 250, 3.0) == [(0, 250), (250, 1000), (1000, 3250), (3250, 5750),
                                                      (5750, 8250), (8250, 10000)]  # fmt: skip
    assert segment_bounds(10000, 2500, 250) == [(0, 250), (250, 2750), (2750, 5250), (5250, 7750), (7750, 10000)]
    for n, size, first, grow, unit in ((7000, 2500, 275, 3.0, 25), (333, 100, 7, 1.5, 1), (5, 2500, 250, 3.0, 1)):
        b = segment_bounds(n, size, first, grow, unit)
        assert b[0][0] == 0 and b[-1][1] == n and all(x[1] == y[0] for x, y in zip(b[:-1], b[1:], strict=True))
        sizes = [y - x for x, y in b]
        assert all(s <= size for s in sizes[1:]) and all(s % unit == 0 for s in sizes[1:-1])
        assert all(s1 <= grow * s0 for s0, s1 in zip(sizes[:-1], sizes[1:], strict=True))
