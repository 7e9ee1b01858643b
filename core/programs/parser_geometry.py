"""The geometry head of a clause: raise, lower, closer, farther, move, shift, zoom, rotate, height
-> one ``geometry`` op (a table height, a camera move, a zoom or a rotation).

Defaults (no number given): raise / closer: zoom 1.15 (the paper's table height edit), lower /
farther 0.87; a camera moved 5 cm; a rotation 8 degrees. Lengths go through the cell's calibrations
in ``core/programs/units.py``; left / right are the robot's.
"""
from __future__ import annotations

from .base import Op
from .geometry import Geometry
from .parser_clause import SIDE, Clause, amount_of, cameras_of, quantities_of, surfaces_of
from .units import CM_PER_UNIT, TABLE_ZOOM, UnitError, camera_shift, table_zoom, zoom_table_cm

DEFAULT_ZOOM_IN, DEFAULT_ZOOM_OUT = 1.15, 0.87
DEFAULT_MOVE_CM = 5.0
DEFAULT_ROTATE = 8.0
GEO_KINDS = ("RAISE", "LOWER", "CLOSER", "FARTHER", "MOVE", "ROTATE", "ZOOM", "HEIGHT")


def read_geometry(c: Clause) -> Op:
    words = {k: c.of(k) for k in GEO_KINDS + ("DIR", "SPIN", "IN")}
    for k in GEO_KINDS + ("SPIN",):
        c.use(*words[k])
    amount = amount_of(c)
    tables = [i for i in surfaces_of(c) if c.phrases[i].fields["SURFACE"][0] in ("table", "mat")]
    cams = cameras_of(c)
    camera_named = bool(c.of("camera_np"))
    dirs = [(i, c.phrases[i].fields["value"]) for i in words["DIR"]]
    subject = "table" if tables and (not camera_named or min(tables) < min(c.of("camera_np"))) else \
        "camera" if camera_named else "none"
    for i in c.of("camera_np"):
        c.use(i)
    for i in tables:
        if i not in c.used and not c.phrases[i].fields.get("colours") and not c.phrases[i].fields.get("PATTERN"):
            c.use(i)
    for i in c.of("TARGET", "PLACE"):
        if c.phrases[i].fields["value"] in ("to", "by", "from", "on", "at", "toward", "towards", "over", "above"):
            c.use(i)
    sign = 0
    if words["RAISE"] or words["CLOSER"] or any(v == "up" for _, v in dirs) or \
            (words["ZOOM"] and (words["IN"] or any(v == "in" for _, v in dirs))):
        sign = 1
    if words["LOWER"] or words["FARTHER"] or any(v == "down" for _, v in dirs) or \
            (words["ZOOM"] and any(v == "out" for _, v in dirs)):
        sign = -1 if sign == 0 else 2
    if sign == 2:
        raise c.refuse([c.phrases[i].text for k in ("RAISE", "CLOSER", "LOWER", "FARTHER") for i in words[k]],
                       "both nearer and farther")
    if subject == "camera" and (words["RAISE"] or words["LOWER"] or any(v in ("up", "down") for _, v in dirs)):
        sign = -sign  # a camera raised is farther from the table
    for i in words["IN"]:
        c.use(i)
    quantities = quantities_of(c)
    side = [(i, v) for i, v in dirs if v in ("left", "right", "toward", "away")]
    for i, v in dirs:
        if v in ("up", "down", "in", "out"):
            c.use(i)
    zoom, shift, rotate, center = 1.0, (0.0, 0.0), 0.0, "table"
    cameras: tuple[str, ...] = cams
    about_image = subject == "camera" or (subject == "none" and bool(words["ZOOM"]))
    if about_image:
        center = "image"
    if words["ROTATE"]:
        rotate = DEFAULT_ROTATE * amount
        for i, v, unit in quantities:
            if unit == "deg":
                rotate = v
                c.use(i)
        for i in words["SPIN"]:
            rotate *= c.phrases[i].fields["value"]
        if not cameras:
            cameras = ("overhead",)
            c.notes.append("camera: the overhead camera (the wrist camera moves with the arm)")
        return Geometry(rotate=round(rotate, 3), center="image", cameras=cameras)
    if side:
        if len(side) > 1:
            raise c.refuse([c.phrases[i].text for i, _ in side[1:]], "one direction per move")
        i, v = side[0]
        c.use(i)
        cm = DEFAULT_MOVE_CM * amount
        for j, q, unit in quantities:
            if unit in CM_PER_UNIT:
                cm = q * CM_PER_UNIT[unit]
                c.use(j)
            else:
                raise c.refuse([c.phrases[j].text], "a move is a distance ('5 cm')")
        left = {"left": cm, "right": -cm}.get(v, 0.0)
        away = {"away": cm, "toward": -cm}.get(v, 0.0)
        try:
            dx, dy = camera_shift(left, away)
        except UnitError as exc:
            raise c.refuse([c.phrases[i].text], str(exc)) from None
        if subject == "table":  # the table moved: the scene moves the other way from a camera move
            dx, dy = -dx + 0.0, -dy + 0.0
        if v in SIDE:
            c.notes.append(f"{v}: the robot's {v}, the overhead image's {SIDE[v]}")
        if not cameras:
            cameras = ("overhead",)
            c.notes.append("shift: seen by the overhead camera (the wrist camera moves with the arm)")
        return Geometry(shift=(dx, dy), center="image", cameras=cameras)
    if sign == 0 and words["MOVE"] and not words["HEIGHT"]:
        raise c.refuse([c.phrases[i].text for i in words["MOVE"]], "say where to: left, right, toward or away "
                       "from the robot, closer or farther, up or down ('move the camera 5 cm to the left')")
    if sign == 0 and words["HEIGHT"] and not quantities:
        raise c.refuse([c.phrases[i].text for i in words["HEIGHT"]], "say higher or lower ('raise the table by 3 cm')")
    if sign == 0 and not quantities and words["ZOOM"]:
        sign = 1
    zoom = None
    for i, v, unit in quantities:
        p = c.phrases[i]
        try:
            if unit in CM_PER_UNIT:
                cm = v * CM_PER_UNIT[unit] * (sign or 1)
                zoom = table_zoom(cm)
                c.notes.append(f"{p.text}: {'the camera ' + ('closer' if cm > 0 else 'farther') if about_image else 'the table ' + ('raised' if cm > 0 else 'lowered')} "
                               f"{abs(cm):g} cm = zoom {zoom:g} (the cell's calibration)")
            elif unit == "x" or (unit == "" and 0.5 <= v <= 3.0 and words["ZOOM"]):
                zoom = v if sign >= 0 or v < 1 else 1.0 / v
            elif unit == "%":
                zoom = 1.0 + (sign or 1) * v / 100.0
            else:
                raise c.refuse([p.text], "a table height or camera distance is a length ('3 cm'), a zoom a factor "
                               "('1.2x') or a percentage ('10%')")
        except UnitError as exc:
            raise c.refuse([p.text], str(exc)) from None
        c.use(i)
    if zoom is None:
        base = DEFAULT_ZOOM_IN if sign >= 0 else DEFAULT_ZOOM_OUT
        zoom = round(base ** amount, 3)
        if not about_image:
            cm = zoom_table_cm(zoom)
            beyond = not TABLE_ZOOM[0][1] <= zoom <= TABLE_ZOOM[-1][1]
            c.notes.append(f"zoom {zoom:g} = the table {'raised' if zoom > 1 else 'lowered'} "
                           + (f"beyond the cell's calibrated {cm:+g} cm" if beyond else f"{abs(cm):g} cm in the cell"))
    elif amount != 1.0:
        raise c.refuse([p.text for p in c.phrases if p.kind == "amount"], "an amount and a number at once")
    if subject == "camera" and not cameras:
        cameras = ("overhead",)
        c.notes.append("camera: the overhead camera (the wrist camera moves with the arm)")
    if round(zoom, 4) == 1.0:
        raise c.refuse([c.text], "changes nothing")
    return Geometry(zoom=round(zoom, 4), center=center, cameras=cameras)
