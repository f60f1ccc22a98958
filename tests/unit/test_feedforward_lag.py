"""The feed-forward commands against the rotor lag they invert: step k's command lands the rotor on T(t_{k+1}).

The flight loop holds step k's command from t_k to t_{k+1} (the truth advances after the control,
:mod:`quadmj.flight.loop`), so the reference's ``u[k]`` must be the command that takes the rotor state of row k,
``T(t_k)``, to ``T(t_{k+1})``, the state of row k+1. Inverting the lag one sample early (``u[k]`` taking
``T(t_{k-1})`` to ``T(t_k)``) leaves every lagged rotor a step behind its reference; the oracle here is MuJoCo's
own ``filterexact`` actuator, flown open loop, and the discrete lag of the seed's motor model.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from quadmj.config import ReferenceConfig, ReferenceKind
from quadmj.plant import Plant
from quadmj.reference import build_reference, flat_outputs

DT = 0.002
# A minimum-jerk move: the thrusts ramp, so a command one step off differs from the right one by far more
# than rounding (a helix's slow sinusoid would too, by less).
MOVE = {"kind": ReferenceKind.POINT, "position": (0.0, 0.0, 1.0), "goal": (0.6, -0.4, 1.1), "move_time": 2.0}


def _reference(plant: Plant):
    cfg = ReferenceConfig(**MOVE)
    return build_reference(plant, flat_outputs(cfg), 2.2, DT, cfg.tilt_max_deg)


@pytest.mark.parametrize("airframe", ["os4", "x250", "cf2"])
def test_mujocos_actuator_flown_open_loop_follows_the_reference_rotor_state(airframe: str) -> None:
    """MuJoCo's lagged actuators, started on row 0's rotor state and driven by ``u[k]`` over step k's physics
    steps, reach row k+1's rotor state after every step, to rounding (one step early they miss it by the
    thrust's change over a step, here over 1e-4 of the command)."""
    plant = Plant.from_path(airframe)
    ref = _reference(plant)
    m = plant.model
    nsub = int(round(DT / m.opt.timestep))
    assert nsub * m.opt.timestep == pytest.approx(DT)
    assert plant.na > 0 and np.all(plant.motor_tau[plant.act_ids] > 0)
    d = mujoco.MjData(m)
    a0 = m.nq + m.nv
    d.qpos[:], d.qvel[:] = ref.state[0, : m.nq], ref.state[0, m.nq : a0]
    d.act[:] = ref.state[0, a0:]
    err = np.empty(len(ref.t) - 1)
    for k in range(len(ref.t) - 1):
        d.ctrl[:] = ref.u[k]
        for _ in range(nsub):
            mujoco.mj_step(m, d)  # the act integration does not depend on where the body drifts open loop
        want = ref.state[k + 1, a0:]
        err[k] = np.abs(d.act - want).max() / np.abs(want).max()
        d.act[:] = want  # each step from the reference's own state: no rounding carried over
    assert err.max() < 1e-12, f"worst step {err.argmax()}: {err.max():.3g}"
    # not a test that cannot fail: the commands vary by much more than the tolerance along the move
    assert np.abs(np.diff(ref.u, axis=0)).max() > 1e-4 * np.abs(ref.u).max()


def test_the_discrete_lag_maps_row_k_to_row_k_plus_1(os4: Plant) -> None:
    """The seed's first-order motor model, discretized exactly: ``T_{k+1} = T_k e^{-dt/tau} + u_k (1 - e^{-dt/tau})``
    holds row to row, and the one-step-early pairing ``T_k = T_{k-1} e^{-dt/tau} + u_k (1 - e^{-dt/tau})`` does not."""
    ref = _reference(os4)
    a0 = os4.model.nq + os4.model.nv
    T = np.zeros((len(ref.t), os4.nu))
    T[:, os4.act_ids] = ref.state[:, a0:]
    decay = np.exp(-DT / os4.motor_tau)
    scale = np.abs(ref.u).max()
    ahead = T[1:] - (T[:-1] * decay + ref.u[:-1] * (1 - decay))
    early = T[1:] - (T[:-1] * decay + ref.u[1:] * (1 - decay))
    assert np.abs(ahead).max() < 1e-12 * scale
    assert np.abs(early).max() > 1e-6 * scale
