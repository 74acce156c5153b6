"""Paths as the rover is given them, made ready to follow: the work done once a path.

A path is a polyline in the local NED plane with a speed per segment. Here it is
filleted (:func:`fillet_corners`), judged (:func:`drivable`), split into short
pieces (:func:`densify`), given a speed profile (:func:`path_profile`) and turned
into the tables a follower scans each tick (:func:`segment_table`); the followers
themselves are :mod:`roverd.control.guidance`'s.

This module is not compiled (:mod:`roverd.native`), on purpose: it runs on the
link's intake thread while the loop runs, and the interpreter hands the GIL over
every ``sys.getswitchinterval()``, where compiled code keeps it until it returns
(a 2,000-waypoint path's follower held it for 1.6 s). For the same reason no numpy
call here is handed a whole long path to turn into Python objects at once:
:func:`floats` converts in chunks of :data:`CHUNK` values. The tables a follower keeps
are flat lists of floats: a million tuples of them made every collection of the
garbage collector walk them (four full collections of 40-75 ms while a 2,000-waypoint
path was prepared), and floats are not tracked.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass
from typing import Final

import numpy as np

from roverd.control.mathutil import FloatArray, wrap_angle
from roverd.control.params import GuidanceConfig

# Values converted to Python objects a numpy call: about a millisecond of the GIL
CHUNK: Final = 8192


def floats(values: FloatArray) -> list[float]:
    """``values.tolist()`` of a 1-D array, a chunk at a time."""
    out: list[float] = []
    for start in range(0, len(values), CHUNK):
        out.extend(values[start : start + CHUNK].tolist())
    return out


def packed(values: FloatArray) -> array[float]:
    """A 1-D array as packed doubles (``array("d")``), without a Python float made for
    each value: a table read a value or two a tick, kept compact."""
    out = array("d")
    out.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return out


@dataclass(frozen=True)
class Path:
    """Vertices ``(north_m, east_m)`` and the speed for the segment that starts at each."""

    points: FloatArray  # shape (n, 2)
    speeds_m_s: FloatArray  # shape (n - 1,)

    def __post_init__(self) -> None:
        if self.points.ndim != 2 or self.points.shape[1] != 2 or len(self.points) < 2:
            raise ValueError("a path needs at least two (north, east) points")
        if len(self.speeds_m_s) != len(self.points) - 1:
            raise ValueError("a path needs one speed per segment")
        if not (np.all(np.isfinite(self.points)) and np.all(np.isfinite(self.speeds_m_s))):
            raise ValueError("path points and speeds must be finite")

    @property
    def segment_lengths_m(self) -> FloatArray:
        lengths: FloatArray = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        return lengths

    @property
    def length_m(self) -> float:
        return float(self.segment_lengths_m.sum())


def rounded_rectangle(
    length_m: float = 30.0,
    width_m: float = 15.0,
    corner_radius_m: float = 4.0,
    straight_speed_m_s: float = 1.5,
    corner_speed_m_s: float = 0.8,
    laps: int = 1,
    spacing_m: float = 0.25,
) -> Path:
    """The paper's Fig. 3 path: a rectangle with rounded corners, driven clockwise.

    Starts at the origin heading north along the left long side; corners are
    driven at ``corner_speed_m_s``, straights at ``straight_speed_m_s``.
    """
    if not 0.0 < corner_radius_m <= min(length_m, width_m) / 2.0:
        raise ValueError("corner_radius_m must be positive and at most half the shorter side")
    rad = corner_radius_m
    pts: list[tuple[float, float]] = []
    speeds: list[float] = []

    def straight(n0: float, e0: float, n1: float, e1: float) -> None:
        steps = max(1, math.ceil(math.hypot(n1 - n0, e1 - e0) / spacing_m))
        for i in range(steps):
            pts.append((n0 + (n1 - n0) * i / steps, e0 + (e1 - e0) * i / steps))
            speeds.append(straight_speed_m_s)

    def arc(cn: float, ce: float, start: float) -> None:
        # clockwise in NED (north up, east right) = angle increasing in atan2(e, n)
        steps = max(2, math.ceil(rad * math.pi / 2.0 / spacing_m))
        for i in range(steps):
            a = start + (math.pi / 2.0) * i / steps
            pts.append((cn + rad * math.cos(a), ce + rad * math.sin(a)))
            speeds.append(corner_speed_m_s)

    L, W = length_m, width_m
    for _ in range(laps):
        straight(rad, 0.0, L - rad, 0.0)
        arc(L - rad, rad, -math.pi / 2.0)
        straight(L, rad, L, W - rad)
        arc(L - rad, W - rad, 0.0)
        straight(L - rad, W, rad, W)
        arc(rad, W - rad, math.pi / 2.0)
        straight(0.0, W - rad, 0.0, rad)
        arc(rad, rad, math.pi)
    pts.append((rad, 0.0))
    # the rectangle spans [0, L] x [0, W]; shift it so the path starts at the origin
    arr = np.array(pts) - np.array([rad, 0.0])
    return Path(points=arr, speeds_m_s=np.array(speeds))


def closest_on_segments(
    p: FloatArray, starts: FloatArray, ends: FloatArray
) -> tuple[int, float, float]:
    """Closest of the segments ``starts[i] -> ends[i]`` to ``p``.

    Returns (index, fraction along it, signed offset; right of travel positive).
    """
    ab = ends - starts
    length2 = np.einsum("ij,ij->i", ab, ab)
    ap = p - starts
    safe = np.where(length2 > 0.0, length2, 1.0)
    frac = np.clip(np.einsum("ij,ij->i", ap, ab) / safe, 0.0, 1.0)
    offset = ap - frac[:, None] * ab
    dist2 = np.einsum("ij,ij->i", offset, offset)
    i = int(np.argmin(dist2))
    # NED: a point to the right of the direction of travel has a positive cross product
    cross = ab[i, 0] * offset[i, 1] - ab[i, 1] * offset[i, 0]
    return i, float(frac[i]), math.copysign(math.sqrt(float(dist2[i])), cross)


# The window search may stop after each of its first STOP_CHECKS segments (a rover on its
# path needs two or three); past those it scans the window to its end, as it always did.
STOP_CHECKS: Final = 8
# Rounding margins of that stop: a clearance is rounded down by 1e-9 of itself and 1 um,
# the point's distance to the vertex grown by 1e-9 of itself (in the follower). A
# segment's computed distance is off by some 1e-16 of the coordinates.
_CLEARANCE_PAD_M: Final = 1e-6


def _vertex_to_segment(starts: FloatArray, ab: FloatArray, m: int) -> FloatArray:
    """Distance from vertex ``i`` to segment ``i + m``, for every ``i`` that has one."""
    n = len(ab)
    vertex, seg, d = starts[: n - m], starts[m:], ab[m:]
    length2 = np.einsum("ij,ij->i", d, d)
    t = np.einsum("ij,ij->i", vertex - seg, d) / np.where(length2 > 0.0, length2, 1.0)
    offset = vertex - (seg + np.clip(t, 0.0, 1.0)[:, None] * d)
    distance: FloatArray = np.hypot(offset[:, 0], offset[:, 1])
    return distance


def window_clearances(points: FloatArray, search: int, checks: int) -> FloatArray:
    """Per window start ``i``: how near segments ``i + k`` to the window's end come to vertex ``i``.

    Entry ``k - 1`` (``k = 1 .. checks``) is the least distance from ``points[i]`` to
    the segments ``i + k .. min(i + search, n) - 1``, rounded down by a margin
    (infinite when there are none). By the triangle inequality, a point at distance
    ``r`` from ``points[i]`` is at least ``clearance - r`` from each of those segments.
    """
    starts = points[:-1]
    ab = np.diff(points, axis=0)
    n = len(ab)
    nearest = np.full(n, np.inf)  # over the segments i + m .. of each window, m falling
    out = np.full((n, checks), np.inf)
    for m in range(min(search, n) - 1, 0, -1):
        nearest[: n - m] = np.minimum(nearest[: n - m], _vertex_to_segment(starts, ab, m))
        if m <= checks:
            out[:, m - 1] = nearest
    safe: FloatArray = out * (1.0 - 1e-9) - _CLEARANCE_PAD_M
    return safe


# A vertex that turns more than this gets a fillet; a gentler one is left as it is (a
# sampled arc turns a few degrees a vertex, and its curvature is already what it says).
FILLET_ABOVE_RAD: Final = math.radians(10.0)
FILLET_SPACING_M: Final = 0.25  # the fillet arc's points
# The curvature the speed profile and the refusal judge is the mean over this length of
# path: a rover cannot follow a curvature that lasts less, and one vertex of a polyline
# concentrates its turn on a point.
CURVATURE_WINDOW_M: Final = 1.0
# The share of the reference's turn-rate limit a corner's speed may ask (V x curvature):
# the rest is left to the cross-track correction.
TURN_RATE_SHARE: Final = 0.7
# The profiles a slippery surface is driven on (grip_levels): a half-octave apart, the
# lowest at least 0.05 m/s^2 (0.005 g; 0.0625 from the configured 1 m/s^2): a rover on
# ground that gives less has to be stopped by its operator.
GRIP_LEVEL_RATIO: Final = 0.5**0.5
MIN_PLANNED_GRIP_M_S2: Final = 0.05


def fillet_corners(path: Path, radius_m: float) -> Path:
    """``path`` with each sharp interior vertex replaced by an arc tangent to both legs.

    The arc's radius is ``radius_m``, or less where the legs are too short for it
    (each fillet may use at most half of each leg, so that neighbours never overlap).
    The arc's segments take the slower of the two legs' speeds. A vertex where the
    path turns back on itself gets no arc (its radius would be zero): :func:`drivable`
    refuses it.
    """
    pts = path.points
    speeds = path.speeds_m_s
    out: list[tuple[float, float]] = [(float(pts[0, 0]), float(pts[0, 1]))]
    out_speeds: list[float] = []
    n = len(pts)
    for i in range(1, n - 1):
        p0, p1, p2 = pts[i - 1], pts[i], pts[i + 1]
        d1, d2 = p1 - p0, p2 - p1
        l1, l2 = float(np.hypot(*d1)), float(np.hypot(*d2))
        turn = _turn(d1, d2) if l1 > 0.0 and l2 > 0.0 else 0.0
        if abs(turn) <= FILLET_ABOVE_RAD or abs(turn) >= math.pi - 1e-6:
            out.append((float(p1[0]), float(p1[1])))
            out_speeds.append(float(speeds[i - 1]))
            continue
        half_tan = math.tan(abs(turn) / 2.0)
        radius = min(radius_m, min(l1, l2) / 2.0 / half_tan)
        tangent = radius * half_tan
        u1 = d1 / l1
        t1 = p1 - tangent * u1
        out.append((float(t1[0]), float(t1[1])))
        out_speeds.append(float(speeds[i - 1]))
        # NED, clockwise positive: the centre is to the right of travel on a right turn
        side = 1.0 if turn > 0.0 else -1.0
        normal = np.array([-u1[1], u1[0]]) * side
        centre = t1 + radius * normal
        start = math.atan2(t1[1] - centre[1], t1[0] - centre[0])
        steps = max(2, math.ceil(radius * abs(turn) / FILLET_SPACING_M))
        corner_speed = float(min(speeds[i - 1], speeds[i]))
        for k in range(1, steps + 1):
            a = start + turn * k / steps
            out.append(
                (float(centre[0] + radius * math.cos(a)), float(centre[1] + radius * math.sin(a)))
            )
            out_speeds.append(corner_speed)
    out.append((float(pts[-1, 0]), float(pts[-1, 1])))
    out_speeds.append(float(speeds[-1]))
    return Path(points=np.array(out), speeds_m_s=np.array(out_speeds))


def densify(path: Path, spacing_m: float = FILLET_SPACING_M) -> Path:
    """``path`` with every segment longer than ``spacing_m`` split into equal pieces.

    The line-of-sight law interpolates its tangent and its speed profile between
    vertices; on a long segment that would spread a corner's tangent, or a stop, over
    the whole segment. Vectorised, not a loop of small numpy calls: each of those takes
    and gives back the GIL, and a thread that waits for it could not get in (a path of
    28,000 vertices kept the loop's thread out for 0.2 s).
    """
    pts, speeds = path.points, path.speeds_m_s
    steps = np.diff(pts, axis=0)
    lengths = np.hypot(steps[:, 0], steps[:, 1])
    pieces = np.maximum(1, np.ceil(lengths / spacing_m)).astype(np.int64)
    segment = np.repeat(np.arange(len(steps)), pieces)
    first = np.concatenate([[0], np.cumsum(pieces)[:-1]])  # each segment's first piece
    fraction = (np.arange(len(segment)) - first[segment]) / pieces[segment]
    split = pts[segment] + fraction[:, None] * steps[segment]
    return Path(points=np.vstack([split, pts[-1:]]), speeds_m_s=speeds[segment])


def _turn(d1: FloatArray, d2: FloatArray) -> float:
    """The signed turn from direction ``d1`` to ``d2`` (clockwise, NED, positive)."""
    return wrap_angle(math.atan2(d2[1], d2[0]) - math.atan2(d1[1], d1[0]))


@dataclass(frozen=True)
class PathProfile:
    """Per-vertex geometry and speed limits of a path, worked out once at upload.

    ``tangent_rad`` is the direction of travel at each vertex (the bisector of its two
    segments; unwrapped, so that it interpolates along a segment), ``curvature_1_m``
    that tangent's rate of change along each segment (clockwise positive), and
    ``speed_m_s`` the speed profile at each vertex: the segment speeds, capped by the
    lateral acceleration and turn-rate limits on the path's curvature, reached from
    and to its neighbours within the acceleration and deceleration limits, and zero
    at the end.
    """

    cumulative_m: FloatArray
    tangent_rad: FloatArray
    curvature_1_m: FloatArray
    smoothed_curvature_1_m: FloatArray  # per vertex, the mean |curvature| over the window
    speed_m_s: FloatArray
    # the tangent and curvature the law feeds forward: the curvature's mean over the window
    # (a ramp in and out of each corner, as a clothoid's, where the path steps to its arc)
    # and the tangent that turns at that curvature, per vertex and per segment
    eased_tangent_rad: FloatArray
    eased_curvature_1_m: FloatArray
    # the speed profile for each lateral acceleration of grip_levels but the first (the
    # guidance's grip observer moves down to them when the tyres slide); empty without it
    slippery_speed_m_s: tuple[FloatArray, ...] = ()


def path_profile(path: Path, cfg: GuidanceConfig, turn_rate_limit_rad_s: float) -> PathProfile:
    pts = path.points
    d = np.diff(pts, axis=0)
    lengths = np.hypot(d[:, 0], d[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    headings = np.arctan2(d[:, 1], d[:, 0])
    # a zero-length segment has the heading of the one before it
    for i in range(len(headings)):
        if lengths[i] == 0.0:
            headings[i] = headings[i - 1] if i > 0 else 0.0
    headings = np.unwrap(headings)
    tangent = np.concatenate([[headings[0]], (headings[:-1] + headings[1:]) / 2.0, [headings[-1]]])
    safe = np.where(lengths > 0.0, lengths, 1.0)
    curvature = np.where(lengths > 0.0, np.diff(tangent) / safe, 0.0)
    smoothed = _window_mean(cum, curvature, CURVATURE_WINDOW_M, absolute=True)
    signed = _window_mean(cum, curvature, CURVATURE_WINDOW_M, absolute=False)
    eased_curvature = (signed[:-1] + signed[1:]) / 2.0
    eased_tangent = tangent[0] + np.concatenate([[0.0], np.cumsum(eased_curvature * lengths)])
    base = np.concatenate(
        [[path.speeds_m_s[0]], np.minimum(path.speeds_m_s[:-1], path.speeds_m_s[1:]), [0.0]]
    )
    base = np.minimum(base, cfg.max_speed_m_s)
    bend = np.maximum(smoothed, 1e-9)
    base = np.minimum(base, TURN_RATE_SHARE * turn_rate_limit_rad_s / bend)

    def limit_at(lateral_m_s2: float) -> FloatArray:
        limit: FloatArray = np.minimum(base, np.sqrt(lateral_m_s2 / bend))
        # the turn rate kept in hand for corrections at any speed (V r = lateral)
        return np.minimum(limit, lateral_m_s2 / cfg.turn_reserve_rad_s)

    speed = _accelerate_and_brake(limit_at(cfg.lateral_accel_limit_m_s2), lengths, cfg)
    slippery = (
        tuple(_scan_accelerate_and_brake(limit_at(a), cum, cfg) for a in grip_levels(cfg)[1:])
        if cfg.grip_aware
        else ()
    )
    return PathProfile(
        cum, tangent, curvature, smoothed, speed, eased_tangent, eased_curvature, slippery
    )


def _scan_accelerate_and_brake(
    limit: FloatArray, cum: FloatArray, cfg: GuidanceConfig
) -> FloatArray:
    """:func:`_accelerate_and_brake` as two scans, without a Python loop (to rounding).

    In squares the braking pass is ``w_i = min(L_i^2, w_(i+1) + 2 d l_i)``, unrolled
    ``w_i = min over j >= i of (L_j^2 + 2 d s_j) - 2 d s_i`` with ``s`` the distance
    along the path: a running minimum from the end. The accelerating pass is the same
    from the start. A grip level's profile is worked out so, for each level, at every
    upload: a 53 km path has 218,000 vertices.
    """
    brake, accel = 2.0 * cfg.decel_limit_m_s2 * cum, 2.0 * cfg.accel_limit_m_s2 * cum
    w = np.minimum.accumulate((limit**2 + brake)[::-1])[::-1] - brake
    w = np.minimum.accumulate(w - accel) + accel
    speed: FloatArray = np.sqrt(np.maximum(w, 0.0))
    return speed


def grip_levels(cfg: GuidanceConfig) -> tuple[float, ...]:
    """The lateral accelerations a profile is worked out for: the configured limit and
    each half-octave below it down to :data:`MIN_PLANNED_GRIP_M_S2`; the guidance drives
    the highest that is at most what its grip observer plans for."""
    levels = [cfg.lateral_accel_limit_m_s2]
    while levels[-1] * GRIP_LEVEL_RATIO >= MIN_PLANNED_GRIP_M_S2:
        levels.append(levels[-1] * GRIP_LEVEL_RATIO)
    return tuple(levels)


def _accelerate_and_brake(
    limit: FloatArray, lengths: FloatArray, cfg: GuidanceConfig
) -> FloatArray:
    """The fastest profile under ``limit`` that brakes into what follows and accelerates
    out of what went before within the deceleration and acceleration limits."""
    speed = limit.copy()
    for i in range(len(speed) - 2, -1, -1):  # brake into what follows
        speed[i] = min(
            speed[i], math.sqrt(speed[i + 1] ** 2 + 2.0 * cfg.decel_limit_m_s2 * lengths[i])
        )
    for i in range(1, len(speed)):  # and accelerate out of what went before
        speed[i] = min(
            speed[i], math.sqrt(speed[i - 1] ** 2 + 2.0 * cfg.accel_limit_m_s2 * lengths[i - 1])
        )
    return speed


def _window_mean(
    cum: FloatArray, per_segment: FloatArray, window_m: float, absolute: bool
) -> FloatArray:
    """Per vertex, the mean of ``per_segment`` (or of its size) over ``window_m`` of path
    centred on it (clipped at the path's ends)."""
    values = np.abs(per_segment) if absolute else per_segment
    # the integral along the path, sampled at each vertex
    integral = np.concatenate([[0.0], np.cumsum(values * np.diff(cum))])
    lo = np.clip(cum - window_m / 2.0, 0.0, cum[-1])
    hi = np.clip(cum + window_m / 2.0, 0.0, cum[-1])
    span = np.maximum(hi - lo, 1e-9)
    mean: FloatArray = (np.interp(hi, cum, integral) - np.interp(lo, cum, integral)) / span
    return mean


def drivable(path: Path, cfg: GuidanceConfig, profile: PathProfile | None = None) -> str:
    """Why the rover cannot drive ``path`` (filleted already), or ``""`` if it can."""
    if np.any(path.speeds_m_s < 0.0):
        return "a segment's speed is negative: paths are driven forward"
    fastest = float(np.max(path.speeds_m_s))
    if fastest > cfg.max_speed_m_s:
        return (
            f"a segment's speed {fastest:.2f} m/s is above the rover's limit "
            f"{cfg.max_speed_m_s:.2f} m/s ([guidance] max_speed_m_s)"
        )
    if not np.any(path.speeds_m_s > 0.0):
        return "every segment's speed is zero"
    # judged on the path as it is driven, split into 0.25 m pieces: a vertex that turns
    # back on itself between long legs would otherwise spread its turn over them
    profile = profile or path_profile(densify(path), cfg, math.inf)
    tightest = int(np.argmax(profile.smoothed_curvature_1_m))
    bend = float(profile.smoothed_curvature_1_m[tightest])
    if bend > 1.0 / cfg.min_turn_radius_m * (1.0 + 1e-6):
        return (
            f"the path turns on a radius of {1.0 / bend:.2f} m "
            f"at {profile.cumulative_m[tightest]:.1f} m along it; "
            f"the rover's minimum is {cfg.min_turn_radius_m:.2f} m "
            "([guidance] min_turn_radius_m): a corner whose legs are too short for a "
            "fillet that wide, or one that turns back on itself, cannot be rounded"
        )
    return ""


@dataclass(frozen=True)
class SegmentTable:
    """What a follower scans each tick, in flat lists of Python floats: numpy's call
    overhead on a 40-segment window is most of the cost of a tick (the simulator's and
    the daemon's), and a list of floats is one object to the garbage collector."""

    dir_n: list[float]  # per segment: its direction, start to end [m]
    dir_e: list[float]
    inv_length2: list[float]  # 1 / its length squared (0 for a zero-length one) [1/m^2]
    north: list[float]  # per vertex, each segment's start and the path's end [m]
    east: list[float]
    clearances: list[float]  # per window start, ``checks`` of them: window_clearances
    checks: int
    speeds: list[float]  # per segment [m/s]
    cumulative: list[float]  # the length along the path at each vertex [m]


def segment_table(path: Path, search_segments: int, checks: int = STOP_CHECKS) -> SegmentTable:
    """``path``'s table for a window search of ``search_segments`` that may stop after
    each of its first ``checks`` segments."""
    pts = path.points
    ab = np.diff(pts, axis=0)
    length2 = ab[:, 0] ** 2 + ab[:, 1] ** 2
    inv_length2 = np.where(length2 > 0.0, 1.0 / np.where(length2 > 0.0, length2, 1.0), 0.0)
    clearances = window_clearances(pts, search_segments, checks)
    return SegmentTable(
        dir_n=floats(ab[:, 0]),
        dir_e=floats(ab[:, 1]),
        inv_length2=floats(inv_length2),
        north=floats(pts[:, 0]),
        east=floats(pts[:, 1]),
        clearances=floats(clearances.ravel()),
        checks=checks,
        speeds=floats(path.speeds_m_s),
        cumulative=floats(np.concatenate([[0.0], np.cumsum(path.segment_lengths_m)])),
    )
