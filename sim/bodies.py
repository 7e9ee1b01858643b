"""PyBullet bodies of the realisation file's primitives: a box, and a multibody of ``Part`` s.

``p`` is a pybullet client (``bullet_client.BulletClient``). A body's origin sits on its supporting
surface; ``make_body`` puts part 0 on the base (with every part's collision shape) and the other
parts on fixed links, so an object of several primitives moves as one.

Textured surfaces (``Surface`` with a pattern): TinyRenderer maps a texture onto a ``GEOM_BOX``
visual as a 4 x 4 grid of cells, one cell per face, each stretched over its whole face whatever the
box's size (measured: the top face, +z, samples cell (row 3, column 3), the bottom-right quarter of
the image, columns running along +x and rows along +y). ``surface_texture`` paints the pattern into
that cell texel by texel from the texel's position on the top face, so ``scale`` is the pattern's
period in metres there; the other cells (the sides) get the surface's ``color``. The image is written
once per process as a PNG into a temporary directory (deterministic content) and loaded per episode
(``resetSimulation`` drops textures).
"""
from __future__ import annotations

import atexit
import hashlib
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np

from .realisation import Part, Surface

TOP_CELL = 3  # the top face's cell (row and column) in the 4 x 4 grid of a GEOM_BOX texture
TEXELS_PER_PERIOD = 16
MAX_CELL_TEXELS = 256
_texture_dir: Path | None = None


def box(p, half, pos, color, mass: float = 0.0) -> int:
    """A box of half extents ``half`` at ``pos`` (static when ``mass`` is 0)."""
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=list(color) + [1.0])
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half)
    return p.createMultiBody(mass, col, vis, pos)


def textured_box(p, half, pos, surface: Surface) -> int:
    """A static box whose top face shows ``surface`` (a solid surface: exactly ``box``)."""
    if not surface.textured:
        return box(p, half, pos, surface.color)
    body = box(p, half, pos, (1.0, 1.0, 1.0))
    tex = p.loadTexture(str(surface_texture(surface, half)))
    p.changeVisualShape(body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1])
    return body


def pattern_weight(pattern: str, x: np.ndarray, y: np.ndarray, scale: float) -> np.ndarray:
    """Blend weight in [0, 1] of the second colour at surface points (x, y), metres from the centre."""
    half = scale / 2
    if pattern == "checker":
        return ((np.floor(x / half) + np.floor(y / half)) % 2).astype(np.float64)
    if pattern == "stripes":  # bands running along x, alternating along y
        return (np.floor(y / half) % 2).astype(np.float64)
    if pattern == "noise":  # smooth value noise on a lattice of spacing ``scale`` (a fixed lattice: deterministic)
        gx, gy = x / scale, y / scale
        x0, y0 = np.floor(gx), np.floor(gy)
        ox, oy = int(x0.min()), int(y0.min())
        lattice = np.random.default_rng(20240613).random((int(y0.max()) - oy + 2, int(x0.max()) - ox + 2))
        fx, fy = gx - x0, gy - y0
        fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)  # smoothstep
        i, j = (y0 - oy).astype(int), (x0 - ox).astype(int)
        top = lattice[i, j] * (1 - fx) + lattice[i, j + 1] * fx
        bottom = lattice[i + 1, j] * (1 - fx) + lattice[i + 1, j + 1] * fx
        v = top * (1 - fy) + bottom * fy
        return np.clip((v - 0.5) * 1.6 + 0.5, 0.0, 1.0)  # more contrast: larger patches of either colour
    raise ValueError(f"unknown pattern {pattern!r}")


def texture_image(surface: Surface, half) -> np.ndarray:
    """uint8 (4 Cy, 4 Cx, 3) texture for a box of half extents ``half`` (see the module docstring)."""
    cells = [int(min(MAX_CELL_TEXELS, max(16, math.ceil(TEXELS_PER_PERIOD * 2 * h / surface.scale))))
             for h in half[:2]]
    cx, cy = cells
    img = np.empty((4 * cy, 4 * cx, 3), dtype=np.float64)
    img[:] = surface.color
    x = (-1 + (np.arange(cx) + 0.5) * 2 / cx) * half[0]  # texel centres on the top face
    y = (-1 + (np.arange(cy) + 0.5) * 2 / cy) * half[1]
    w = pattern_weight(surface.pattern, *np.meshgrid(x, y), surface.scale)[..., None]
    c0, c1 = (np.asarray(c) for c in surface.colors)  # type: ignore[misc]
    img[TOP_CELL * cy:, TOP_CELL * cx:] = c0 * (1 - w) + c1 * w
    return np.rint(img * 255).astype(np.uint8)


def surface_texture(surface: Surface, half) -> Path:
    """Path of the texture PNG of ``surface`` on a box of half extents ``half`` (made once per process)."""
    from roboart.core.png import encode_png

    global _texture_dir
    if _texture_dir is None:
        _texture_dir = Path(tempfile.mkdtemp(prefix="roboart-sim-textures-"))
        atexit.register(shutil.rmtree, _texture_dir, True)
    key = hashlib.sha256(repr((surface, [round(float(h), 9) for h in half])).encode()).hexdigest()[:20]
    path = _texture_dir / f"{key}.png"
    if not path.exists():
        tmp = path.with_suffix(".tmp")
        tmp.write_bytes(encode_png(texture_image(surface, half)))
        tmp.replace(path)
    return path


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
