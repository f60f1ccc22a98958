"""The reference's contact checks: which rows could touch the scene, refusing a row in contact, the fixed solids.

:class:`quadmj.reference.ReferenceSource` refuses a reference along which the vehicle touches anything (the
feed-forward would carry the contact force): by geometry against the scene's fixed solids (:class:`_FixedSolids`,
whatever the contact flags), and by MuJoCo's collision detection on the rows a conservative screen
(:class:`_ContactScreen`) leaves; its inverse dynamics run on a copy of the model without collisions
(:func:`_inverse_model`).
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np

from quadmj.errors import InfeasibleReference
from quadmj.plant import Plant


def _refuse_contact(m: mujoco.MjModel, d: mujoco.MjData, t: float, at: np.ndarray) -> None:
    """Refuse a reference along which the vehicle touches something: the feed-forward would carry the contact force.

    ``t`` is the reference time [s] (the grid's padding before 0 counts as 0), ``at`` the body origin [m, world].
    """

    def geom(g: int) -> str:
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
        body = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g])) or f"body {m.geom_bodyid[g]}"
        return f"geom {name!r}" if name else f"an unnamed geom of {body!r}"

    a, b = (geom(int(g)) for g in d.contact[0].geom)
    raise InfeasibleReference(
        f"the reference puts the vehicle in contact at t = {max(t, 0.0):.3f} s (body at "
        f"{np.round(at, 3).tolist()} m): {a} touches {b}"
    )


class _FixedSolids:
    """The scene's fixed solid geoms (the ground plane, walls, boxes): a reference may not put the vehicle inside one.

    Checked by geometry, whatever the vehicle's contact flags: a vehicle whose geoms collide with nothing (the
    shipped airframes' do not) would otherwise hover 5 m under the floor with status ``ok``, since no contact is
    ever found. A geom counts when it is on a body without joints, outside the vehicle, and solid to something
    (contype or conaffinity not 0: a purely visual marker is not an obstacle). The vehicle's body origin (the
    reference's position) must lie above every plane (MuJoCo's planes are infinite) and outside every sphere,
    capsule, ellipsoid, cylinder and box; meshes and height fields are left to the contact screen.
    """

    _TOL = 1e-6  # [m], beyond rounding: an origin on a surface is not inside it

    def __init__(self, plant: Plant) -> None:
        m = plant.model
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        root = plant.body_id
        G = mujoco.mjtGeom  # noqa: N806 - MuJoCo's name

        def in_vehicle(b: int) -> bool:
            return _in_subtree(m, b, root)

        def fixed(b: int) -> bool:
            return _is_fixed(m, b)

        kinds = {int(G.mjGEOM_PLANE), int(G.mjGEOM_SPHERE), int(G.mjGEOM_CAPSULE), int(G.mjGEOM_ELLIPSOID),
                 int(G.mjGEOM_CYLINDER), int(G.mjGEOM_BOX)}  # fmt: skip
        self.geoms = []  # (geom id, type, centre (3,), rotation (3, 3) geom to world, size (3,))
        for g in range(m.ngeom):
            b = int(m.geom_bodyid[g])
            if int(m.geom_type[g]) not in kinds or in_vehicle(b) or not fixed(b):
                continue
            if not (m.geom_contype[g] or m.geom_conaffinity[g]):
                continue
            self.geoms.append((g, int(m.geom_type[g]), d.geom_xpos[g].copy(), d.geom_xmat[g].reshape(3, 3).copy(),
                               m.geom_size[g].copy()))  # fmt: skip
        self._names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g, *_ in self.geoms]

    def depth(self, points: np.ndarray) -> list[np.ndarray]:
        """Signed distance [m] of each point (N, 3) [m, world] to each solid (negative inside), one (N,) per solid."""
        G = mujoco.mjtGeom  # noqa: N806
        out = []
        for _g, typ, c, R, size in self.geoms:
            x = (points - c) @ R  # the points in the geom's frame
            if typ == int(G.mjGEOM_PLANE):
                sd = x[:, 2]
            elif typ == int(G.mjGEOM_SPHERE):
                sd = np.linalg.norm(x, axis=1) - size[0]
            elif typ == int(G.mjGEOM_CAPSULE):
                z = np.clip(x[:, 2], -size[1], size[1])
                sd = np.linalg.norm(x - np.stack([0 * z, 0 * z, z], axis=1), axis=1) - size[0]
            elif typ == int(G.mjGEOM_ELLIPSOID):  # inside exactly when the scaled radius is below 1
                sd = (np.linalg.norm(x / size, axis=1) - 1.0) * float(size.min())
            elif typ == int(G.mjGEOM_CYLINDER):
                q = np.stack([np.linalg.norm(x[:, :2], axis=1) - size[0], np.abs(x[:, 2]) - size[1]], axis=1)
                sd = np.minimum(q.max(axis=1), 0.0) + np.linalg.norm(np.maximum(q, 0.0), axis=1)
            else:  # box
                q = np.abs(x) - size
                sd = np.minimum(q.max(axis=1), 0.0) + np.linalg.norm(np.maximum(q, 0.0), axis=1)
            out.append(sd)
        return out

    def refuse_inside(self, t: np.ndarray, origins: np.ndarray) -> None:
        """Refuse the reference at its first row (times ``t`` [s], body origins (N, 3) [m, world]) inside a solid.

        Raises
        ------
        InfeasibleReference
            Naming the time, the position, the geom and how deep (below a plane: how far under it).
        """
        if not self.geoms or not len(origins):
            return
        first = None
        for j, sd in enumerate(self.depth(origins)):
            bad = np.flatnonzero(sd < -self._TOL)
            if len(bad) and (first is None or bad[0] < first[0]):
                first = (int(bad[0]), j, float(sd[bad[0]]))
        if first is None:
            return
        k, j, sd = first
        g, typ = self.geoms[j][:2]
        name = self._names[j]
        what = f"geom {name!r}" if name else f"geom #{g}"
        where = (f"{-sd:.3f} m below the ground plane ({what})" if typ == int(mujoco.mjtGeom.mjGEOM_PLANE)
                 else f"{-sd:.3f} m inside the scene's fixed {what}")  # fmt: skip
        raise InfeasibleReference(
            f"the reference puts the vehicle {where} at t = {max(float(t[k]), 0.0):.3f} s (body at "
            f"{np.round(origins[k], 3).tolist()} m); a vehicle flies above the ground and outside the scene's "
            "solids, whatever its geoms' contact flags"
        )


def _inverse_model(model: mujoco.MjModel) -> mujoco.MjModel:
    """A copy of ``model`` for contact-free inverse dynamics: collision detection and sensors off."""
    m = copy.copy(model)
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT) | int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
    return m


def inverse_by_stages(m: mujoco.MjModel) -> bool:
    """Whether ``qfrc_inverse`` of the inverse model ``m`` (:func:`_inverse_model`) is its RNE, armature, passive terms.

    ``mj_inverse`` computes ``M qacc + qfrc_bias - qfrc_passive - qfrc_constraint`` (plus the tendon armature's bias,
    and a discrete-time or flex correction when enabled). Without constraint rows (contacts are off in ``m``; no
    equality, no limited joint, no dof friction loss), tendons, flexes, sleeping bodies, the discrete inverse and IPC,
    that is ``mj_rne`` with the acceleration term plus the armature term, less ``qfrc_passive``: what
    :func:`quadmj.plant.compiled.inverse_rows` computes with ``stages`` (tested against ``mj_inverse`` on the
    shipped and generated airframes). A model with any of those keeps ``mj_inverse``.
    """
    E = mujoco.mjtEnableBit  # noqa: N806 - MuJoCo's name
    if not m.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_CONTACT):
        return False
    if m.opt.enableflags & (int(E.mjENBL_INVDISCRETE) | int(E.mjENBL_SLEEP) | int(E.mjENBL_IPC)):
        return False
    return bool(m.neq == 0 and m.ntendon == 0 and m.nflex == 0 and not np.any(m.jnt_limited)
                and not np.any(m.dof_frictionloss > 0))  # fmt: skip


class _ContactScreen:
    """Which reference rows could put the vehicle in contact: a conservative test, so only those rows are checked.

    The vehicle (the free body's subtree) fits in a sphere of radius ``R`` about its body origin, whatever its
    attitude. A geom it may collide with (by the contype / conaffinity masks or an explicit ``<pair>``) that sits
    on a body without joints is fixed in the world: a row is a candidate when the sphere comes within the geom's
    bounding radius and both margins (a plane: within ``R`` plus the margins of its positive side, or below it).
    A model where such a geom can move, or whose vehicle has an unbounded geom, makes every row a candidate.
    """

    def __init__(self, plant: Plant) -> None:
        m = plant.model
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        root = plant.body_id

        def in_vehicle(b: int) -> bool:
            return _in_subtree(m, b, root)

        def fixed(b: int) -> bool:
            return _is_fixed(m, b)

        veh = [g for g in range(m.ngeom) if in_vehicle(int(m.geom_bodyid[g]))]
        pairs = {(int(a), int(b)) for a, b in zip(m.pair_geom1, m.pair_geom2, strict=True)}
        pairs |= {(b, a) for a, b in pairs}

        def collides(g: int) -> bool:
            return any(
                (m.geom_contype[g] & m.geom_conaffinity[v]) or (m.geom_contype[v] & m.geom_conaffinity[g])
                or (g, v) in pairs for v in veh
            )  # fmt: skip

        others = [g for g in range(m.ngeom) if not in_vehicle(int(m.geom_bodyid[g])) and collides(g)]
        plane = int(mujoco.mjtGeom.mjGEOM_PLANE)
        self.every_row = any(m.geom_type[v] == plane or m.geom_rbound[v] <= 0 for v in veh) or not all(
            fixed(int(m.geom_bodyid[g])) for g in others)  # fmt: skip
        x0 = d.xpos[root]
        vm = max((float(m.geom_margin[v]) for v in veh), default=0.0)
        self.R = max((float(np.linalg.norm(d.geom_xpos[v] - x0) + m.geom_rbound[v]) for v in veh), default=0.0) + vm
        self.planes = [(d.geom_xmat[g].reshape(3, 3)[:, 2].copy(), d.geom_xpos[g].copy(), float(m.geom_margin[g]))
                       for g in others if m.geom_type[g] == plane]  # fmt: skip
        self.spheres = [(d.geom_xpos[g].copy(), float(m.geom_rbound[g] + m.geom_margin[g]))
                        for g in others if m.geom_type[g] != plane]  # fmt: skip

    def rows(self, origins: np.ndarray) -> np.ndarray:
        """Indices of the rows (body origins (N, 3) [m, world]) where a contact cannot be ruled out."""
        if self.every_row:
            return np.arange(len(origins))
        near = np.zeros(len(origins), dtype=bool)
        slack = 1e-6  # [m], beyond rounding
        for n, p0, margin in self.planes:
            near |= (origins - p0) @ n < self.R + margin + slack
        for c, r in self.spheres:
            near |= np.linalg.norm(origins - c, axis=1) < self.R + r + slack
        return np.flatnonzero(near)


def _in_subtree(m: mujoco.MjModel, b: int, root: int) -> bool:
    """Whether body ``b`` is ``root`` or below it (the vehicle's own bodies)."""
    while b > 0:
        if b == root:
            return True
        b = int(m.body_parentid[b])
    return False


def _is_fixed(m: mujoco.MjModel, b: int) -> bool:
    """Whether body ``b`` is fixed to the world: no joint and no mocap body on its way up to the world body."""
    while b > 0:
        if m.body_jntnum[b] > 0 or m.body_mocapid[b] >= 0:
            return False
        b = int(m.body_parentid[b])
    return True
