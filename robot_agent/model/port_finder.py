"""Finding a round access port in one front-LiDAR scan (paper: port entry). Pure numpy, no I/O.

Frames and units: odom (F_I) and the base frame F_b as in SPEC 1, metres and radians. A scan is
one sensor_msgs/LaserScan of the horizontal front LiDAR (beam i at angle_min + i * angle_increment
about the sensor's +z, ranges REP 117), placed in odom by the sensor's pose in F_b and the base's
pose in odom (:meth:`PlanarScan.from_laser`). A port axis is a point on the wall's face and a unit
direction in odom; its frame has ``a`` along the axis (0 at the face, positive into the wall) and
``l`` across it (positive to the axis' left).

What a port looks like in a horizontal scan at height h: the wall in front is a line of returns;
a round port of diameter D with its bottom at the floor, cut at h, is a channel of width
``c = 2 sqrt(R^2 - (h - R)^2)`` (the chord, R = D / 2) through the wall along the port axis: a gap
of width c in the wall line, and behind it the channel's two sides at +-c/2 of the axis.

The finder (:func:`find_port`):

1. wall: of the lines facing the robot (normal within ``WALL_FACING`` of its heading), the one with
   the most returns, by a vote over normal directions and offsets (coarse, then fine), then
   weighted total least squares on its inliers (within ``band`` = 3 sigma of the range noise),
   reweighted by each return's residual over its own noise across the line (Tukey), and fitted
   again without the returns at the port (the channel's sides start within ``band`` of the face);
2. gap: the beams in order, each marked wall (an inlier), open (behind the line, or in a run of no
   returns) or blocked (in front of it); a run of open beams between wall beams is a gap, its edges
   half way between the last wall beam and the first open one, moved out by what a side seen at a
   slant hides (the side's returns within ``band`` behind the line count as wall); the gap nearest
   the robot's heading whose width is near c is the port;
3. sides: the returns behind the line near each edge lie on the channel's sides, and their mean
   offset along the wall places each side to a fraction of a millimetre: with both sides the centre
   is half way between them, with one it is that side -+ c/2, with none the gap's middle;
4. the axis: the centre on the wall's face, along the wall's normal away from the robot.

:func:`observe_tunnel` reads the channel from inside or at its mouth: where its sides are (the
axis' offset from them) and how far along the axis they are seen to run (the far face).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_agent.description import RobotDescription
from robot_agent.model.frames import base_in_odom, beam_angles

# The access port the paper's robot enters (its diameter, m): 150 mm, round, at the floor.
PORT_DIAMETER_M = 0.150
# A wall counts as "in front" when its normal is within this of the robot's heading (rad).
WALL_FACING = math.radians(45.0)
# Directions tried for the wall's normal in the vote: coarse, then fine about the best (rad apart).
VOTE_COARSE = math.radians(2.0)
VOTE_STEP = math.radians(0.25)
# Fewest returns on the wall line, and on each side of the gap within WALL_SUPPORT_M of its edge.
MIN_WALL_POINTS = 20
MIN_EDGE_POINTS = 3
WALL_SUPPORT_M = 0.3
# A gap is the port when its width is within this fraction of the chord.
WIDTH_TOLERANCE = 0.35
# Fewest returns that make a side of the channel, and how near the gap's edge they must lie (m).
MIN_SIDE_POINTS = 3
SIDE_WINDOW_M = 0.015
# Returns this far behind the wall line (m) can be the channel's sides (the wall's thickness, at most).
SIDE_DEPTH_M = 1.0
# The wall line's fit: rounds of reweighting, Tukey's constant, and how flat a wall is taken to be (m).
IRLS_ROUNDS = 6
TUKEY_C = 4.685
FLATNESS_M = 0.002
# The channel is measured only where each of its sides is seen along at least this much of it (m).
MIN_TUNNEL_SPAN_M = 0.15
# A beam meeting the wall line at less than this cosine of incidence is not used for the gap.
MIN_INCIDENCE_COS = 0.05


@dataclass(frozen=True, slots=True)
class PortSpec:
    """What the finder looks for and with what: the port's diameter and the LiDAR's range noise."""

    diameter: float
    noise_m: float  # 1 sigma range noise of the front LiDAR

    @classmethod
    def from_description(cls, desc: RobotDescription, diameter: float = PORT_DIAMETER_M) -> PortSpec:
        return cls(diameter, desc.sensors.lidar_front.noise_m)

    @property
    def band(self) -> float:
        """Returns within this of a line (m) lie on it: three sigma of the range noise, at least 1 cm."""
        return max(3.0 * self.noise_m, 0.01)

    def chord(self, height: float) -> float:
        """Width (m) of the round port, its bottom at the floor, cut by a horizontal plane at ``height``."""
        r = self.diameter / 2
        return 2.0 * math.sqrt(max(r * r - (height - r) ** 2, 0.0))


@dataclass(frozen=True, slots=True)
class PlanarScan:
    """One horizontal scan in odom: beams from ``origin`` along ``directions`` (unit, (N, 2))."""

    origin: np.ndarray  # (2,) m
    directions: np.ndarray  # (N, 2)
    ranges: np.ndarray  # (N,) m, REP 117 (+inf: no return; -inf: too close)
    height: float  # scan plane above the floor, m
    heading: float  # the robot's heading in odom (rad): "in front" is along it

    @classmethod
    def from_laser(
        cls, desc: RobotDescription, ranges: np.ndarray, angle_min: float, angle_increment: float,
        sensor_in_base: np.ndarray, base_pose: tuple[float, float, float],
    ) -> PlanarScan:
        """A LaserScan of a level sensor at ``sensor_in_base`` (4x4) on a base at (x, y, theta) in odom."""
        r = np.asarray(ranges, dtype=float)
        t = base_in_odom(desc, *base_pose) @ np.asarray(sensor_in_base, dtype=float)
        a = beam_angles(len(r), angle_min, angle_increment)
        local = np.column_stack([np.cos(a), np.sin(a)])
        d = local @ t[:2, :2].T
        return cls(t[:2, 3].copy(), d, r, float(t[2, 3]), float(base_pose[2]))

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """(points (M, 2) in odom, beam index (M,)) of the finite returns."""
        ok = np.isfinite(self.ranges)
        idx = np.flatnonzero(ok)
        return self.origin + self.directions[idx] * self.ranges[idx, None], idx


@dataclass(frozen=True, slots=True)
class PortAxis:
    """The port's axis in odom: ``point`` on the wall's face, ``direction`` into the wall (unit)."""

    point: np.ndarray  # (2,)
    direction: np.ndarray  # (2,)

    @property
    def yaw(self) -> float:
        return math.atan2(float(self.direction[1]), float(self.direction[0]))

    @property
    def left(self) -> np.ndarray:
        return np.array([-self.direction[1], self.direction[0]])

    def frame(self, xy: np.ndarray) -> np.ndarray:
        """Odom points (..., 2) as (a, l): along the axis from the face, and to its left (m)."""
        rel = np.asarray(xy, dtype=float) - self.point
        return np.stack([rel @ self.direction, rel @ self.left], axis=-1)

    def at(self, a: float, lateral: float = 0.0) -> np.ndarray:
        """The odom point at (a, l) in the axis frame."""
        return self.point + a * self.direction + lateral * self.left

    def shifted(self, lateral: float, turn: float = 0.0) -> PortAxis:
        """This axis moved ``lateral`` to its left and turned ``turn`` (rad) about its point."""
        c, s = math.cos(turn), math.sin(turn)
        d = np.array([c * self.direction[0] - s * self.direction[1], s * self.direction[0] + c * self.direction[1]])
        return PortAxis(self.point + lateral * self.left, d / np.linalg.norm(d))


@dataclass(frozen=True, slots=True)
class PortFinding:
    """What one scan says: the axis (None if no port was found, ``reason`` says why)."""

    axis: PortAxis | None
    confidence: float  # 0..1
    reason: str  # "" when found
    width: float = 0.0  # the port's width as measured at the scan height (m)
    chord: float = 0.0  # the width expected there (m)
    sides: int = 0  # channel sides seen (0, 1, 2)
    lateral_sigma: float = math.inf  # 1 sigma of the centre across the axis (m)
    wall_points: int = 0

    @property
    def found(self) -> bool:
        return self.axis is not None


def _not_found(reason: str, chord: float = 0.0, wall_points: int = 0) -> PortFinding:
    return PortFinding(None, 0.0, reason, chord=chord, wall_points=wall_points)


def _unit(angle: float) -> np.ndarray:
    return np.array([math.cos(angle), math.sin(angle)])


def _vote(scan: PlanarScan, pts: np.ndarray, angles: np.ndarray, band: float) -> tuple[int, float, float]:
    """The most-voted line among normals at ``angles``: (votes, normal's angle, offset ahead of the sensor)."""
    normals = np.column_stack([np.cos(angles), np.sin(angles)])
    bins = np.floor(((pts - scan.origin) @ normals.T) / band).astype(np.int64)  # (M, A), ahead along each
    ahead = bins >= 0
    if not ahead.any():
        return 0, 0.0, 0.0
    n_bins = int(bins.max()) + 2
    cells = (np.arange(len(angles)) * n_bins + bins)[ahead]
    votes = np.bincount(cells, minlength=len(angles) * n_bins).reshape(len(angles), n_bins)
    pair = votes[:, :-1] + votes[:, 1:]  # a line may straddle two bins
    j, k = np.unravel_index(int(np.argmax(pair)), pair.shape)
    return int(pair[j, k]), float(angles[j]), (k + 1.0) * band


def _wall_line(scan: PlanarScan, pts: np.ndarray, spec: PortSpec) -> tuple[np.ndarray, float, np.ndarray] | None:
    """(normal n pointing away from the sensor, offset rho with n . p = rho on the line, inlier mask)."""
    band = spec.band
    if len(pts) < MIN_WALL_POINTS:
        return None
    coarse = scan.heading + np.arange(-WALL_FACING, WALL_FACING + 1e-9, VOTE_COARSE)
    _, angle, _ = _vote(scan, pts, coarse, band)
    fine = angle + np.arange(-VOTE_COARSE, VOTE_COARSE + 1e-9, VOTE_STEP)
    count, angle, ahead = _vote(scan, pts, fine, band)
    if count < MIN_WALL_POINTS:
        return None
    n = _unit(angle)
    return _refit(scan, pts, n, ahead + float(scan.origin @ n), spec)


def _refit(
    scan: PlanarScan, pts: np.ndarray, n: np.ndarray, rho: float, spec: PortSpec, exclude: np.ndarray | None = None
) -> tuple[np.ndarray, float, np.ndarray] | None:
    """Weighted total least squares on the line's inliers (less ``exclude``), reweighted with
    Tukey's biweight on each return's residual over its own sigma: the range noise seen across
    the line (small for a grazing beam) and ``FLATNESS_M``. Returns beyond ``band`` never count;
    the ends of a neighbouring wall drop out as the line settles."""
    d = pts - scan.origin
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    band, noise = spec.band, spec.noise_m
    for _ in range(IRLS_ROUNDS):
        res = pts @ n - rho
        inliers = np.abs(res) <= band
        if exclude is not None:
            inliers &= ~exclude
        sigma = np.sqrt((noise * np.abs(d @ n)) ** 2 + FLATNESS_M**2)
        u = res / (TUKEY_C * sigma)
        w = np.where(inliers & (np.abs(u) < 1.0), (1.0 - u * u) ** 2, 0.0) / sigma**2
        if np.count_nonzero(w) < MIN_WALL_POINTS:
            return None
        centre = (w[:, None] * pts).sum(axis=0) / w.sum()
        q = pts - centre
        _, v = np.linalg.eigh((w[:, None] * q).T @ q)
        n = v[:, 0]
        if (centre - scan.origin) @ n < 0:
            n = -n
        rho = float(centre @ n)
    return n, rho, np.abs(pts @ n - rho) <= band


@dataclass(frozen=True, slots=True)
class _Gap:
    lo: float  # edge positions along the wall (m, s axis)
    hi: float
    v_lo: float  # beams' slant at each edge: ds per unit depth
    v_hi: float
    support: tuple[int, int]


def _gaps(scan: PlanarScan, n: np.ndarray, rho: float, band: float) -> tuple[list[_Gap], np.ndarray]:
    """The wall line's gaps (edges corrected for slanted sides) and the line's direction t (s axis)."""
    t = np.array([-n[1], n[0]])
    d, r = scan.directions, scan.ranges
    cos_in = d @ n
    use = np.flatnonzero(cos_in > MIN_INCIDENCE_COS)
    if len(use) < 2:
        return [], t
    t_cross = (rho - scan.origin @ n) / cos_in[use]
    s = (scan.origin @ t) + t_cross * (d[use] @ t)  # where each beam meets the line, along t
    v = (d[use] @ t) / cos_in[use]
    rr = r[use]
    depth = np.where(np.isfinite(rr), rr * cos_in[use] - t_cross * cos_in[use], np.inf)
    # 0 wall, 1 open, 2 blocked, 3 unknown (a lone no-return: a dropout, not a gap)
    mark = np.where(np.abs(depth) <= band, 0, np.where(depth > band, 1, 2))
    mark[rr == -np.inf] = 2
    no_return = rr == np.inf
    lone = no_return & ~np.r_[False, no_return[:-1]] & ~np.r_[no_return[1:], False]
    mark[lone] = 3
    gaps: list[_Gap] = []
    keep = np.flatnonzero(mark != 3)
    m, sk, vk = mark[keep], s[keep], v[keep]
    i = 0
    while i < len(m):
        if m[i] != 1:
            i += 1
            continue
        j = i
        while j + 1 < len(m) and m[j + 1] == 1:
            j += 1
        if i > 0 and j + 1 < len(m) and m[i - 1] == 0 and m[j + 1] == 0:
            e0, e1 = (sk[i - 1] + sk[i]) / 2, (sk[j] + sk[j + 1]) / 2
            (lo, v_lo), (hi, v_hi) = sorted([(e0, vk[i]), (e1, vk[j])])
            wall_s = sk[m == 0]
            support = (int(np.sum((wall_s < lo) & (wall_s > lo - WALL_SUPPORT_M))),
                       int(np.sum((wall_s > hi) & (wall_s < hi + WALL_SUPPORT_M))))
            # A side seen at a slant hides its first `band` of depth among the wall's returns.
            lo -= band * max(-v_lo, 0.0)
            hi += band * max(v_hi, 0.0)
            gaps.append(_Gap(lo, hi, v_lo, v_hi, support))
        i = j + 1
    return gaps, t


def _side(s: np.ndarray, weight: np.ndarray, edge: float) -> tuple[float, float, int] | None:
    """Weighted mean position (m), its sigma (m) and count of the returns within the window of an edge."""
    near = np.abs(s - edge) <= SIDE_WINDOW_M
    if near.sum() < MIN_SIDE_POINTS:
        return None
    w = weight[near]
    mean = float(np.sum(w * s[near]) / np.sum(w))
    return mean, float(1.0 / math.sqrt(np.sum(w))), int(near.sum())


def find_port(scan: PlanarScan, spec: PortSpec) -> PortFinding:
    """The port in front of the robot in one scan, or why there is none (see the module docstring)."""
    chord = spec.chord(scan.height)
    if chord <= 2 * spec.band:
        return _not_found(f"the scan plane ({scan.height:.3f} m up) passes above a {spec.diameter * 1e3:.0f} mm port")
    band = spec.band
    pts, idx = scan.points()
    line = _wall_line(scan, pts, spec)
    if line is None:
        return _not_found("no wall in front (too few returns on any line facing the robot)", chord)
    n, rho, inliers = line
    for refit in (True, False):
        n_wall = int(inliers.sum())
        gaps, t = _gaps(scan, n, rho, band)
        if not gaps:
            return _not_found("no gap in the wall in front", chord, n_wall)
        heading_s = _heading_crossing(scan, n, rho, t)
        fitting = [g for g in gaps if abs((g.hi - g.lo) - chord) <= WIDTH_TOLERANCE * chord]
        if not fitting:
            widths = ", ".join(f"{(g.hi - g.lo) * 1e3:.0f}" for g in gaps[:5])
            return _not_found(f"gaps of {widths} mm in the wall; the port is {chord * 1e3:.0f} mm wide at the "
                              "LiDAR's height", chord, n_wall)
        gap = min(fitting, key=lambda g: abs((g.lo + g.hi) / 2 - heading_s))
        if refit:
            # The channel's sides show within `band` behind the face and would tilt the line: fit
            # the wall again without the returns at the gap.
            s_all = pts @ t
            again = _refit(scan, pts, n, rho, spec, exclude=(s_all > gap.lo - SIDE_WINDOW_M)
                           & (s_all < gap.hi + SIDE_WINDOW_M))
            if again is None:
                break
            n, rho, inliers = again
    if min(gap.support) < MIN_EDGE_POINTS:
        return _not_found("the gap's edges are not both on the wall (too few returns beside it)", chord, n_wall)

    # The channel's sides: returns behind the line, near each edge. A return's position along the
    # line is good to sigma * |d . t| (the range noise, seen across).
    d = scan.directions[idx]
    depth = pts @ n - rho
    behind = (depth > band) & (depth < SIDE_DEPTH_M)
    s_pts = pts[behind] @ t
    across = np.maximum(np.abs(d[behind] @ t), 1e-3) * spec.noise_m
    weight = 1.0 / across**2
    lo_side, hi_side = _side(s_pts, weight, gap.lo), _side(s_pts, weight, gap.hi)
    sides = (lo_side is not None) + (hi_side is not None)
    spacing = abs(gap.hi - gap.lo) / 10  # fallback sigma of an edge from the gap alone
    if lo_side and hi_side:
        centre, width = (lo_side[0] + hi_side[0]) / 2, hi_side[0] - lo_side[0]
        sigma = math.hypot(lo_side[1], hi_side[1]) / 2
    elif lo_side:
        centre, width, sigma = lo_side[0] + chord / 2, gap.hi - lo_side[0], lo_side[1] + spacing / 4
    elif hi_side:
        centre, width, sigma = hi_side[0] - chord / 2, hi_side[0] - gap.lo, hi_side[1] + spacing / 4
    else:
        centre, width, sigma = (gap.lo + gap.hi) / 2, gap.hi - gap.lo, spacing
    if abs(width - chord) > WIDTH_TOLERANCE * chord:
        return _not_found(f"the port's sides are {width * 1e3:.0f} mm apart; {chord * 1e3:.0f} mm expected",
                          chord, n_wall)
    point = centre * t + rho * n
    agreement = math.exp(-(((width - chord) / (0.15 * chord)) ** 2))
    confidence = agreement * min(1.0, n_wall / (5 * MIN_WALL_POINTS)) * (0.6, 0.85, 1.0)[sides]
    return PortFinding(PortAxis(point, n.copy()), confidence, "", width, chord, sides, sigma, n_wall)


def _heading_crossing(scan: PlanarScan, n: np.ndarray, rho: float, t: np.ndarray) -> float:
    """Where the line through the sensor along the robot's heading meets the wall (s axis, m)."""
    h = _unit(scan.heading)
    cos_in = float(h @ n)
    dist = (rho - scan.origin @ n) / max(cos_in, MIN_INCIDENCE_COS)
    return float((scan.origin + dist * h) @ t)


@dataclass(frozen=True, slots=True)
class TunnelView:
    """The channel as one scan sees it, in a given axis' frame (m, rad): where its middle crosses the
    face (``offset``, to the axis' left) and how it is turned from the axis (``turn``), from both
    sides; and the farthest along the axis a side is seen (``far``: the far face, once near it)."""

    offset: float | None
    offset_sigma: float
    turn: float | None
    turn_sigma: float
    far: float | None
    side_points: int


def observe_tunnel(scan: PlanarScan, axis: PortAxis, spec: PortSpec, reach: float = SIDE_DEPTH_M) -> TunnelView:
    """The channel's sides in one scan taken at or in the port's mouth: the returns within
    ``band`` (at most a quarter of the chord) of +-c/2 across ``axis``, from the face to ``reach``
    beyond the sensor along it. Both sides give the middle and the turn: a weighted least-squares
    fit of two parallel lines, l = o_left + a tan(turn) and l = o_right + a tan(turn), each return
    weighted by its noise across the axis (the range noise times the beam's sine to the axis),
    where each side is seen along at least ``MIN_TUNNEL_SPAN_M``."""
    chord = spec.chord(scan.height)
    pts, idx = scan.points()
    if len(pts) == 0 or chord <= 2 * spec.band:
        return TunnelView(None, math.inf, None, math.inf, None, 0)
    al = axis.frame(pts)
    sensor_a = float(axis.frame(scan.origin)[0])
    half = chord / 2
    window = min(spec.band, half / 2)
    inside = (al[:, 0] > spec.band) & (al[:, 0] < max(sensor_a, 0.0) + reach)
    left = inside & (np.abs(al[:, 1] - half) <= window)
    right = inside & (np.abs(al[:, 1] + half) <= window)
    sides = left | right
    far = float(al[sides, 0].max()) if sides.any() else None
    spans = [float(np.ptp(al[side, 0])) if side.sum() >= MIN_SIDE_POINTS else 0.0 for side in (left, right)]
    if min(spans) < MIN_TUNNEL_SPAN_M:  # too short a stretch of a side to say how the channel runs
        return TunnelView(None, math.inf, None, math.inf, far, int(sides.sum()))
    across = np.maximum(np.abs(scan.directions[idx][sides] @ axis.left), 1e-3) * spec.noise_m
    w = 1.0 / np.hypot(across, FLATNESS_M) ** 2
    a, lat, is_left = al[sides, 0], al[sides, 1], left[sides].astype(float)
    design = np.column_stack([is_left, 1.0 - is_left, a])  # o_left, o_right, slope
    normal = design.T @ (w[:, None] * design)
    try:
        cov = np.linalg.inv(normal)
    except np.linalg.LinAlgError:
        return TunnelView(None, math.inf, None, math.inf, far, int(sides.sum()))
    o_left, o_right, slope = cov @ (design.T @ (w * lat))
    offset_sigma = 0.5 * math.sqrt(max(cov[0, 0] + cov[1, 1] + 2 * cov[0, 1], 0.0))
    return TunnelView(float(o_left + o_right) / 2, offset_sigma, math.atan(float(slope)),
                      math.sqrt(max(cov[2, 2], 0.0)), far, int(sides.sum()))
