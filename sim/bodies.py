"""PyBullet bodies of the realisation file's primitives: a box, and a multibody of ``Part`` s.

``p`` is a pybullet client (``bullet_client.BulletClient``). A body's origin sits on its supporting
surface; ``make_body`` puts part 0 on the base (with every part's collision shape) and the other
parts on fixed links, so an object of several primitives moves as one.
"""
from __future__ import annotations

from .factors import Part


def box(p, half, pos, color, mass: float = 0.0) -> int:
    """A box of half extents ``half`` at ``pos`` (static when ``mass`` is 0)."""
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=list(color) + [1.0])
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half)
    return p.createMultiBody(mass, col, vis, pos)


def make_body(p, parts: tuple[Part, ...], origin, yaw: float, mass: float) -> int:
    """One multibody: part 0 on the base (with every part's collision), the rest on fixed links."""
    def visual(part: Part, framed: bool) -> int:
        kw = {"rgbaColor": list(part.color) + [1.0]}
        if framed:  # the base's own visual carries the part's offset
            kw.update(visualFramePosition=list(part.offset),
                      visualFrameOrientation=p.getQuaternionFromEuler(part.euler))
        if part.shape == "box":
            return p.createVisualShape(p.GEOM_BOX, halfExtents=part.size, **kw)
        if part.shape == "sphere":
            return p.createVisualShape(p.GEOM_SPHERE, radius=part.size[0], **kw)
        kind = p.GEOM_CYLINDER if part.shape == "cylinder" else p.GEOM_CAPSULE
        return p.createVisualShape(kind, radius=part.size[0], length=part.size[1], **kw)

    types = {"box": p.GEOM_BOX, "sphere": p.GEOM_SPHERE, "cylinder": p.GEOM_CYLINDER, "capsule": p.GEOM_CAPSULE}
    col = p.createCollisionShapeArray(
        [types[q.shape] for q in parts],
        radii=[q.size[0] if q.shape != "box" else 0.0 for q in parts],
        halfExtents=[list(q.size) if q.shape == "box" else [0, 0, 0] for q in parts],
        lengths=[q.size[1] if q.shape in ("cylinder", "capsule") else 0.0 for q in parts],
        collisionFramePositions=[list(q.offset) for q in parts],
        collisionFrameOrientations=[p.getQuaternionFromEuler(q.euler) for q in parts])
    links = parts[1:]
    link_mass = 0.0 if mass == 0 else 1e-3
    height = max(q.top for q in parts)
    body = p.createMultiBody(
        baseMass=mass, baseCollisionShapeIndex=col, baseVisualShapeIndex=visual(parts[0], True),
        basePosition=list(origin), baseOrientation=p.getQuaternionFromEuler([0, 0, yaw]),
        baseInertialFramePosition=[0, 0, height / 2],
        linkMasses=[link_mass] * len(links), linkCollisionShapeIndices=[-1] * len(links),
        linkVisualShapeIndices=[visual(q, False) for q in links],
        linkPositions=[list(q.offset) for q in links],
        linkOrientations=[p.getQuaternionFromEuler(q.euler) for q in links],
        linkInertialFramePositions=[[0, 0, 0]] * len(links),
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * len(links),
        linkParentIndices=[0] * len(links), linkJointTypes=[p.JOINT_FIXED] * len(links),
        linkJointAxis=[[0, 0, 1]] * len(links))
    return body
