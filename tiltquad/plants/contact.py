"""Contact gating of the MuJoCo plant: where a collision geom of the vehicle can touch the
floor, so that MuJoCo's collision detection runs only in the physics steps that may need it.

Every collision geom of the vehicle stays inside a sphere about the core body's origin whatever
the joint angles (`vehicle_radius`); the floor is a set of static planes (`floor_planes`); the
compiled test of one physics step is `tiltquad.plants.kernels.contact_needed`. Gating is
exact: a step in which a contact is geometrically possible always runs the collision detection,
so the trajectory is the one of a model with contacts always on (docs/model.md). Models where
the test cannot be made exactly (explicit contact pairs, flexes, moving colliders other than the
vehicle, anything but planes to collide with, vehicle geoms of different bodies that may collide
with each other and are not excluded) are not gated.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

#: Slack of the contact gating on top of the bounding radius and the margins, m: covers the
#: second-order motion h^2 |a| of a physics step up to |a| = 2e4 m/s^2 (the step's measured
#: acceleration is added too).
CONTACT_SLACK = 0.02


def vehicle_radius(m: mujoco.MjModel, core: int, geoms: np.ndarray) -> float:
    """A radius about the core body's origin that contains every point of ``geoms`` (the
    vehicle's) at every joint configuration: per geom |geom_pos| + geom_rbound, plus per body
    up the chain |body_pos| and 2 |jnt_pos| per hinge or ball joint (a rotation about an
    anchor a moves a point by at most 2 |a| farther out). inf with a slide or free joint below
    the core or a plane among ``geoms``."""
    rotations = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_BALL))
    radius = 0.0
    for g in geoms:
        if int(m.geom_type[g]) == int(mujoco.mjtGeom.mjGEOM_PLANE):
            return math.inf
        r = float(np.linalg.norm(m.geom_pos[g]) + m.geom_rbound[g])
        b = int(m.geom_bodyid[g])
        while b != core:
            for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]):
                if int(m.jnt_type[j]) not in rotations:
                    return math.inf
                r += 2.0 * float(np.linalg.norm(m.jnt_pos[j]))
            r += float(np.linalg.norm(m.body_pos[b]))
            b = int(m.body_parentid[b])
        radius = max(radius, r)
    return radius


def floor_planes(m: mujoco.MjModel, core: int) -> tuple[list[np.ndarray], float] | None:
    """What the contact gating needs: the static planes the vehicle's geoms can collide with,
    each as (unit normal, offset n . p), world frame, and the clearance (bounding radius of
    the vehicle's collision geoms + the largest margin + `CONTACT_SLACK`), m. None when
    contacts cannot be gated: explicit contact pairs, flexes, vehicle geoms of different
    bodies that may collide with each other, another moving body that collides, or anything
    but a static plane that the vehicle may collide with."""
    if m.npair or m.nflex:
        return None
    contype, conaffinity = m.geom_contype, m.geom_conaffinity
    mine = m.body_rootid[m.geom_bodyid] == core
    colliding = (contype != 0) | (conaffinity != 0)
    vehicle = np.flatnonzero(mine & colliding)
    others = np.flatnonzero(~mine & colliding)

    def compatible(a: int, b: int) -> bool:
        return bool((contype[a] & conaffinity[b]) or (contype[b] & conaffinity[a]))

    excluded = {int(x) for x in np.asarray(m.exclude_signature).ravel()}
    filter_parent = not m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_FILTERPARENT

    def never_collide(b1: int, b2: int) -> bool:
        """Bodies b1, b2 whose geoms MuJoCo never tests against each other: an explicit
        exclude, or a parent and its child (with parent filtering on)."""
        lo, hi = min(b1, b2), max(b1, b2)
        if (lo << 16) + hi in excluded or (hi << 16) + lo in excluded:
            return True
        parent = m.body_parentid
        return filter_parent and (parent[b1] == b2 or parent[b2] == b1)

    for i, a in enumerate(vehicle):
        for b in vehicle[i + 1 :]:
            ba, bb = int(m.geom_bodyid[a]), int(m.geom_bodyid[b])
            if ba != bb and compatible(a, b) and not never_collide(ba, bb):
                return None
    data = mujoco.MjData(m)
    mujoco.mj_kinematics(m, data)
    planes, margin = [], float(m.geom_margin[vehicle].max(initial=0.0))
    for g in others:
        body = m.geom_bodyid[g]
        if m.body_weldid[body] != 0 or m.body_mocapid[body] >= 0:
            return None  # something else moves and collides: its contacts are not ours to gate
        if not any(compatible(g, v) for v in vehicle):
            continue
        if int(m.geom_type[g]) != int(mujoco.mjtGeom.mjGEOM_PLANE):
            return None
        normal = data.geom_xmat[g].reshape(3, 3)[:, 2].copy()
        planes.append(np.append(normal, normal @ data.geom_xpos[g]))
        margin = max(margin, float(m.geom_margin[g]))
    if m.opt.enableflags & mujoco.mjtEnableBit.mjENBL_OVERRIDE:
        margin = max(margin, float(m.opt.o_margin))
    radius = vehicle_radius(m, core, vehicle)
    if not math.isfinite(radius):
        return None
    return planes, radius + margin + CONTACT_SLACK
