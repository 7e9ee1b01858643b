"""The program space of a search (``roboart search --space FILE``, search.json's ``space``).

Every step, factor and range is bounded so that a space cannot make a search hang or allocate
without end: a multiplicative step (``intensity_factor``...) moves at least ``MIN_FACTOR_STEP``
away from 1 and an additive grid has at most ``MAX_GRID`` points (checked in
``core/search/space.py`` with the ranges they step in). Defaults live with ``ProgramSpace``.
"""
from ._base import UNSET, IntRange, Lst, Name, Opt, Range, Table, Vec

MAX_GRID = 10_000  # points of one parameter grid (range / step)
MIN_FACTOR_STEP = 1.01  # x or / a factor moves at least 1% (1.0000000000000002 would loop ~10^16 times)
MAX_NAMES = 256

Factor = Range(0.01, 100.0)
Names = Lst(Name, 1, MAX_NAMES)


class SpaceFile(Table):
    hue_step: Opt(Range(0.1, 180.0)) = UNSET
    value_step: Opt(Range(0.001, 1.0)) = UNSET
    intensity_factor: Opt(Factor) = UNSET
    intensity_range: Opt(Vec(Range(0.01, 100.0), 2)) = UNSET
    temperature_step: Opt(Range(1.0, 40_000.0)) = UNSET
    temperature_range: Opt(Vec(Range(1000.0, 40_000.0), 2)) = UNSET
    surfaces: Opt(Names) = UNSET
    patterns: Opt(Names) = UNSET
    scale_factor: Opt(Factor) = UNSET
    scale_range: Opt(Vec(Range(0.001, 10.0), 2)) = UNSET
    objects: Opt(Names) = UNSET
    placements: Opt(Names) = UNSET
    count_range: Opt(Vec(IntRange(1, 8), 2)) = UNSET  # as add_object's own count
    people_range: Opt(Vec(IntRange(1, 8), 2)) = UNSET
    person_placements: Opt(Names) = UNSET
    zoom_step: Opt(Range(0.001, 1.0)) = UNSET
    zoom_range: Opt(Vec(Range(0.1, 10.0), 2)) = UNSET
    shift_step: Opt(Range(0.001, 1.0)) = UNSET
    shift_limit: Opt(Range(0.0, 1.0)) = UNSET
    blur_step: Opt(Range(0.001, 20.0)) = UNSET
    blur_range: Opt(Vec(Range(0.0, 20.0), 2)) = UNSET
    noise_step: Opt(Range(0.01, 255.0)) = UNSET
    noise_range: Opt(Vec(Range(0.0, 255.0), 2)) = UNSET
    exposure_factor: Opt(Factor) = UNSET
    exposure_range: Opt(Vec(Range(0.01, 100.0), 2)) = UNSET
    occlusion_step: Opt(Range(0.001, 1.0)) = UNSET
    occlusion_range: Opt(Vec(Range(0.0, 1.0), 2)) = UNSET
    palette: Opt(Names) = UNSET
    max_ops: Opt(IntRange(1, 6)) = UNSET
    random_max_ops: Opt(IntRange(1, 6)) = UNSET
    kinds: Opt(Lst(Name, 1, 6)) = UNSET


__all__ = ["SpaceFile", "MAX_GRID", "MIN_FACTOR_STEP"]
