"""The compiled flatness fixed point against its NumPy oracle (``tests/oracles/flatness_numpy.py``)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from quadmj.config import ReferenceConfig, ReferenceKind
from quadmj.plant import Plant
from quadmj.plant.compiled import flatness_rows
from quadmj.reference import flat_outputs
from tests.oracles.flatness_numpy import flatness_numpy

DT = 0.002


@pytest.mark.parametrize("airframe", ["os4", "tests/data/x2_style.xml", "x250"])
@pytest.mark.parametrize("win", [1, 15])
def test_compiled_fixed_point_matches_the_numpy_oracle(airframe: str, win: int) -> None:
    """Every output row agrees to 1e-9 (relative to its column's scale) on a tilted helix, for airframes with and
    without a CoM offset and rotor drag, with and without smoothing; the quaternion up to its sign."""
    plant = Plant.from_path(airframe)
    cfg = ReferenceConfig(kind=ReferenceKind.HELIX, radius=1.0, period=4.0, climb_rate=0.2)
    tt = DT * np.arange(-2, 400)
    p, v, acc = flat_outputs(cfg).fn(tt)
    yaw = 0.3 + 0.2 * tt  # a turning heading
    m, d = plant.model, mujoco.MjData(plant.model)
    nr = len(tt)
    out = {k: np.empty((nr, 3)) for k in ("p_o", "v_o", "w", "a_o", "alpha", "F", "tau_o")}
    quat, Rm, qfrc = np.empty((nr, 4)), np.empty((nr, 3, 3)), np.empty((nr, m.nv))
    ok = flatness_rows(
        m._address, d._address, d.qpos, d.qvel, d.qacc, d.qfrc_inverse, plant.qpos_adr, plant.dof_adr, p, v, acc,
        yaw, np.ascontiguousarray(plant.com_offset), bool(np.any(plant.com_offset != 0)),
        np.ascontiguousarray(plant.drag_matrix), plant.mass, plant.gravity, 3, win, DT, out["p_o"], quat, out["v_o"],
        out["w"], out["a_o"], out["alpha"], Rm, out["F"], out["tau_o"], qfrc,
    )  # fmt: skip
    assert ok
    ref = flatness_numpy(plant, p, v, acc, yaw, 3, win, DT)
    for key, val in out.items():
        scale = max(np.abs(ref[key]).max(), 1e-6)
        np.testing.assert_allclose(val, ref[key], rtol=0, atol=1e-9 * scale, err_msg=key)
    np.testing.assert_allclose(quat * np.sign(quat[:, :1]), ref["quat"], rtol=0, atol=1e-12)
    assert np.any(plant.drag_matrix != 0) or airframe != "os4"  # os4 exercises the drag terms
