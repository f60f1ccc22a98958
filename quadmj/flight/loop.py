"""The control loop, compiled: the order of one control step, and nothing else.

Each step (seed Fig. 4, MuJoCo in place of the Simulink plant): the truth's sensors are read with noise and
faults (:mod:`quadmj.sensors`), the EKF corrects its prior with them (:mod:`quadmj.estimation.stages`), the
TVLQR computes the controls from the estimate (:mod:`quadmj.control.tracking`), the truth advances ``nsub``
physics steps with its disturbances and rotor drag (:mod:`quadmj.plant.compiled`), a log row is written, and the
EKF predicts with the controls it sent. :func:`fly_chunk` runs whole stretches of a flight without returning to Python;
:mod:`quadmj.flight.sim` sets the flight up, handles fault events, observers and Ctrl-C between stretches.

Each role's step is its own module's; the packs (:class:`TruthPack`, :class:`LogPack` here, the others with
their roles) are built once per flight.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

import mujoco
import numpy as np

from quadmj.control.tracking import CtrlPack, disturbance_ff, lqr_control
from quadmj.estimation.stages import EkfPack, ekf_predict, ekf_update
from quadmj.faults import MocapMode
from quadmj.jitcache import njit
from quadmj.plant import mjc
from quadmj.plant.compiled import MjView, apply_drag, get_state, state_add, state_diff
from quadmj.sensors import SensorI, SensorPack, SuiteCode, imu_mocap_measure, mocap_delay

__all__ = [
    "cache_ready",
    "TruthI",
    "DIV_OK",
    "TruthPack",
    "LogPack",
    "fly_chunk",
    "DIV_NONFINITE",
    "DIV_BADQACC",
    "DIV_DISTANCE",
]


# fly_chunk exit codes
DIV_OK, DIV_NONFINITE, DIV_BADQACC, DIV_DISTANCE = range(4)




_WARN_BADQACC = int(mujoco.mjtWarning.mjWARN_BADQACC)



class TruthI(IntEnum):
    """Integer settings of the truth, by name: positions in :attr:`TruthPack.ip`."""

    NQ = 0
    NV = 1
    NA = 2
    QPOS_ADR = 3
    DOF_ADR = 4
    NSUB = 5
    HAS_DRAG = 6
    HAS_WIND = 7
    IMPLICIT = 8

class TruthPack(NamedTuple):
    """The true vehicle: MjData views, drag map, command limits, disturbances and wind per step."""

    mj: MjView  # the truth's MjData
    warning: np.ndarray
    opt_wind: np.ndarray
    D: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    w_noise: np.ndarray
    u_noise: np.ndarray
    winds: np.ndarray
    ip: np.ndarray  # (len(TruthI),) int64, by TruthI


class LogPack(NamedTuple):
    """Per-step log rows (schema in :mod:`quadmj.telemetry`)."""

    state: np.ndarray
    est: np.ndarray
    P_hist: np.ndarray
    ctrl: np.ndarray
    meas: np.ndarray
    nis: np.ndarray
    nis_dof: np.ndarray
    rejected: np.ndarray
    dist: np.ndarray
    P_dist: np.ndarray


@njit(nogil=True)  # releases the GIL: viewer threads run meanwhile
def fly_chunk(
    k0: int, k1: int, base: int, tr: TruthPack, e: EkfPack, sn: SensorPack, ct: CtrlPack, lg: LogPack,
    diverge: float, check_every: int,
) -> tuple[int, int, float]:  # fmt: skip
    """Fly control steps ``k0 .. k1-1`` (see :mod:`quadmj.flight.sim` for the order of a step).

    The per-step arrays of the packs (noise, fault tables, reference, gains, log rows) hold the current
    segment of the flight: step ``k`` is their row ``k - base``.

    Returns ``(k_done, code, value)``: the number of the step after the last one completed, a divergence
    code (``DIV_*``; checked every ``check_every`` steps) and, for ``DIV_DISTANCE``, the distance [m].
    """
    td = tr.mj  # the truth's MjData
    tip = tr.ip
    nq, nv = tip[TruthI.NQ], tip[TruthI.NV]
    qa, va = tip[TruthI.QPOS_ADR], tip[TruthI.DOF_ADR]
    nsub = tip[TruthI.NSUB]
    t_drag = tip[TruthI.HAS_DRAG] != 0
    has_wind = tip[TruthI.HAS_WIND] != 0
    implicit = tip[TruthI.IMPLICIT] != 0
    sip = sn.ip
    suite = sip[SensorI.SUITE]
    every = sip[SensorI.MOCAP_EVERY]
    lat = sip[SensorI.LATENCY]
    nu_ = td.ctrl.shape[0]
    nx = e.A_fd.shape[0]
    nx_v = nx
    nref = ct.ref_state.shape[0]
    upd = np.empty(3)
    dxc = ct.z[:nx]
    wind = np.zeros(3)
    for k in range(k0, k1):
        j = k - base  # row of this step in the segment's arrays
        # 1. truth forces at x_k (drag + disturbance), forward pass, sensors
        if has_wind:
            wind[:] = tr.winds[j]
            tr.opt_wind[:] = wind
        apply_drag(td.qpos, td.qvel, qa, va, wind, tr.D, t_drag, td.xfrc)
        for i in range(6):
            td.xfrc[i] += tr.w_noise[j, i]
        mjc.mj_forward(td.mptr, td.dptr)
        has_mocap = False
        if suite == SuiteCode.IMU_MOCAP:
            mode = sn.modes[j]
            has_mocap = mode != MocapMode.DROPOUT and k % every == 0
            imu_mocap_measure(
                td.sensordata, sip[SensorI.GYRO_ADR], sip[SensorI.ACCEL_ADR], sip[SensorI.MOCAP_POS_ADR],
                sip[SensorI.MOCAP_QUAT_ADR], sn.gyro_bias, sn.accel_bias, sn.n_gyro[j], sn.n_acc[j], sn.n_mp[j],
                sn.n_mq[j], has_mocap, sn.imu, sn.mocap_pos, sn.mocap_quat,
            )  # fmt: skip
            if has_mocap:
                if mode == MocapMode.STUCK and np.isnan(sn.stuck_pos[0]):
                    has_mocap = False  # stuck before any sample: the tracker delivers nothing
                elif mode == MocapMode.STUCK:
                    sn.mocap_pos[:] = sn.stuck_pos
                    sn.mocap_quat[:] = sn.stuck_quat
                else:
                    if mode == MocapMode.GLITCH:
                        for i in range(3):
                            sn.mocap_pos[i] += sn.glitch[i]
                    sn.stuck_pos[:] = sn.mocap_pos
                    sn.stuck_quat[:] = sn.mocap_quat
            if lat > 0:  # this step's sample (faults and all) waits; the one taken lat steps ago is delivered
                has_mocap = mocap_delay(sn.late_ok, sn.late_pos, sn.late_quat, k % lat, has_mocap, sn.mocap_pos,
                                        sn.mocap_quat)  # fmt: skip
        else:
            get_state(td.qpos, td.qvel, td.act, sn.full)
            state_add(td.mptr, sn.full, sn.n_full[j], nq, nv)
        # 2. estimator update (measurements only)
        ekf_update(
            e, suite == SuiteCode.IMU_MOCAP, sn.imu, has_mocap, sn.mocap_pos, sn.mocap_quat, suite == SuiteCode.FULL,
            sn.full, upd,
        )  # fmt: skip
        # 3. control from the estimate
        kr = min(j, nref - 1)
        state_diff(e.mj.mptr, e.x, ct.ref_state[kr], nq, nv, dxc)
        if ct.Kff.shape[1] == 6:  # the learned wrench fed forward on the trim (tracking.disturbance_ff)
            disturbance_ff(ct.Kff, e.x[qa + 3 : qa + 7], e.dist, ct.u_ff)
        lqr_control(ct, kr, nx)
        # 4. truth advances with noisy commands; the estimator predicts with what was sent
        for i in range(nu_):
            td.ctrl[i] = min(max(ct.u[i] + tr.u_noise[j, i], tr.lo[i]), tr.hi[i])
        mjc.mj_forwardSkip(td.mptr, td.dptr, mjc.STAGE_VEL, 1)
        get_state(td.qpos, td.qvel, td.act, lg.state[j])
        if implicit:
            mjc.mj_implicit(td.mptr, td.dptr)
        else:
            mjc.mj_Euler(td.mptr, td.dptr)
        for _ in range(nsub - 1):
            apply_drag(td.qpos, td.qvel, qa, va, wind, tr.D, t_drag, td.xfrc)
            for i in range(6):
                td.xfrc[i] += tr.w_noise[j, i]
            mjc.mj_step(td.mptr, td.dptr)
        lg.est[j] = e.x
        lg.P_hist[j] = e.P[:nx_v, :nx_v]
        lg.dist[j] = e.dist
        for i in range(e.dist.shape[0]):
            lg.P_dist[j, i] = e.P[nx_v + i, nx_v + i]
        lg.ctrl[j] = ct.u
        row = lg.meas[j]
        if suite == SuiteCode.IMU_MOCAP:
            row[:6] = sn.imu
            if has_mocap:
                row[6:9] = sn.mocap_pos
                row[9:13] = sn.mocap_quat
            else:
                row[6:13] = np.nan
        else:
            row[:] = sn.full
        lg.nis[j] = upd[0]
        lg.nis_dof[j] = upd[1]
        lg.rejected[j] = upd[2]
        ekf_predict(e, ct.u)
        if k % check_every == 0:
            for i in range(nq):
                if not np.isfinite(td.qpos[i]):
                    return k + 1, DIV_NONFINITE, 0.0
            for i in range(nv):
                if not np.isfinite(td.qvel[i]):
                    return k + 1, DIV_NONFINITE, 0.0
            if tr.warning[_WARN_BADQACC] > 0:
                return k + 1, DIV_BADQACC, 0.0
            s = 0.0
            for i in range(3):
                dd = lg.state[j, qa + i] - ct.ref_state[min(j, nref - 1), qa + i]
                s += dd * dd
            dist = np.sqrt(s)
            if dist > diverge:
                return k + 1, DIV_DISTANCE, dist
    return k1, DIV_OK, 0.0


def cache_ready() -> bool:
    """Whether the flight loop's machine code is in numba's on-disk cache for this source.

    When it is not (a fresh install, or after any compiled module changed), the first flight of a process
    compiles the loop and the stages it inlines first — 2-3 minutes on a 2-core machine; later flights load
    it in milliseconds. Reads numba's cache index (a private API: any failure answers True, i.e. "say nothing").
    """
    try:
        return bool(fly_chunk._cache._cache_file._load_index())
    except Exception:  # noqa: BLE001 - a courtesy check, never an error
        return True
