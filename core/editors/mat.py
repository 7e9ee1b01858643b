"""Find the pink mat (the work surface the objects stand on) in a camera image, by colour alone.

The procedural editor recolours it (background, table height), places distractors at its edge and
the heuristic critic measures changes on it. Pink here means, per pixel (HSV, hue in degrees):

* red is the largest channel and green the smallest (a pink/rose hue, ``PINK_HUE`` 300-357°:
  this excludes purples, whose blue channel leads, and pure reds at 357-360/0°),
* saturation in ``PINK_SAT`` [0.12, 0.80] (greys below, saturated red/magenta objects above),
* value >= ``PINK_MIN_VALUE`` 0.30 (deep shadow is ambiguous).

The surface is the largest connected pink region plus any other pink region at least a quarter of
its size (an arm crossing the mat splits it); ``extent`` is the surface's filled convex hull (the mat
is a rectangle, so its image is convex), so it includes the objects standing on the mat and the
gripper or arm in front of it. A surface under ``MIN_AREA`` (2%) of the image is
"mat not found".
"""
from __future__ import annotations

import threading
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..errors import RoboartError
from ..lazymodule import lazy
from ..masks import erode, opening
from .colors import rgb_to_hsv

ndimage = lazy("scipy.ndimage")  # only the calls that need it import it (core/lazymodule.py)

PINK_HUE = (300.0, 357.0)
PINK_SAT = (0.12, 0.80)
PINK_MIN_VALUE = 0.30
MIN_AREA = 0.02  # fraction of the image


class EditError(RoboartError):
    """An edit that cannot be made on this image (the message says why, in one line)."""


class MatNotFoundError(EditError):
    """The image shows no pink mat, so mat-based edits (background, table height) are impossible."""


@dataclass
class Mat:
    surface: np.ndarray  # (H, W) bool, visible pink pixels
    extent: np.ndarray  # (H, W) bool, surface with holes filled (objects on the mat included)
    bbox: tuple[int, int, int, int]  # x0, y0, x1, y1 of the extent (exclusive ends)
    centroid: tuple[float, float]  # (x, y) of the extent

    @cached_property
    def objects(self) -> np.ndarray:
        """(H, W) bool: things on or over the mat (inside the extent, not pink; the anti-aliased rim
        and specks under 2x2 pixels removed). Made once per mat, read-only."""
        inner = erode(self.extent, border=True)
        return _read_only(opening(inner & ~self.surface))

    @cached_property
    def boundary(self) -> np.ndarray:
        """(H, W) bool: extent pixels next to a non-extent pixel or the image border (read-only)."""
        inner = erode(self.extent)
        return _read_only(self.extent & ~inner)


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def pink_mask(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 -> (H, W) bool of pixels that look like the pink mat (thresholds above)."""
    img = image.astype(np.int16)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    hsv = rgb_to_hsv(image)
    hue, sat, val = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    return ((r >= b) & (b > g) & (hue >= PINK_HUE[0]) & (hue <= PINK_HUE[1])
            & (sat >= PINK_SAT[0]) & (sat <= PINK_SAT[1]) & (val >= PINK_MIN_VALUE))


_RECENT: list[tuple[np.ndarray, str, "Mat | str"]] = []  # the last images' mats (or errors), newest last
_RECENT_LOCK = threading.Lock()
RECENT = 4


def find_mat(image: np.ndarray, camera: str = "image") -> Mat:
    """Locate the mat or raise MatNotFoundError naming the camera and the thresholds.

    The last few images' answers are remembered, compared by content: the editor and the critic of
    a cell look for the mat in the same image (core/stages/fused.py), and a cell's candidates share
    the mat. The Mat returned is shared, so its masks must not be written to."""
    image = np.asarray(image)
    with _RECENT_LOCK:
        for img, cam, found in _RECENT:
            if cam == camera and img.dtype == image.dtype and img.shape == image.shape and np.array_equal(img, image):
                if isinstance(found, str):
                    raise MatNotFoundError(found)
                return found
    try:
        found = _find_mat(image, camera)
    except MatNotFoundError as exc:
        found = str(exc)
    with _RECENT_LOCK:
        _RECENT.append((image.copy(), camera, found))
        del _RECENT[:-RECENT]
    if isinstance(found, str):
        raise MatNotFoundError(found)
    return found


def _find_mat(image: np.ndarray, camera: str) -> Mat:
    pink = pink_mask(image)
    h, w = pink.shape
    labels, count = ndimage.label(pink)
    if count:
        sizes = np.bincount(labels.ravel())[1:]
        keep = np.flatnonzero(sizes >= 0.25 * sizes.max()) + 1
        surface = np.isin(labels, keep)
    else:
        surface = pink
    if surface.sum() < MIN_AREA * h * w:
        raise MatNotFoundError(
            f"mat not found in the {camera} image: pink pixels (hue {PINK_HUE[0]:.0f}-{PINK_HUE[1]:.0f} deg, "
            f"saturation {PINK_SAT[0]}-{PINK_SAT[1]}, value >= {PINK_MIN_VALUE}) cover "
            f"{100 * surface.mean():.1f}% of it, under the {100 * MIN_AREA:.0f}% needed")
    extent = convex_fill(surface) | surface
    ys, xs = np.nonzero(extent)
    bbox = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
    return Mat(_read_only(surface), _read_only(extent), bbox, (float(xs.mean()), float(ys.mean())))


def convex_fill(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool -> the filled convex hull of its pixels. The mat is a rectangle, so its image is
    convex: the hull adds back what stands on it or in front of it (objects, the gripper, an arm)."""
    from PIL import Image, ImageDraw
    from scipy.spatial import ConvexHull, QhullError

    edge = mask & ~erode(mask)  # the hull's points are on it
    ys, xs = np.nonzero(edge)
    h, w = mask.shape
    # pixel corners, so that the hull covers whole pixels
    pts = np.concatenate([np.stack([xs + dx, ys + dy], 1) for dx in (0, 1) for dy in (0, 1)]).astype(np.float64)
    try:
        hull = ConvexHull(pts)
    except (QhullError, ValueError):
        return mask.copy()
    poly = [tuple(pts[i] - 0.5) for i in hull.vertices]
    im = Image.new("1", (w, h), 0)
    ImageDraw.Draw(im).polygon(poly, fill=1)
    return np.asarray(im, dtype=bool)


def object_boxes(mat: Mat, min_pixels: int = 4) -> list[tuple[int, int, int, int]]:
    """Bounding boxes (x0, y0, x1, y1) of the separate things standing on the mat."""
    labels, count = ndimage.label(mat.objects)
    boxes = []
    for sl in ndimage.find_objects(labels):
        if sl is None:
            continue
        ys, xs = sl
        if (ys.stop - ys.start) * (xs.stop - xs.start) >= min_pixels:
            boxes.append((xs.start, ys.start, xs.stop, ys.stop))
    return boxes


KEYPOINT_PATCH = 0.06  # half-size of the target keypoint's patch, as a fraction of min(H, W)


def keypoint_for(instruction, camera: str) -> tuple[float, float] | None:
    """The instruction's (x, y) keypoint if it is in ``camera``'s pixels (or names no camera)."""
    kp = getattr(instruction, "keypoint", None)
    if kp is None and isinstance(instruction, (tuple, list)) and len(instruction) == 2:
        kp = instruction
    if kp is None:
        return None
    cam = getattr(instruction, "camera", None)
    if cam is not None and cam != camera:
        return None
    return float(kp[0]), float(kp[1])


def keypoint_box(shape: tuple[int, ...], keypoint: tuple[float, float], margin: int = 0) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1), clipped to the image: the patch the policy must still see at ``keypoint``."""
    h, w = shape[:2]
    r = max(3, int(round(KEYPOINT_PATCH * min(h, w)))) + margin
    x, y = int(round(keypoint[0])), int(round(keypoint[1]))
    return max(0, x - r), max(0, y - r), min(w, x + r + 1), min(h, y + r + 1)
