"""The compiled flatness fixed point against its NumPy oracle (``tests/oracles/flatness_numpy.py``)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from quadmj.config import ReferenceConfig, ReferenceKind, load_scenario
from quadmj.plant import Plant
from quadmj.plant.compiled import flatness_rows, inverse_rows
from quadmj.reference import ReferenceSource, flat_outputs
from quadmj.reference_contact import _inverse_model, inverse_by_stages
from tests.oracles.flatness_numpy import flatness_numpy
from tests.unit.airframe_gen import draw

DT = 0.002


@pytest.mark.parametrize("airframe", ["os4", "tests/data/x2_style.xml", "x250"])
@pytest.mark.parametrize("win", [1, 15])
@pytest.mark.parametrize("stages", [False, True])
def test_compiled_fixed_point_matches_the_numpy_oracle(airframe: str, win: int, stages: bool) -> None:
    """Every output row agrees to 1e-9 (relative to its column's scale) on a tilted helix, for airframes with and
    without a CoM offset and rotor drag, with and without smoothing, through ``mj_inverse`` and through its stages
    (on the contact-free copy of the model the reference uses); the quaternion up to its sign."""
    plant = Plant.from_path(airframe)
    cfg = ReferenceConfig(kind=ReferenceKind.HELIX, radius=1.0, period=4.0, climb_rate=0.2)
    tt = DT * np.arange(-2, 400)
    p, v, acc = flat_outputs(cfg).fn(tt)
    yaw = 0.3 + 0.2 * tt  # a turning heading
    m = _inverse_model(plant.model) if stages else plant.model
    assert not stages or inverse_by_stages(m)
    d = mujoco.MjData(m)
    nr = len(tt)
    out = {k: np.empty((nr, 3)) for k in ("p_o", "v_o", "w", "a_o", "alpha", "F", "tau_o")}
    quat, Rm, qfrc = np.empty((nr, 4)), np.empty((nr, 3, 3)), np.empty((nr, m.nv))
    ok = flatness_rows(
        m._address, d._address, d.qpos, d.qvel, d.qacc, d.qfrc_inverse, d.qfrc_passive, m.dof_armature, stages,
        plant.qpos_adr, plant.dof_adr, p, v, acc, yaw, np.ascontiguousarray(plant.com_offset),
        bool(np.any(plant.com_offset != 0)), np.ascontiguousarray(plant.drag_matrix), plant.mass, plant.gravity, 3,
        win, DT, out["p_o"], quat, out["v_o"], out["w"], out["a_o"], out["alpha"], Rm, out["F"], out["tau_o"], qfrc,
    )  # fmt: skip
    assert ok
    ref = flatness_numpy(plant, p, v, acc, yaw, 3, win, DT)
    for key, val in out.items():
        scale = max(np.abs(ref[key]).max(), 1e-6)
        np.testing.assert_allclose(val, ref[key], rtol=0, atol=1e-9 * scale, err_msg=key)
    np.testing.assert_allclose(quat * np.sign(quat[:, :1]), ref["quat"], rtol=0, atol=1e-12)
    assert np.any(plant.drag_matrix != 0) or airframe != "os4"  # os4 exercises the drag terms


@pytest.mark.parametrize("model", ["os4", "x250", "cf2", "os4+", *[f"draw:{s}" for s in range(12)]])
def test_the_inverse_by_stages_is_mj_inverse(model: str) -> None:
    """``inverse_rows`` with ``stages`` (RNE with the acceleration term, the armature, the passive forces) gives
    ``mj_inverse``'s ``qfrc_inverse`` to rounding (1e-12 of the row's scale; measured 3e-15) at 200 random states
    far from the ground, on the shipped airframes, on os4 with armature, gravity compensation and the ellipsoid fluid
    model (``os4+``) and on generated ones (fluid model or none, CoM offsets, arms as child bodies); a model with a
    constraint, a tendon, a flex or the discrete inverse keeps ``mj_inverse``."""
    if model == "os4+":
        plant = Plant.from_path("os4")
        spec = mujoco.MjSpec.from_file(str(plant.source))
        body = spec.body(mujoco.mj_id2name(plant.model, mujoco.mjtObj.mjOBJ_BODY, plant.body_id))
        body.gravcomp = 0.3
        for j in body.joints:
            j.armature = 0.02
        for g in body.geoms:
            g.fluid_ellipsoid = 1
        m0, qa, va = spec.compile(), plant.qpos_adr, plant.dof_adr
        assert m0.ngravcomp and m0.dof_armature.min() > 0
    elif model.startswith("draw:"):
        m0 = mujoco.MjModel.from_xml_string(draw(int(model[5:])).xml)
        j = int(np.flatnonzero(m0.jnt_type == mujoco.mjtJoint.mjJNT_FREE)[0])
        qa, va = int(m0.jnt_qposadr[j]), int(m0.jnt_dofadr[j])
    else:
        plant = Plant.from_path(model)
        m0, qa, va = plant.model, plant.qpos_adr, plant.dof_adr
    m = _inverse_model(m0)
    assert inverse_by_stages(m)
    rng = np.random.default_rng(11)
    n = 200
    p = rng.uniform(-2, 2, (n, 3)) + [0.0, 0.0, 50.0]  # no contact anywhere
    quat = rng.standard_normal((n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    v, w, a, alpha = (rng.uniform(-s, s, (n, 3)) for s in (3.0, 5.0, 10.0, 50.0))
    out = {}
    for stages in (False, True):
        d = mujoco.MjData(m)
        out[stages] = np.empty((n, m.nv))
        inverse_rows(m._address, d._address, d.qpos, d.qvel, d.qacc, d.qfrc_inverse, d.qfrc_passive, m.dof_armature,
                     stages, qa, va, p, quat, v, w, a, alpha, out[stages])  # fmt: skip
    scale = np.abs(out[False]).max(axis=1, keepdims=True)
    assert np.abs(out[True] - out[False]).max(axis=None) <= 1e-12 * scale.max()
    assert np.all(np.abs(out[True] - out[False]) <= 1e-12 * scale)
    assert not inverse_by_stages(m0)  # collisions on: mj_inverse
    m.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_INVDISCRETE)
    assert not inverse_by_stages(m)
    m.opt.enableflags = m0.opt.enableflags
    one = np.ones(1)
    for over in ({"neq": 1}, {"ntendon": 1}, {"nflex": 1}, {"jnt_limited": one}, {"dof_frictionloss": one}):
        assert not inverse_by_stages(_Fake(m, **over)), over


class _Fake:
    """A model's attributes with some replaced (:func:`inverse_by_stages` only reads them)."""

    def __init__(self, m: mujoco.MjModel, **over) -> None:
        self._m, self._over = m, over

    def __getattr__(self, name: str):
        return self._over[name] if name in self._over else getattr(self._m, name)


# The rows' change from the drag-free start (three passes each) that docs/guide/lqg.md states, with ~3x margin on
# the largest measured (helix B): quaternion 3.2e-6, rates 4.6e-5 rad/s, angular acceleration 1.1e-3 rad/s^2,
# force 2.0e-6 N, torque 8.1e-6 N m.
_GUESS_BOUND = {"quat": 1e-5, "w": 1e-4, "alpha": 3e-3, "F": 1e-5, "tau_o": 3e-5}


_HELICES = [("helix-a", "os4"), ("helix-b", "os4"), ("helix-a", "x250"), ("helix-cf2", "cf2"),
            ("helix-a", "tests/data/x2_style.xml")]  # fmt: skip


@pytest.mark.parametrize("scenario, airframe", _HELICES)
def test_the_drag_guess_moves_rows_toward_the_fixed_point(scenario: str, airframe: str) -> None:
    """Three passes from the rotor-drag guess against three from the drag-free force (the NumPy oracle's
    ``guess=False``, the rows before the guess): every column is at least as near the fixed point (twelve passes),
    2-40 times nearer with rotor drag (none without: the guess is skipped), and the rows move by less than
    ``_GUESS_BOUND``, over the first 3 s of each shipped helix (the ramp and full speed)."""
    plant = Plant.from_path(airframe)
    cfg = load_scenario(scenario)
    src = ReferenceSource(plant, flat_outputs(cfg.reference), 8.0, DT)
    tt = DT * np.arange(-2, 1500)
    p, v, acc = src.flat.fn(tt)
    yaw = src._yaw(tt, v)
    if np.any(plant.com_offset != 0):  # the CoM path, as ReferenceSource.window places it
        p = p + Rotation.from_euler("z", src.yaw0).apply(plant.com_offset)
    new, conv = _compiled(plant, p, v, acc, yaw, 3, src.win), _compiled(plant, p, v, acc, yaw, 12, src.win)
    old = flatness_numpy(plant, p, v, acc, yaw, 3, src.win, DT, guess=False)
    old["quat"] = old["quat"] * np.sign(old["quat"][:, :1])
    for key, bound in _GUESS_BOUND.items():
        d_new, d_old = np.abs(new[key] - conv[key]).max(), np.abs(old[key] - conv[key]).max()
        assert d_new <= d_old + 1e-9 * np.abs(conv[key]).max(), key  # the oracle agrees to 1e-9
        assert np.abs(new[key] - old[key]).max() < bound, key


def _compiled(plant: Plant, p, v, acc, yaw, passes: int, win: int) -> dict:
    """:func:`flatness_rows` as the reference runs it (the contact-free copy, by stages); quaternions w >= 0."""
    m = _inverse_model(plant.model)
    d = mujoco.MjData(m)
    nr = len(p)
    out = {k: np.empty((nr, 3)) for k in ("p_o", "v_o", "w", "a_o", "alpha", "F", "tau_o")}
    quat, Rm, qfrc = np.empty((nr, 4)), np.empty((nr, 3, 3)), np.empty((nr, m.nv))
    c = np.ascontiguousarray(plant.com_offset)
    assert flatness_rows(
        m._address, d._address, d.qpos, d.qvel, d.qacc, d.qfrc_inverse, d.qfrc_passive, m.dof_armature, True,
        plant.qpos_adr, plant.dof_adr, p, v, acc, yaw, c, bool(np.any(c != 0)), np.ascontiguousarray(plant.drag_matrix),
        plant.mass, plant.gravity, passes, win, DT, out["p_o"], quat, out["v_o"], out["w"], out["a_o"], out["alpha"],
        Rm, out["F"], out["tau_o"], qfrc,
    )  # fmt: skip
    out["quat"] = quat * np.sign(quat[:, :1])
    return out
