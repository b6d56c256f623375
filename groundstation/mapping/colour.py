"""Colour maps as small built-in tables (no matplotlib at run time).

- Height: viridis (perceptually uniform, colour-blind safe), dark purple low -> yellow high.
- Gamma rate: inferno on a log10 scale, black (background) -> pale yellow (hot), so the gamma
  layer never reads as height.

Each map is 33 stops sampled from matplotlib's definition at i / 32, expanded once to a 256-entry
table by linear interpolation in sRGB (within 5 / 255 of matplotlib's own table, which
tests/test_station_mapping.py checks). Values map to the table by t = (x - lo) / (hi - lo),
clipped to [0, 1]; NaN gets the lowest colour.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

VIRIDIS_STOPS = (
    (68, 1, 84), (71, 13, 96), (72, 24, 106), (72, 35, 116), (71, 45, 123), (69, 55, 129), (66, 64, 134),
    (62, 73, 137), (59, 82, 139), (55, 91, 141), (51, 99, 141), (47, 107, 142), (44, 114, 142), (41, 122, 142),
    (38, 130, 142), (35, 137, 142), (33, 145, 140), (31, 152, 139), (31, 160, 136), (34, 167, 133), (40, 174, 128),
    (50, 182, 122), (63, 188, 115), (78, 195, 107), (94, 201, 98), (112, 207, 87), (132, 212, 75), (152, 216, 62),
    (173, 220, 48), (194, 223, 35), (216, 226, 25), (236, 229, 27), (253, 231, 37),
)  # fmt: skip
INFERNO_STOPS = (
    (0, 0, 4), (4, 3, 18), (11, 7, 36), (21, 11, 55), (33, 12, 74), (47, 10, 91), (61, 9, 101),
    (74, 12, 107), (87, 16, 110), (100, 21, 110), (113, 25, 110), (125, 30, 109), (138, 34, 106), (151, 39, 102),
    (163, 44, 97), (176, 49, 91), (188, 55, 84), (199, 62, 76), (210, 70, 68), (219, 80, 59), (228, 90, 49),
    (235, 102, 40), (241, 115, 29), (246, 128, 19), (249, 142, 9), (251, 157, 7), (252, 172, 17), (251, 188, 33),
    (249, 203, 53), (245, 219, 76), (242, 234, 105), (243, 246, 138), (252, 255, 164),
)  # fmt: skip

LUT_SIZE = 256


def _lut(stops: tuple[tuple[int, int, int], ...]) -> np.ndarray:
    s = np.asarray(stops, dtype=np.float64)
    x = np.linspace(0.0, 1.0, len(s))
    t = np.linspace(0.0, 1.0, LUT_SIZE)
    lut = np.column_stack([np.interp(t, x, s[:, c]) for c in range(3)])
    lut = np.rint(lut).astype(np.uint8)
    lut.setflags(write=False)
    return lut


HEIGHT_LUT = _lut(VIRIDIS_STOPS)
GAMMA_LUT = _lut(INFERNO_STOPS)


def _colours(t: np.ndarray, lut: np.ndarray) -> np.ndarray:
    t = np.nan_to_num(np.asarray(t, dtype=np.float64), nan=0.0)
    i = np.rint(np.clip(t, 0.0, 1.0) * (LUT_SIZE - 1)).astype(np.intp)
    return lut[i]


def height_colours(z: np.ndarray, z_min: float, z_max: float) -> np.ndarray:
    """(N, 3) uint8 viridis colours of heights z; z_min -> first stop, z_max -> last."""
    z = np.asarray(z, dtype=np.float64).reshape(-1)
    span = float(z_max) - float(z_min)
    t = (z - z_min) / span if span > 0 else np.zeros_like(z)
    return _colours(t, HEIGHT_LUT)


def log_position(values: np.ndarray, v_min: float, v_max: float) -> np.ndarray:
    """Where values sit on the log10 scale [v_min, v_max], in [0, 1]; values <= 0 -> 0."""
    if not (v_min > 0 and v_max > v_min):
        raise ValueError(f"a log scale needs 0 < v_min < v_max, got {v_min}, {v_max}")
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    lo, hi = math.log10(v_min), math.log10(v_max)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (np.log10(np.where(v > 0, v, v_min)) - lo) / (hi - lo)
    return np.clip(np.nan_to_num(t, nan=0.0), 0.0, 1.0)


def log_colours(values: np.ndarray, v_min: float, v_max: float) -> np.ndarray:
    """(N, 3) uint8 inferno colours of values on a log10 scale; <= v_min (and <= 0) -> lowest."""
    return _colours(log_position(values, v_min, v_max), GAMMA_LUT)


@dataclass(frozen=True, slots=True)
class ColourStop:
    """One legend entry: a value, its colour and a label."""

    value: float
    rgb: tuple[int, int, int]
    label: str

    @property
    def hex(self) -> str:
        return "#{:02x}{:02x}{:02x}".format(*self.rgb)


def _label(v: float) -> str:
    if v >= 1000 or v < 0.1:
        return f"{v:.0e}".replace("e+0", "e").replace("e-0", "e-")
    return f"{v:g}"


def gamma_colour_scale(v_min: float = 1.0, v_max: float = 1.0e4, per_decade: int = 1) -> list[ColourStop]:
    """Legend stops of :func:`log_colours` over [v_min, v_max] (counts/s by default): one stop per
    decade (``per_decade`` for more), plus the two ends, lowest first."""
    if not (v_min > 0 and v_max > v_min):
        raise ValueError(f"a log scale needs 0 < v_min < v_max, got {v_min}, {v_max}")
    if per_decade < 1:
        raise ValueError(f"per_decade must be at least 1, got {per_decade}")
    lo, hi = math.log10(v_min), math.log10(v_max)
    inner = [
        10.0 ** (e / per_decade)
        for e in range(math.ceil(lo * per_decade), math.floor(hi * per_decade) + 1)
    ]
    values = sorted({v_min, v_max, *(v for v in inner if v_min < v < v_max)})
    cols = log_colours(np.asarray(values), v_min, v_max)
    return [ColourStop(v, tuple(int(c) for c in col), _label(v)) for v, col in zip(values, cols)]


# The gamma colour scale shared by the live view and exports (counts/s): a colour means the
# same rate all day and in every file.
GAMMA_SCALE_CPS = (1.0, 1.0e4)
