"""What a Rerun recording of a flight holds: its entities, the layout it opens with, and how a flight is logged.

Shared by the headless ``flight.rrd`` (:func:`quadmj.viz.rerun_rec.write_rrd`) and the live stream
(:class:`quadmj.viz.rerun_live.RerunLiveObserver`), so both show the same entities.

Entities (all in the world frame, z up, metres; one time line, ``sim_time``)
-----------------------------------------------------------------------------------
=========================  =========================================================================
``world/quad``             Transform3D per step (true pose); static child meshes ``world/quad/geom/*``
``world/reference``        static line strip of the reference path
``world/trail``            static line strip of the whole flown path (logged once, not per step)
``world/thrust``           Arrows3D per step, one per rotor, length 2 arm lengths at the rotor limit
``world/thrust_total``     Arrows3D per step, the total thrust vector from the centre of mass
``world/estimate``         Points3D per step: the EKF position
``world/estimate/cov``     Ellipsoids3D per step: its 3σ position-covariance ellipsoid
``world/plan/path``        the convex plan's knots (when the run flew one): static, or, when the flight
                           re-planned, the first plan at t = 0 and every re-plan at its take-over time
``world/plan/thrust``      its thrust vectors as red quivers (the seed's Fig. 13a), as ``world/plan/path``
``run/replan``             a re-planned flight: each re-plan's outcome (TextLog at its take-over time)
``world/keepout/<i>``      keep-out zones (``guidance.obstacles``): static, or a moving sphere per step
``plots/pos_err_mm``       x, y, z tracking error ``pos - pos_ref`` [mm]
``plots/est_err_mm``       x, y, z estimation error ``pos_est - pos`` [mm]
``plots/est_3sigma_mm``    x, y, z 3σ of the EKF position covariance [mm]
``plots/thrust_N``         rotor thrust states [N], one series per rotor
``plots/energy_J``         rotor energy used [J]
``plots/nees``, ``plots/nis``  filter consistency (steps where defined)
=========================  =========================================================================

Quaternions: MuJoCo stores (w, x, y, z), Rerun takes (x, y, z, w); :func:`to_xyzw` is the only place
that converts.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from quadmj.viz.scene import Airframe, mat_to_quat, quat_to_mat, vertex_normals

__all__ = ["ENTITIES", "APP_ID", "MAX_STATIC_POINTS", "to_xyzw", "resample", "blueprint", "log_static", "log_steps",
           "summary_text"]  # fmt: skip

# Entities with one row per logged step (the read-back test checks these counts).
ENTITIES = (
    "world/quad",
    "world/thrust",
    "world/thrust_total",
    "world/estimate",
    "world/estimate/cov",
    "plots/pos_err_mm",
    "plots/est_err_mm",
    "plots/est_3sigma_mm",
    "plots/thrust_N",
    "plots/energy_J",
)
APP_ID = "quadmj"
MAX_STATIC_POINTS = 20000  # static strips are resampled to at most this many points
_RGB_AXES = [[230, 60, 50], [60, 170, 60], [50, 100, 230]]


def to_xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) from MuJoCo's (w, x, y, z) to Rerun's (x, y, z, w)."""
    q = np.asarray(q_wxyz)
    return np.concatenate([q[..., 1:4], q[..., :1]], axis=-1)


def resample(p: np.ndarray, n: int = MAX_STATIC_POINTS) -> np.ndarray:
    """At most ``n`` of the (M, 3) points ``p`` by even striding, the last one kept."""
    if len(p) <= n:
        return p
    return p[np.unique(np.r_[np.linspace(0, len(p) - 1, n).round().astype(int), len(p) - 1])]


def _cov_ellipsoids(P: np.ndarray, nsigma: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Semi-axes (N, 3) [m] and world orientations (N, 4) wxyz of the ``nsigma`` ellipsoids of (N, 3, 3)."""
    w, V = np.linalg.eigh(0.5 * (P + np.swapaxes(P, 1, 2)))
    flip = np.linalg.det(V) < 0
    V[flip, :, 0] *= -1.0  # proper rotations
    return nsigma * np.sqrt(np.clip(w, 0.0, None)), mat_to_quat(V)


def blueprint() -> Any:
    """The layout a recording opens with: the 3-D flight left, error, thrust and filter plots right."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="flight"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="plots/pos_err_mm", name="tracking error [mm]"),
                rrb.TimeSeriesView(
                    origin="plots", contents=["plots/est_err_mm", "plots/est_3sigma_mm"], name="estimate error, 3σ [mm]"
                ),
                rrb.TimeSeriesView(origin="plots/thrust_N", name="rotor thrust [N]"),
                rrb.Horizontal(
                    rrb.TimeSeriesView(origin="plots/energy_J", name="energy [J]"),
                    rrb.TimeSeriesView(origin="plots", contents=["plots/nees", "plots/nis"], name="NEES, NIS"),
                ),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="sim_time", expanded=True),
        collapse_panels=False,
    )


def plan_scale(plan: Any) -> float:
    """Metres of quiver per newton of a plan's thrust (its largest thrust draws 12 % of its extent)."""
    r = np.asarray(plan["r"], dtype=float)
    T = np.asarray(plan["thrust"], dtype=float)
    extent = float(max(np.ptp(r, axis=0).max(), 0.5))
    return 0.12 * extent / (float(np.max(np.linalg.norm(T, axis=1))) or 1.0)


def log_plan(rec: Any, r: Any, thrust: Any, scale: float, t: float | None) -> None:
    """A plan's path, knots and thrust quivers (``scale`` [m/N]): static when ``t`` is None, else at ``t`` [s]."""
    import rerun as rr

    r = np.asarray(r, dtype=float)
    T = np.asarray(thrust, dtype=float)
    static = t is None
    if not static:
        rec.set_time("sim_time", duration=float(t))
    rec.log("world/plan/path", rr.LineStrips3D([r], colors=[40, 170, 80], radii=0.004), static=static)
    rec.log("world/plan/knots", rr.Points3D(r, colors=[40, 170, 80], radii=0.012), static=static)
    rec.log("world/plan/thrust", rr.Arrows3D(origins=r, vectors=T * scale, colors=[220, 20, 20], radii=0.004),
            static=static)  # fmt: skip


def replan_text(event: dict) -> str:
    """One line on a re-plan (``replans.jsonl``'s event): outcome, solver, times."""
    st = str(event.get("status", "?"))
    line = f"re-plan at {float(event.get('t_apply', 0.0)):.2f} s: {st}"
    if event.get("solver"):
        line += f" ({event['solver']}, {float(event.get('job_ms') or 0.0):.1f} ms)"
    if st == "free_tf":
        line += f", deadline moved to {float(event['t_goal']):.2f} s"
    if event.get("reason"):
        line += f"; {event['reason']}"
    return line


def log_replan(rec: Any, event: dict, plan: Any, scale: float) -> None:
    """A re-plan at its take-over time ``event["t_apply"]`` [s]: its plan (when not holding) and its outcome."""
    import rerun as rr

    t = float(event["t_apply"])
    if plan is not None:
        log_plan(rec, plan["r"], plan["thrust"], scale, t)
    rec.set_time("sim_time", duration=t)
    level = rr.TextLogLevel.WARN if event.get("status") in ("hold", "free_tf") else rr.TextLogLevel.INFO
    rec.log("run/replan", rr.TextLog(replan_text(event), level=level))


def log_static(rec: Any, af: Airframe, ref: np.ndarray | None, plan: dict | None, text: str | None,
               replanned: bool = False) -> None:  # fmt: skip
    """Everything that does not change during a flight: axes, airframe meshes, reference, plan, series styles.

    ``replanned``: the flight re-planned, so the plan is logged at t = 0 (re-plans replace it in time).
    """
    import rerun as rr

    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    axes = rr.Arrows3D(origins=np.zeros((3, 3)), vectors=0.5 * np.eye(3), colors=_RGB_AXES)
    rec.log("world/origin", axes, static=True)
    for i, m in enumerate(af.meshes):
        rgba = (np.clip(m.rgba, 0, 1) * 255).round().astype(np.uint8)
        rec.log(
            f"world/quad/geom/{i}_{m.name}",
            rr.Mesh3D(
                vertex_positions=m.vertices,
                triangle_indices=m.faces,
                vertex_normals=vertex_normals(m.vertices, m.faces).astype(np.float32),
                albedo_factor=rgba,
            ),
            static=True,
        )
    if ref is not None and len(ref) >= 2:
        rec.log("world/reference", rr.LineStrips3D([resample(ref)], colors=[255, 140, 0], radii=0.006), static=True)
    if plan is not None and not replanned:
        log_plan(rec, plan["r"], plan["thrust"], plan_scale(plan), None)
    elif plan is not None:  # the first plan at t = 0; each re-plan replaces it at its time (log_replan)
        log_plan(rec, plan["r"], plan["thrust"], plan_scale(plan), 0.0)
    rec.log("world/thrust", rr.Arrows3D.from_fields(colors=[[230, 50, 40]], radii=[0.006]), static=True)
    rec.log("world/thrust_total", rr.Arrows3D.from_fields(colors=[[200, 0, 160]], radii=[0.01]), static=True)
    rec.log("world/estimate", rr.Points3D.from_fields(colors=[[120, 200, 255]], radii=[0.015]), static=True)
    rec.log(
        "world/estimate/cov",
        rr.Ellipsoids3D.from_fields(colors=[[150, 60, 220]], fill_mode=rr.components.FillMode.MajorWireframe),
        static=True,
    )
    xyz = ["x", "y", "z"]
    rec.log("plots/pos_err_mm", rr.SeriesLines(names=xyz, colors=_RGB_AXES), static=True)
    rec.log("plots/est_err_mm", rr.SeriesLines(names=[f"err {a}" for a in xyz], colors=_RGB_AXES), static=True)
    rec.log(
        "plots/est_3sigma_mm",
        rr.SeriesLines(names=[f"3σ {a}" for a in xyz], colors=_RGB_AXES, widths=[0.5] * 3),
        static=True,
    )
    rec.log("plots/thrust_N", rr.SeriesLines(names=list(af.rotor_names)), static=True)
    rec.log("plots/energy_J", rr.SeriesLines(names=["energy"]), static=True)
    rec.log("plots/nees", rr.SeriesLines(names=["NEES"]), static=True)
    rec.log("plots/nis", rr.SeriesLines(names=["NIS"]), static=True)
    if text:
        rec.log("run/summary", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)


def keepouts(info: Mapping[str, Any]) -> list:
    """The world's keep-out zones of a flight (meta.json's ``config.guidance.obstacles``), parsed; [] without."""
    from quadmj.errors import GuidanceError
    from quadmj.guidance.obstacles import parse_obstacle

    out = []
    for spec in ((info.get("config") or {}).get("guidance") or {}).get("obstacles") or ():
        try:
            out.append(parse_obstacle(str(spec)))
        except GuidanceError:  # another version's spec: not drawn
            pass
    return out


def log_keepouts(rec: Any, zones: Sequence[Any], t: np.ndarray | None) -> None:
    """Keep-out zones: a static sphere or cylinder once (``t`` None), a moving sphere at times ``t`` [s]."""
    import rerun as rr

    from quadmj.guidance.obstacles import Cylinder, MovingSphere, Sphere

    for i, o in enumerate(zones):
        ent = f"world/keepout/{i}"
        if isinstance(o, MovingSphere):
            if t is None or len(t) == 0:
                continue
            tt = np.asarray(t, dtype=float)[:: max(1, len(t) // 50)]  # ~50 poses per batch
            rec.send_columns(ent, [rr.TimeColumn("sim_time", duration=tt)], rr.Ellipsoids3D.columns(
                centers=o.center_at(tt), half_sizes=np.full((len(tt), 3), o.radius)))  # fmt: skip
        elif t is None and isinstance(o, Sphere):
            rec.log(ent, rr.Ellipsoids3D(centers=[o.center], half_sizes=[[o.radius] * 3], colors=[230, 60, 60],
                                         fill_mode=rr.components.FillMode.Solid), static=True)  # fmt: skip
        elif t is None and isinstance(o, Cylinder):
            rec.log(ent, rr.Cylinders3D(lengths=[6.0], radii=[o.radius], centers=[[o.x, o.y, 3.0]],
                                        colors=[230, 60, 60]), static=True)  # fmt: skip
        if t is None and isinstance(o, MovingSphere):  # its style, once
            rec.log(ent, rr.Ellipsoids3D.from_fields(colors=[[230, 60, 60]], fill_mode=rr.components.FillMode.Solid),
                    static=True)  # fmt: skip


def log_steps(rec: Any, af: Airframe, arr: dict[str, np.ndarray]) -> None:
    """Send N steps as column batches.

    ``arr`` holds t (N,) [s] and pos, quat, pos_est, P_pos, pos_ref, thrust, energy, nis, nees with the
    shapes of :class:`quadmj.telemetry.Frame`'s fields stacked along a first axis of length N.
    """
    import rerun as rr

    t = arr["t"]
    n = len(t)
    if n == 0:
        return
    nr = len(af.rotor_pos)
    times = [rr.TimeColumn("sim_time", duration=t)]
    pos, quat = arr["pos"], arr["quat"]
    rec.send_columns("world/quad", times, rr.Transform3D.columns(translation=pos, quaternion=to_xyzw(quat)))

    # Thrust quivers in the world: each rotor's axis times its thrust (seed Fig. 2 forces).
    m_per_N = 2.0 * af.size / float(np.max(af.thrust_max))
    origins, axes = af.rotors_world(pos, quat)
    vec = axes * (arr["thrust"][:, :, None] * m_per_N)
    rec.send_columns(
        "world/thrust",
        times,
        rr.Arrows3D.columns(origins=origins.reshape(-1, 3), vectors=vec.reshape(-1, 3)).partition([nr] * n),
    )
    R = quat_to_mat(quat)
    com = pos + R @ af.com
    F = np.einsum("nij,rj,nr->ni", R, af.rotor_axis, arr["thrust"])
    rec.send_columns(
        "world/thrust_total",
        times,
        rr.Arrows3D.columns(origins=com, vectors=F * (2.0 * af.size / float(np.sum(af.thrust_max)))),
    )

    # The estimate and its 3σ ellipsoid (world-aligned principal axes).
    pe = arr["pos_est"]
    rec.send_columns("world/estimate", times, rr.Points3D.columns(positions=pe))
    semi, q = _cov_ellipsoids(arr["P_pos"])
    rec.send_columns(
        "world/estimate/cov", times, rr.Ellipsoids3D.columns(centers=pe, half_sizes=semi, quaternions=to_xyzw(q))
    )

    # Time series.
    sig3 = 3e3 * np.sqrt(np.clip(np.diagonal(arr["P_pos"], axis1=1, axis2=2), 0, None))
    rec.send_columns("plots/pos_err_mm", times, rr.Scalars.columns(scalars=1e3 * (pos - arr["pos_ref"])))
    rec.send_columns("plots/est_err_mm", times, rr.Scalars.columns(scalars=1e3 * (pe - pos)))
    rec.send_columns("plots/est_3sigma_mm", times, rr.Scalars.columns(scalars=sig3))
    rec.send_columns("plots/thrust_N", times, rr.Scalars.columns(scalars=arr["thrust"]))
    rec.send_columns("plots/energy_J", times, rr.Scalars.columns(scalars=arr["energy"]))
    for name in ("nees", "nis"):
        v = arr[name]
        ok = np.isfinite(v)
        if np.any(ok):
            rec.send_columns(
                f"plots/{name}",
                [rr.TimeColumn("sim_time", duration=t[ok])],
                rr.Scalars.columns(scalars=v[ok]),
            )


def summary_text(meta: Mapping[str, Any], metrics: Mapping[str, Any] | None) -> str:
    """The run's Markdown summary (scenario, model, seed and the metrics table) for ``run/summary``."""
    head = f"model `{meta.get('model', '?')}` · seed {meta.get('seed', '?')}"
    lines = [f"# {meta.get('scenario', 'flight')}", "", head]
    if metrics:
        lines += ["", "| metric | value |", "|---|---|"]
        lines += [f"| {k} | {v:.6g} |" if isinstance(v, float) else f"| {k} | {v} |" for k, v in metrics.items()]
    return "\n".join(lines)
