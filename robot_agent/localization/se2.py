"""Planar poses p = (x, y, theta): ``compose(a, b)`` is a then b in a's frame (a ∘ b)."""

from __future__ import annotations

import math

import numpy as np


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], math.remainder(a[2] + b[2], math.tau)])


def inverse(a: np.ndarray) -> np.ndarray:
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2]])


def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """b seen from a: a^-1 ∘ b."""
    return compose(inverse(a), b)


def rotation(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def to_matrix(p: np.ndarray) -> np.ndarray:
    """The 4x4 homogeneous transform of p (z = 0, rotation about z), as Open3D takes it."""
    t = np.eye(4)
    t[:2, :2] = rotation(p[2])
    t[:2, 3] = p[:2]
    return t


def from_matrix(t: np.ndarray) -> np.ndarray:
    """The planar part of a 4x4 transform (its yaw and x, y)."""
    return np.array([t[0, 3], t[1, 3], math.atan2(t[1, 0], t[0, 0])])
