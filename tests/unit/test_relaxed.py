"""The relaxed hover (quadmj.control.relaxed): found on MuJoCo, checked on MuJoCo independently.

The law checked: at a relaxed hover (Mueller & D'Andrea, IJRR 2016) the vehicle turns about the world vertical
at a constant rate with constant body rates, so every point of it moves on a circle about the spin axis:
MuJoCo's ``qacc`` must be ``-omega^2`` times the body origin's horizontal offset from the axis (linear) and
zero (angular), and the rotor states must not move. Checked here with a model edited as the rotor fault edits
the truth (gear to 0), its own MjData and the plant's rotor drag, at two phases of the orbit.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from quadmj.control.relaxed import (
    NoRelaxedHover,
    RelaxedController,
    reduced_state,
    relaxed_hover,
    relaxed_lqr,
    spin_frame_jacobians,
)
from quadmj.estimation.rotor_monitor import hover_margin
from quadmj.plant import Plant

DATA = Path(__file__).resolve().parents[1] / "data"


def _spin_frame_accelerations(plant: Plant, eq, center: np.ndarray, heading: float) -> np.ndarray:
    """MuJoCo's accelerations at the equilibrium's state less the circular motion's, on a model of its own."""
    m = plant.model.__copy__()
    for i in eq.lost:
        m.actuator_gear[plant.rotors[i].actuator_id] = 0.0  # as quadmj.faults kills a rotor
    d = mujoco.MjData(m)
    s = eq.state(plant, center, heading)
    nq, nv = m.nq, m.nv
    d.qpos[:], d.qvel[:], d.act[:] = s[:nq], s[nq : nq + nv], s[nq + nv :]
    d.ctrl[:] = eq.ctrl
    plant.apply_drag(d)  # the rotor drag the flight applies before every step
    mujoco.mj_forward(m, d)
    qa = plant.qpos_adr
    r = s[qa : qa + 3] - center
    circle = -(eq.spin_rate**2) * np.array([r[0], r[1], 0.0])
    return np.r_[d.qacc[:3] - circle, d.qacc[3:6], d.act_dot]


@pytest.mark.parametrize(
    ("model", "lost"),
    [("os4", [0]), ("x250", [2]), ("cf2", [1]), (str(DATA / "hex6_pnpnpn.xml"), [0]), ("os4", [1, 3])],
)
def test_accelerations_vanish_in_the_spinning_frame(model: str, lost: list[int]) -> None:
    """Every spin-frame acceleration is zero to 1e-9 at the found state, at two phases of the orbit."""
    plant = Plant.from_path(model)
    eq = relaxed_hover(plant, lost)
    assert eq.margin >= 0.05
    assert abs(eq.spin_rate) > 1.0  # it spins: the yaw is given up
    assert np.all(eq.thrust_N[lost] == 0.0)
    c = np.array([0.3, -0.2, 1.5])
    for heading in (0.0, 2.1):
        acc = _spin_frame_accelerations(plant, eq, c, heading)
        assert np.abs(acc).max() < 1e-9, acc
    # the body rates are the spin about the axis, and the axis points up in the world (IJRR 2016: omega || g)
    s = eq.state(plant, c)
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, s[plant.qpos_adr + 3 : plant.qpos_adr + 7])
    np.testing.assert_allclose(R.reshape(3, 3) @ eq.axis_B, [0, 0, 1], atol=1e-12)


def test_the_search_s_cross_product_is_numpys_bit_for_bit() -> None:
    """The 3-vector cross product of the equilibrium search (faster than ``np.cross`` on 3-vectors, where the
    search spends its time) gives ``np.cross``'s bits: signed zeros, infinities, NaN, subnormals, lists of ints."""
    from quadmj.control.relaxed_equilibrium import _cross

    rng = np.random.default_rng(11)
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 5e-324, -2.2e-308, 1e308, 1.0, -3.0])
    pairs = [(rng.standard_normal(3) * 10.0 ** rng.integers(-300, 300, 3), rng.standard_normal(3)) for _ in range(300)]
    pairs += [(rng.choice(special, 3), rng.choice(special, 3)) for _ in range(300)]
    pairs += [([0, 0, 1], [1, 2, 3]), ([1.0, 0, 0], np.array([0.0, -0.0, 2.0]))]
    for a, b in pairs:
        got, want = _cross(a, b), np.cross(a, b).astype(float)
        assert got.dtype == want.dtype and got.tobytes() == want.tobytes(), (a, b, got, want)


def test_pnpnpn_hexacopter_has_a_relaxed_hover_where_hover_with_yaw_has_no_margin() -> None:
    """Yaw given up gives the PNPNPN hexacopter margin: hover with yaw held has 0 (an LP), relaxed ~40 %."""
    plant = Plant.from_path(str(DATA / "hex6_pnpnpn.xml"))
    for i in range(6):
        assert hover_margin(plant, plant.rotors[i].actuator_id) < 0.05
    eq = relaxed_hover(plant, [0])
    assert eq.margin > 0.3
    # no fluid and no rotor drag in this MJCF: the reaction moments cancel exactly, the spin is set by the
    # gyroscopic balance of the tilted rotors (and the tie-break of the family), not by damping
    assert abs(eq.yaw_damping) < 1e-12
    kappa = np.array([r.yaw_per_thrust_m for r in plant.rotors])
    assert abs(kappa @ eq.thrust_N) < 1e-9


@pytest.mark.parametrize(("model", "lost"), [("os4", [0]), ("x250", [1]), (str(DATA / "hex6_pnpnpn.xml"), [3])])
def test_lqr_closed_loop_is_stable(model: str, lost: list[int]) -> None:
    """The spin-frame LQR's discrete closed loop has spectral radius < 1 (eigenvalues recomputed here)."""
    plant = Plant.from_path(model)
    eq = relaxed_hover(plant, lost)
    lqr = relaxed_lqr(plant, eq, 0.002)
    rho = np.abs(np.linalg.eigvals(lqr.A + lqr.B @ lqr.L)).max()
    assert rho < 1.0
    assert rho == pytest.approx(lqr.spectral_radius, abs=1e-12)


def test_spin_frame_jacobian_rates_match_the_tangent_linearization(os4: Plant) -> None:
    """The angular-acceleration rows agree with quadmj.plant.linearize.continuous on the same lost plant.

    Both are central differences of mj_forward; in the body-rate and rotor-state columns the two charts coincide
    (both perturb omega_B and act directly), so d(omega_dot)/d(omega) and d(omega_dot)/d(act) must agree.
    """
    from quadmj.control.relaxed import lost_plant
    from quadmj.plant.linearize import continuous

    eq = relaxed_hover(os4, [0])
    A, B = spin_frame_jacobians(os4, eq)
    lp = lost_plant(os4, [0])
    Ac, Bc = continuous(lp, eq.state(lp, np.zeros(3)), eq.ctrl)
    np.testing.assert_allclose(A[8:11, 8:11], Ac[9:12, 9:12], atol=1e-5)
    np.testing.assert_allclose(A[8:11, 11:], Ac[9:12, 12:], atol=1e-5)
    np.testing.assert_allclose(B[8:11], Bc[9:12], atol=1e-5)


def test_reduced_state_is_zero_on_the_orbit_and_controller_returns_the_trim(x250: Plant) -> None:
    """On the orbit, at any phase, the reduced deviation is zero and the controller gives the equilibrium's controls."""
    eq = relaxed_hover(x250, [0])
    lqr = relaxed_lqr(x250, eq, 0.002)
    c = np.array([1.0, 2.0, 3.0])
    ctl = RelaxedController(x250, lqr, c)
    for heading in (0.0, 1.0, -2.5):
        s = eq.state(x250, c, heading)
        assert np.abs(reduced_state(x250, eq, s, c)).max() < 1e-12
        np.testing.assert_allclose(ctl(s), eq.ctrl, atol=1e-12)


def test_the_held_point_is_where_the_vehicle_can_stop() -> None:
    """At rest the held point is the position; moving, it is ``v_h |v_h| / (2 a)`` ahead along the horizontal
    velocity (helix B's 1.26 m/s at 2.5 m/s^2: 0.318 m); a vertical velocity moves it not at all."""
    from quadmj.flight.relaxed_landing import BRAKE_M_S2, held_point

    p = np.array([1.0, 0.0, 3.0])
    np.testing.assert_array_equal(held_point(p, np.zeros(3)), p)
    np.testing.assert_array_equal(held_point(p, np.array([0.0, 0.0, 0.2])), p)
    got = held_point(p, np.array([0.0, 1.26, 0.2]))
    np.testing.assert_allclose(got, [1.0, 1.26**2 / (2 * BRAKE_M_S2), 3.0], atol=1e-15)
    assert BRAKE_M_S2 == 2.5 and got[1] == pytest.approx(0.318, abs=5e-4)


def test_the_rehearsal_ranks_the_weightings_and_refuses_what_it_cannot_recover() -> None:
    """Losses in hover and at speed flown on the model: the x250 keeps the margin's weighting (a loss in hover
    rehearsed 0.28 m against 0.37 m with the fixed scales), the cf2 without rotor 2 the fixed scales (the margin's
    weighting loses the rehearsal in hover, the tight attitude's strays 1.49 m against 1.31 m), the cf2 without
    rotor 0 the tight attitude's (0.89 m against the fixed scales' 1.45 m; the margin's loses a rehearsal at speed),
    and the os4 without one rotor is refused before the attempt with the rehearsal's number (the equilibrium
    exists: 14 %)."""
    from quadmj.control.relaxed import rehearse
    from quadmj.flight.relaxed_landing import REHEARSAL_END_M, WEIGHTS, _rehearsal_velocities, held_point, solve

    x250 = Plant.from_path("x250")
    plan = solve(x250, (0,), 0.002)
    assert plan.gains == "margin" and plan.rehearsal.peak_m < 0.35 and plan.rehearsal.end_m < REHEARSAL_END_M
    fixed = relaxed_lqr(x250, plan.eq, 0.002, **WEIGHTS["fixed"])
    assert rehearse(x250, fixed).peak_m > plan.rehearsal.peak_m + 0.05
    cf2 = Plant.from_path("cf2")
    plan2 = solve(cf2, (2,), 0.002)
    assert plan2.gains == "fixed"
    tight2 = relaxed_lqr(cf2, plan2.eq, 0.002, **WEIGHTS["attitude"])
    assert rehearse(cf2, tight2).peak_m > plan2.rehearsal.peak_m  # recovers, but strays further
    # the cf2 without rotor 0 recovers a loss in hover with the margin's weighting, not one at speed; of the two
    # that recover every rehearsal the tight attitude's strays least
    plan0 = solve(cf2, (0,), 0.002)
    assert plan0.gains == "attitude" and len(plan0.moving) == 4
    assert max(r.end_m for r in plan0.moving) < REHEARSAL_END_M
    fixed0 = relaxed_lqr(cf2, plan0.eq, 0.002, **WEIGHTS["fixed"])
    assert rehearse(cf2, fixed0).peak_m > plan0.rehearsal.peak_m + 0.3
    margin0 = relaxed_lqr(cf2, plan0.eq, 0.002)
    assert rehearse(cf2, margin0).end_m < REHEARSAL_END_M
    assert any(rehearse(cf2, margin0, velocity=v, hold_offset=held_point(np.zeros(3), v)).end_m > REHEARSAL_END_M
               for v in _rehearsal_velocities())  # fmt: skip
    assert rehearse(cf2, relaxed_lqr(cf2, relaxed_hover(cf2, [2]), 0.002)).lost
    os4 = Plant.from_path("os4")
    assert relaxed_hover(os4, [0]).margin == pytest.approx(0.137, abs=0.005)
    refusal = r"margin 14 %\) is not reached from hover: .* more than 5 m within 4 s .* with 9 % of their range"
    with pytest.raises(NoRelaxedHover, match=refusal):
        solve(os4, (0,), 0.002)


def test_level_headroom_is_the_room_left_before_the_spin() -> None:
    """Without one rotor of an X quadrotor, the two beside it hold the weight level alone (the opposite one at its
    minimum: any thrust of it would tip the vehicle): each carries m g / 2, so the headroom is 1 - m g / (2 T_max).
    """
    from quadmj.control.relaxed import level_headroom

    for name in ("x250", "os4"):
        p = Plant.from_path(name)
        weight = p.mass * np.linalg.norm(p.gravity)
        t_max = p.rotors[0].thrust_max_N
        assert level_headroom(p, [0]) == pytest.approx(1.0 - weight / (2.0 * t_max), abs=1e-6), name
    assert level_headroom(Plant.from_path("os4"), [0]) == pytest.approx(0.092, abs=0.001)


def test_refusals_name_the_number() -> None:
    """Too little thrust, and no yaw damping to bound the spin, are refused in words with the number."""
    os4 = Plant.from_path("os4")
    with pytest.raises(NoRelaxedHover, match=r"too little thrust: .* at most 3\.513 N .* weight 6\.377 N"):
        relaxed_hover(os4, [0, 1, 2])
    dry = Plant.from_path("os4", aero=False)  # no fluid and no rotor drag: nothing damps the spin
    with pytest.raises(NoRelaxedHover, match=r"no yaw damping .* reaction moment is at least 0\.15\d+ N m"):
        relaxed_hover(dry, [1, 3])
    with pytest.raises(NoRelaxedHover, match="no rotor lost"):
        relaxed_hover(os4, [])


def test_generated_airframes() -> None:
    """On airframes drawn at random (tests/unit/airframe_gen.py): a relaxed hover checked on MuJoCo, or a refusal."""
    from .airframe_gen import draw

    found = 0
    seed = 0
    tried = 0
    while tried < 4:
        dr = draw(seed)
        seed += 1
        if dr.expect != "fly" or "wrench" in dr.tags:
            continue
        tried += 1
        plant = Plant.from_xml_string(dr.xml, source=f"draw {dr.seed}")
        try:
            eq = relaxed_hover(plant, [0])
        except NoRelaxedHover as exc:
            assert any(ch.isdigit() for ch in str(exc).split(":")[-1]), exc
            continue
        found += 1
        acc = _spin_frame_accelerations(plant, eq, np.zeros(3), 0.7)
        assert np.abs(acc).max() < 1e-9, (dr.seed, acc)
    assert tried == 4


def test_fault_spec_without_fraction_is_a_lost_rotor() -> None:
    """``--fault rotor:I@T`` (the issue's spelling) is rotor I at 0 % from T; ``xS`` still gives a fraction."""
    from quadmj.faultspec import parse_fault

    f = parse_fault("rotor:2@1.5")
    assert "faults.rotor_scale=0.0" in f.overrides and "faults.rotor_index=2" in f.overrides and f.onset == 1.5
    assert "faults.rotor_scale=0.8" in parse_fault("rotor:0@5x0.8").overrides


def test_campaign_table_shows_the_landings() -> None:
    """A fault arm with landings gains the relaxed-hover columns; one without keeps the table as it was."""
    from quadmj.campaign.output import format_campaign

    base = {"fault": "none", "runs": 2, "survived": 2, "peak_err_median_m": None, "peak_err_max_m": None,
            "recovery_median_s": None, "recovery_max_s": None, "recovered": 0, "pos_rmse_median_m": 0.01}  # fmt: skip
    assert "landed" not in format_campaign([base])
    row = {**base, "fault": "rotor:0@3", "survived": 0, "landed": 2, "relaxed_peak_dev_median_m": 0.4,
           "relaxed_peak_dev_max_m": 0.45, "relaxed_settle_median_s": 2.5, "spin_rate_median_rad_s": -18.7,
           "touchdown_speed_max_m_s": 0.59}  # fmt: skip
    text = format_campaign([base, row])
    assert "landed" in text and "2/2" in text and "400.0 / 450.0" in text and "-18.70" in text


def test_a_fast_touchdown_is_counted_apart_from_the_landings() -> None:
    """A relaxed-hover touchdown above the landing bound (``rotor_lost_crashed``) is no landing.

    The campaign's statistics count it in its own column with its worst speed; the landed flights' deviation and
    touchdown statistics leave it out (the os4 pair's 2.4-4.4 m/s touchdowns used to read as landings).
    """
    from quadmj.campaign.output import format_campaign
    from quadmj.campaign.stats import _relaxed
    from quadmj.campaign.tasks import FlightSummary

    def flight(status: str, v: float, dev: float) -> FlightSummary:
        return FlightSummary(0, 0, "rotor:0,2@3", status, None, {"touchdown_speed_m_s": v, "relaxed_peak_dev_m": dev,
                                                                "rotor_lost_delay_s": 0.048})  # fmt: skip

    got = _relaxed([flight("rotor_lost_landed", 0.51, 0.14), flight("rotor_lost_landed", 0.52, 0.16),
                    flight("rotor_lost_crashed", 2.41, 2.07), flight("diverged", 0.0, 5.0)])  # fmt: skip
    assert got["landed"] == 2 and got["crashed"] == 1
    assert got["touchdown_speed_max_m_s"] == 0.52 and got["crashed_touchdown_max_m_s"] == 2.41
    assert got["relaxed_peak_dev_max_m"] == 0.16  # over the landings only
    assert _relaxed([flight("diverged", 0.0, 5.0)]) == {}
    base = {"fault": "rotor:0,2@3", "runs": 4, "survived": 0, "peak_err_median_m": None, "peak_err_max_m": None,
            "recovery_median_s": None, "recovery_max_s": None, "recovered": 0, "pos_rmse_median_m": None}  # fmt: skip
    text = format_campaign([{**base, **got}])
    assert "crashed (max m/s)" in text and "1/4 (2.41)" in text and "2/4" in text


def test_the_summary_names_the_rotor_loss_and_the_touchdown() -> None:
    """``quadmj fly``'s summary of a relaxed-hover landing: the rotor, the deviation, the settle, the touchdown."""
    from quadmj.cli.flight import summary_table

    m = {"status": "rotor_lost_landed", "rotor_lost_index": 2, "rotor_lost_delay_s": 0.048, "relaxed_margin": 0.48,
         "spin_rate_rad_s": 18.7, "relaxed_peak_dev_m": 0.3861, "relaxed_settle_s": 1.65,
         "touchdown_speed_m_s": 0.59, "stats_window": "after settle"}  # fmt: skip
    text = summary_table(m)
    for part in ("rotor_lost_landed", "found 0.048 s after the fault", "+18.70 rad/s, margin 48 %", "386.10 mm",
                 "1.65 s after the loss", "touchdown speed", "0.59 m/s"):  # fmt: skip
        assert part in text, part


def test_fault_spec_for_a_set_of_rotors() -> None:
    """``rotor:I,J@T[xS]``: the rotors fail together, each keeping S; faults.rotor_index holds the list.

    A single rotor stays an integer entry (every existing scenario, TOML file and meta.json reads as before).
    """
    from quadmj.config import load_scenario
    from quadmj.faultspec import parse_fault

    f = parse_fault("rotor:0,2@5")
    assert f.overrides == ("faults.rotor_index=[0, 2]", "faults.rotor_start=5.0", "faults.rotor_scale=0.0")
    assert f.onset == 5.0 and f.timed == (("rotor:0,2@5", 5.0),)
    cfg = load_scenario("hover", overrides=[*parse_fault("rotor:3,1@2x0.5").overrides, "run.duration=3"])
    assert cfg.faults.rotor_index == (3, 1) and cfg.faults.rotor_set == (3, 1) and cfg.faults.rotor_scale == 0.5
    one = load_scenario("hover", overrides=list(parse_fault("rotor:2@1").overrides))
    assert one.faults.rotor_index == 2 and isinstance(one.faults.rotor_index, int) and one.faults.rotor_set == (2,)


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("rotor:0,0@5", r"^--fault 'rotor:0,0@5': names rotor 0 twice; each rotor of a set once$"),
        ("rotor:@5", r"^--fault 'rotor:@5': names no rotor; give rotor:I@T or rotor:I,J@T \(rotors from 0\)$"),
        ("rotor:0,@5", r"^--fault 'rotor:0,@5': rotor index '' is not an integer >= 0"),
        ("wind:1,0,0&rotor:x,1@5", r"^--fault 'wind:1,0,0&rotor:x,1@5': 'rotor:x,1@5': rotor index 'x' is not"),
        ("rotor:0,2@5x1.5", r"the remaining thrust fraction must be in \[0, 1\], got 1\.5$"),
    ],
)
def test_bad_rotor_sets_are_refused_in_the_words_typed(spec: str, message: str) -> None:
    """A repeated index, an empty set or a non-integer: one typed line naming the term (ConfigError)."""
    from quadmj.errors import ConfigError
    from quadmj.faultspec import parse_fault

    with pytest.raises(ConfigError, match=message):
        parse_fault(spec)


def test_a_set_beyond_the_airframe_is_refused_with_the_rotor_named(x250: Plant) -> None:
    """Each index of a set is checked against the airframe's rotors (the schedule built on the model)."""
    from quadmj.config import load_scenario
    from quadmj.errors import ConfigError
    from quadmj.faults import FaultSchedule

    cfg = load_scenario("hover", overrides=["faults.rotor_index=[0, 4]", "faults.rotor_start=1"])
    with pytest.raises(ConfigError, match=r"^faults\.rotor_index must be in 0\.\.3, got \[0, 4\] \(rotor 4\)$"):
        FaultSchedule(cfg.faults, x250.copy(), cfg.run.control_dt)
    ok = load_scenario("hover", overrides=["faults.rotor_index=[0, 3]", "faults.rotor_start=1", "faults.rotor_scale=0"])
    fs = FaultSchedule(ok.faults, x250.copy(), ok.run.control_dt)
    fs.at_step(fs.rotor_step)
    gear = fs.truth.model.actuator_gear[:, 0]
    assert [gear[r.actuator_id] for r in x250.rotors] == [0.0, x250.model.actuator_gear[1, 0],
                                                          x250.model.actuator_gear[2, 0], 0.0]  # fmt: skip


def _open_loop_windows(plant: Plant, lost: list[int], n: int) -> tuple:
    """Rows of ``n`` control steps from hover with rotors ``lost`` dead in the truth, the hover commands held.

    The full-state suite (the measurement is the true state; the estimate too): the monitor's law alone is
    checked, not the EKF.
    """
    from quadmj.control.relaxed import lost_plant

    dt = 0.002
    truth = lost_plant(plant, lost) if lost else plant
    d = truth.make_data(plant.hover_state(np.array([0.0, 0.0, 1.0])))
    u = plant.hover_ctrl.copy()
    rows = []
    for _ in range(n):
        rows.append(plant.get_state(d))
        truth.step(d, u, max(1, int(round(dt / plant.timestep))))  # rotor drag applied every physics step
    S = np.array(rows)
    return np.arange(n) * dt, S, np.tile(u, (n, 1)), S, dt


@pytest.mark.parametrize(
    ("model", "lost", "expect"),
    [("x250", [0, 3], (0, 3)), ("x250", [1, 2], (1, 2)), ("x250", [0], (0,)), ("x250", [], None),
     ("cf2", [1, 3], (1, 3)), (str(DATA / "hex6_ppnnpn.xml"), [0], (0,)), ("x250", [0, 1, 2], (0, 1, 2)),
     ("cf2", [1, 2, 3], (1, 2, 3)), (str(DATA / "hex6_ppnnpn.xml"), [0, 2, 4], (0, 2, 4))],
)  # fmt: skip
def test_the_monitor_finds_a_pair_lost_together(model: str, lost: list[int], expect) -> None:
    """Two opposite rotors dead: the pair's two-unknown fit reads both ~0 and explains the deficit; one dead
    rotor is still found alone (the other rotor of every pair fits at ~1); none dead, no verdict; three dead, the
    three (the x250 without 0, 1 and 2 read as the pair 0, 3 at -0.93 and 0.08 before triples were fitted).

    cf2 without 1 and 3: the single hypothesis "rotor 3" alone reads -0.86 and explains 0.93 (a verdict of its
    own before pairs were fitted); the pair explains 1.00 and wins. PPNNPN hexacopter without rotor 0: its two
    neighbours together read 0.28 each and explain 0.89, the single hypothesis 1.00: the single one wins.

    The law: with rotors i, j dead the measured wrench is the model's less their columns, so the fit of
    ``W diag(s) T`` gives ``s_i = s_j = 0`` and every other 1 (to the rotor drag's and the central difference's
    error). Two windows without the filter's lock-out (the confirmation of :data:`CONFIRM`).
    """
    from quadmj.estimation.rotor_monitor import CONFIRM, RotorMonitor

    plant = Plant.from_path(model)
    mon = RotorMonitor(plant, 0.002, imu=False)
    t, est, ctrl, meas, _ = _open_loop_windows(plant, lost, CONFIRM * mon.window)
    got = None
    for k in range(CONFIRM):
        sl = slice(k * mon.window, (k + 1) * mon.window)
        got = mon.check(t[sl], est[sl], ctrl[sl], meas[sl]) or got
    if expect is None:
        assert got is None and np.all(mon.last > 0.9)
        return
    assert got is not None and got.lost == expect
    assert max(got.each) < 0.1
    # a quadrotor without a rotor (or a pair) has no hover, nor a hexacopter without three
    assert got.flyable == (plant.n_rotors == 6 and len(expect) == 1)
    if len(expect) == 3:  # three: the best pair explains less, the three read ~0 and explain it (one message)
        s_set, ex = mon.triple_fit()
        k = mon.triples.index(expect)
        assert np.all(np.abs(s_set[k]) < 0.1) and ex[k] > 0.95
        assert ", " in got.message() and got.metrics(None, None)["rotor_lost_index"] == list(expect)
    elif len(expect) == 2:
        s_pair, ex = mon.pair_fit()
        k = mon.pairs.index(expect)
        assert np.all(np.abs(s_pair[k]) < 0.1) and ex[k] > 0.95
        assert "lost together" in got.message() and got.metrics(None, None)["rotor_lost_index"] == list(expect)
    else:
        assert got.metrics(None, None)["rotor_lost_index"] == expect[0]


def test_info_says_which_relaxed_hovers_a_loss_in_hover_reaches() -> None:
    """``quadmj info``: the os4's single-rotor relaxed hover is listed as not reached from hover (9 % to spare while
    the spin builds), its opposite pair's as reached (the pair's loss puts no moment on it: the same 9 % suffices)."""
    from quadmj.api import _rehearsed
    from quadmj.cli.info import _loss_words
    from quadmj.control.relaxed import loss_report

    os4 = Plant.from_path("os4")
    report = [e for e in loss_report(os4) if e["lost"] in ([0], [0, 2])]
    one, pair = _rehearsed(os4, report)
    assert one["reached"] is False and one["headroom"] == pytest.approx(0.092, abs=0.001)
    assert "not reached from hover" in _loss_words(one) and "9 % of the range" in _loss_words(one)
    assert pair["reached"] is True and pair["gains"] == "margin" and pair["rehearsal_m"] < 0.2
    assert "not reached" not in _loss_words(pair)


def test_a_model_stepped_coarser_than_the_control_is_rehearsed_and_reported_as_it_flies() -> None:
    """An MJCF whose own physics step (10 ms) does not divide the 2 ms control step is flown at 2 ms
    (quadmj.plant.stepping.substeps): its rehearsal and ``quadmj info``'s verdict are those of that step — the same
    as on the model stepped at 2 ms to begin with — not of one 10 ms step per control step."""
    from quadmj.api import _rehearsed
    from quadmj.control.relaxed import loss_report, rehearse

    x250 = Plant.from_path("x250")  # its own step: 2 ms
    coarse = x250.copy()
    coarse.use_timestep(0.010)
    lqr = relaxed_lqr(x250, relaxed_hover(x250, [0]), 0.002)
    assert rehearse(coarse, lqr) == rehearse(x250, lqr)  # bit for bit: both stepped at 2 ms
    assert coarse.timestep == 0.010  # the caller's plant keeps its step (the rehearsal steps a copy)
    from quadmj.flight import relaxed_landing

    relaxed_landing._SOLVED.clear()  # each solved here, not read from the other's memo (both key at the 2 ms step)
    (entry,) = _rehearsed(coarse, [e for e in loss_report(coarse) if e["lost"] == [0]])
    relaxed_landing._SOLVED.clear()
    (ref,) = _rehearsed(x250, [e for e in loss_report(x250) if e["lost"] == [0]])
    assert entry["reached"] is True and entry["rehearsal_m"] == ref["rehearsal_m"] and entry["gains"] == ref["gains"]


def test_the_compiled_control_step_is_the_reduced_state_law(x250: Plant) -> None:
    """RelaxedController's compiled step (quadmj.control.relaxed_kernel) is ``clip(u* + L x)`` with ``x`` the
    :func:`reduced_state` chart (less the moving axis point's velocity, turned into the spin frame), to rounding:
    at 50 states scattered about the orbit and a descending axis point."""
    from quadmj.control.relaxed import RelaxedController, reduced_state
    from quadmj.control.relaxed_equilibrium import _heading, _quat_mat, _rot_z

    eq = relaxed_hover(x250, [1])
    lqr = relaxed_lqr(x250, eq, 0.002)
    center, vel = np.array([0.3, -0.2, 1.1]), np.array([0.05, -0.02, -0.5])
    ctl = RelaxedController(x250, lqr, center)
    ctl.move_to(center, vel)
    rng = np.random.default_rng(3)
    qa, nq = x250.qpos_adr, x250.model.nq
    for _ in range(50):
        dx = np.r_[rng.normal(0, 0.1, 3), rng.normal(0, 0.2, 3), rng.normal(0, 0.3, 3), rng.normal(0, 2.0, 3),
                   rng.normal(0, 0.2 * x250.thrust_max.mean(), x250.nx - 12)]  # fmt: skip
        est = x250.add(eq.state(x250, center), dx)
        x = reduced_state(x250, eq, est, center)
        R = _quat_mat(est[qa + 3 : qa + 7])
        x[5:8] -= _rot_z(-(_heading(R, eq.heading_vec_B) - eq.psi0)) @ vel
        u = eq.ctrl.copy()
        u[lqr.alive] += lqr.L @ x
        want = np.clip(u, x250.ctrl_min, x250.ctrl_max)
        np.testing.assert_allclose(ctl(est), want, rtol=1e-11, atol=1e-11 * float(np.abs(x250.ctrl_max).max()))
    assert np.any(want > x250.ctrl_min) and nq == 7


def test_the_touchdown_speed_is_the_centre_of_mass_s() -> None:
    """A spinning vehicle whose CoM sits off its body origin (the X2-style: 5 cm up) touches down at its CoM's
    speed — MuJoCo's own subtree CoM velocity — not the origin's, which adds the spin's omega x c (at 13 rad/s:
    0.65 m/s more; the X2-style's relaxed landings read 1.34 m/s and crashed where the CoM came down at 0.93)."""
    import mujoco

    from quadmj.flight.relaxed_landing import _com_speed

    plant = Plant.from_path(str(DATA / "x2_style.xml"))
    assert np.linalg.norm(plant.com_offset) > 0.04
    rng = np.random.default_rng(5)
    for _ in range(5):
        s = plant.hover_state(np.array([0.0, 0.0, 1.0]))
        q = rng.normal(size=4)
        s[plant.qpos_adr + 3 : plant.qpos_adr + 7] = q / np.linalg.norm(q)
        da = plant.model.nq + plant.dof_adr
        s[da : da + 6] = np.r_[rng.normal(0, 0.5, 3), rng.normal(0, 10.0, 3)]
        d = plant.make_data(s)
        mujoco.mj_forward(plant.model, d)
        mujoco.mj_subtreeVel(plant.model, d)
        want = float(np.linalg.norm(d.subtree_linvel[plant.body_id]))
        assert _com_speed(plant, d) == pytest.approx(want, rel=1e-9)
        assert abs(float(np.linalg.norm(d.qvel[plant.dof_adr : plant.dof_adr + 3])) - want) > 1e-3  # the origin's


def test_a_relaxed_hover_is_searched_once_per_vehicle_and_loss(monkeypatch) -> None:
    """``relaxed_hover`` keeps what it found per Plant object and loss (``quadmj info`` reports each loss, then
    rehearses its plan: the search ran twice); a refusal is raised again, as a new exception, without a search."""
    from quadmj.control import relaxed_equilibrium as re_

    plant = Plant.from_path("x250")
    first = re_.relaxed_hover(plant, [0])
    with pytest.raises(re_.NoRelaxedHover) as exc1:
        re_.relaxed_hover(plant, [])

    def no_search(*args, **kwargs):
        raise AssertionError("searched again")

    monkeypatch.setattr(re_, "_search", no_search)
    assert re_.relaxed_hover(plant, (0,)) is first  # the same loss, as a tuple: kept
    with pytest.raises(re_.NoRelaxedHover) as exc2:
        re_.relaxed_hover(plant, [])
    assert exc2.value is not exc1.value and str(exc2.value) == str(exc1.value)
    with pytest.raises(AssertionError, match="searched again"):  # another Plant object: its own search
        re_.relaxed_hover(Plant.from_path("x250"), [0])
