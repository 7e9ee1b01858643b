"""Units of a typed prompt and the calibrations that turn them into op parameters.

Every physical amount a prompt can name is converted here, through the calibration the sim cell
realises (``sim/program_realise.py`` measured them on its renders; ``tests/core/test_prompt_corpus.py``
checks that these numbers are the cell's):

* **table height** (cm) <-> ``geometry.zoom`` about the table: the mat's width in the overhead render
  scales by ``TABLE_ZOOM`` (interpolated; outside -25..+20 cm is refused). +2 cm -> zoom 1.027,
  -10 cm -> 0.909. The same table gives a camera moved closer / farther by N cm (a zoom about the
  image centre of the overhead camera, which looks down at the table).
* **camera moves** (cm) <-> ``geometry.shift`` (fractions of the image): moving the overhead camera
  5 cm to the robot's left moved the scene 0.0565 of the image width to the image's left; 5 cm
  away from the robot moved it 0.0478 of the image height up (``CAMERA_CM_PER_IMAGE``).
* **percent** <-> ``relight.intensity``: the cell scales its light's ambient, diffuse and specular
  terms by the intensity, so "50%" is 0.5, "30% darker" 0.7 and "20% brighter" 1.2.

Sign conventions, stated once: **left / right in a prompt are the robot's** (the cell's +y is its
left). The overhead camera faces the robot, so the robot's left is the overhead image's **right**;
ops keep image sides (``placement = "right"``, ``region = "right"``) and the parser converts (and
says so in a notice). A camera moved to the robot's left sees the scene shift to the image's left
(``shift`` dx < 0). A table moved to the robot's left shifts to the image's right (dx > 0).
"""
from __future__ import annotations

import numpy as np

# (table height offset in cm, zoom of the mat's width in the overhead render): sim/program_realise.py's
# ZOOM_CALIBRATION (288 px renders of seeds 200000 and 200001), in centimetres.
TABLE_ZOOM = (
    (-25.0, 0.7943), (-22.5, 0.8171), (-20.0, 0.8286), (-17.5, 0.8514), (-15.0, 0.8743), (-12.5, 0.8857),
    (-10.0, 0.9086), (-7.5, 0.9314), (-5.0, 0.9543), (-2.5, 0.9771), (0.0, 1.0), (2.5, 1.0343),
    (5.0, 1.0571), (7.5, 1.08), (10.0, 1.1143), (12.5, 1.1486), (15.0, 1.1829), (17.5, 1.2171),
    (20.0, 1.2629))
# cm of overhead-camera motion per image width (robot's left/right) and per image height (toward /
# away from the robot): sim/program_realise.py's SHIFT_METRES_PER_IMAGE in cm.
CAMERA_CM_PER_IMAGE = (5.0 / 0.0565, 5.0 / 0.0478)

CM_PER_UNIT = {"cm": 1.0, "mm": 0.1, "m": 100.0, "in": 2.54}


class UnitError(ValueError):
    """An amount outside what the cell's calibration covers (the message names it and the range)."""


def table_zoom(cm: float) -> float:
    """The zoom about the table that a table raised by ``cm`` (lowered when negative) shows."""
    offs, zooms = zip(*TABLE_ZOOM)
    if not offs[0] <= cm <= offs[-1]:
        raise UnitError(f"a table height change of {cm:g} cm is outside the cell's calibration "
                        f"({offs[0]:g} to +{offs[-1]:g} cm)")
    return round(float(np.interp(cm, offs, zooms)), 4)


def zoom_table_cm(zoom: float) -> float:
    """The inverse: the table height change (cm) a zoom about the table stands for."""
    offs, zooms = zip(*TABLE_ZOOM)
    return round(float(np.interp(zoom, zooms, offs)), 2)


def camera_shift(left_cm: float = 0.0, away_cm: float = 0.0) -> tuple[float, float]:
    """(dx, dy) image shift of the scene when the overhead camera moves ``left_cm`` to the robot's
    left and ``away_cm`` away from the robot (module docstring's signs)."""
    dx = -left_cm / CAMERA_CM_PER_IMAGE[0]
    dy = -away_cm / CAMERA_CM_PER_IMAGE[1]
    for v, what in ((dx, "left/right"), (dy, "toward/away")):
        if abs(v) > 0.4:
            raise UnitError(f"a camera move of {abs(v) * CAMERA_CM_PER_IMAGE[0 if what == 'left/right' else 1]:.3g} "
                            f"cm {what} shifts the image by more than 0.4 of its size (the largest shift an edit makes)")
    return (round(dx, 4) + 0.0, round(dy, 4) + 0.0)  # + 0.0: no negative zero


def percent_intensity(pct: float, direction: int) -> float:
    """``direction`` 0: "at 30%" -> 0.3; -1: "30% darker" -> 0.7; +1: "30% brighter" -> 1.3."""
    v = pct / 100.0 if direction == 0 else 1.0 + direction * pct / 100.0
    if not 0.05 <= v <= 4.0:
        raise UnitError(f"a light intensity of {v:g}x ({pct:g}%) is outside 0.05x to 4x")
    return round(v, 4)


__all__ = ["TABLE_ZOOM", "CAMERA_CM_PER_IMAGE", "CM_PER_UNIT", "UnitError", "table_zoom", "zoom_table_cm",
           "camera_shift", "percent_intensity"]
