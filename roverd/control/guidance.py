"""Closed-loop path guidance: position and speed in, speed and heading commands out.

The path is a polyline in the local NED plane with a speed per segment. Both
laws keep their progress along the path (so that a path that crosses itself is
not short-cut) and find the closest point ahead of it.

- :class:`LineOfSightFollower` (the default): the desired heading is the
  path's tangent less ``atan(cross_track / lookahead)``, with a lookahead that
  grows with speed; the heading command is the inverse of the inner loop's
  heading reference model, so that the reference's heading, turn rate and turn
  acceleration are those of the desired heading (the path's curvature times
  the speed is fed forward as the reference's turn rate). The speed command
  follows a profile limited by the path's curvature and by the acceleration
  and deceleration limits, through the inverse of the speed reference model.
- :class:`PathFollower`: pure pursuit at a fixed lookahead, the speed stepping
  between segment speeds; the baseline the first is compared with.

docs/guidance.md derives both and the limits of their gains.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Final

import numpy as np

from roverd.control.mathutil import FloatArray, wrap_angle
from roverd.control.params import GuidanceConfig, GuidanceLaw, ReferenceConfig
from roverd.control.reference import HeadingReference, SpeedReference
from roverd.control.types import Command, VehicleState, command_of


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
# the point's distance to the vertex grown by 1e-9 of itself. A segment's computed
# distance is off by some 1e-16 of the coordinates.
_GROW: Final = 1.0 + 1e-9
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


def window_clearances(points: FloatArray, search: int, checks: int) -> list[tuple[float, ...]]:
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
    safe = out * (1.0 - 1e-9) - _CLEARANCE_PAD_M
    return [tuple(row) for row in safe.tolist()]


class PathFollower:
    """Stateful only in its progress along the path (segment index)."""

    def __init__(
        self,
        path: Path,
        lookahead_m: float = 2.0,
        stop_distance_m: float = 2.0,
        search_segments: int = 40,
    ) -> None:
        self.path = path
        self.source = path  # the path it was made for (line of sight drives a densified copy)
        self.lookahead_m = lookahead_m
        self.stop_distance_m = stop_distance_m
        self._search = search_segments
        self._seg = 0
        self._cum = np.concatenate([[0.0], np.cumsum(path.segment_lengths_m)])
        # per-tick work on precomputed arrays and Python floats: numpy's call overhead on
        # a 40-segment window is most of the cost of a tick (the simulator's and the daemon's)
        ab = np.diff(path.points, axis=0)
        self._start_n, self._start_e = path.points[:-1, 0].copy(), path.points[:-1, 1].copy()
        self._ab_n, self._ab_e = ab[:, 0].copy(), ab[:, 1].copy()
        length2 = self._ab_n**2 + self._ab_e**2
        self._inv_length2 = np.where(
            length2 > 0.0, 1.0 / np.where(length2 > 0.0, length2, 1.0), 0.0
        )
        # (start north, start east, direction north, direction east, 1 / length^2) a segment
        # typed: numpy's tolist() is Any, and compiled (roverd.native) Any would box the
        # closest-point scan's arithmetic
        self._segments: list[tuple[float, float, float, float, float]] = list(
            zip(
                self._start_n.tolist(),
                self._start_e.tolist(),
                self._ab_n.tolist(),
                self._ab_e.tolist(),
                self._inv_length2.tolist(),
                strict=True,
            )
        )
        self._vertices = [(float(a), float(b)) for a, b in path.points[:-1]]
        self._beyond = window_clearances(path.points, search_segments, STOP_CHECKS)
        self._speeds_l = [float(v) for v in path.speeds_m_s]
        self._cum_list = [float(c) for c in self._cum]
        self._pts_list = [(float(a), float(b)) for a, b in path.points]
        self.cross_track_m = 0.0
        self.progress_m = 0.0
        self.target: tuple[float, float] | None = None  # the point aimed at, for displays

    @property
    def finished(self) -> bool:
        return self.progress_m >= self._cum_list[-1] - 1e-6

    def _point_at(self, distance_m: float) -> tuple[float, float]:
        """The point ``distance_m`` along the path; past its end, along the last segment."""
        pts, cum = self._pts_list, self._cum_list
        total = cum[-1]
        if distance_m >= total:
            (n0, e0), (n1, e1) = pts[-2], pts[-1]
            norm = math.hypot(n1 - n0, e1 - e0)
            extra = distance_m - total
            return (n1 + extra * (n1 - n0) / norm, e1 + extra * (e1 - e0) / norm)
        d = max(distance_m, 0.0)
        i = min(bisect.bisect_right(cum, d) - 1, len(pts) - 2)
        seg_len = cum[i + 1] - cum[i]
        frac = 0.0 if seg_len == 0.0 else (d - cum[i]) / seg_len
        (n0, e0), (n1, e1) = pts[i], pts[i + 1]
        return (n0 + frac * (n1 - n0), e0 + frac * (e1 - e0))

    def _closest(self, north_m: float, east_m: float) -> tuple[int, float, float]:
        """:func:`closest_on_segments` over the search window, on Python floats.

        The same operations in the same order as the numpy version (so the same result
        to the bit), in a plain loop: over a window of at most ``search_segments``, a
        dozen numpy calls cost more than the arithmetic, and most in a tick that starts
        with cold caches (the daemon's, after its wait for the sensor).

        The scan starts at the last tick's segment and stops as soon as the rest of the
        window is proven farther than the best segment so far: every segment from the
        ``k``-th on comes no nearer to the window's first vertex than its clearance
        (:func:`window_clearances`), so no nearer to the point than that clearance less
        the point's distance to the vertex. Those segments could not have been the first
        of the minima the full scan finds; the result is the same, bit for bit. A rover
        on its path stops the scan after two or three segments of the forty.
        """
        lo = self._seg
        segments = self._segments
        hi = min(lo + self._search, len(segments))
        vertex_n, vertex_e = self._vertices[lo]
        # grown by 1e-9 of itself: the clearances are rounded down by more than this
        reach = math.hypot(north_m - vertex_n, east_m - vertex_e) * _GROW
        clearances = self._beyond[lo]
        checks = len(clearances)
        best_i, best_d2, best_frac, best_on, best_oe = lo, math.inf, 0.0, 0.0, 0.0
        i = lo
        for sn, se, an, ae, inv in segments[lo:hi]:
            ap_n = north_m - sn
            ap_e = east_m - se
            frac = (ap_n * an + ap_e * ae) * inv
            frac = 0.0 if frac < 0.0 else (1.0 if frac > 1.0 else frac)
            on = ap_n - frac * an
            oe = ap_e - frac * ae
            d2 = on * on + oe * oe
            if d2 < best_d2:  # the first of equal minima, as argmin
                best_i, best_d2, best_frac, best_on, best_oe = i, d2, frac, on, oe
            i += 1
            k = i - lo
            if k <= checks:
                gap = clearances[k - 1] - reach  # the rest of the window is at least this far
                if gap > 0.0 and gap * gap > best_d2:  # false for NaN: the scan goes on
                    break
        # NED: a point to the right of the direction of travel has a positive cross product
        _, _, an, ae, _ = segments[best_i]
        cross = an * best_oe - ae * best_on
        return best_i, best_frac, math.copysign(math.hypot(best_on, best_oe), cross)

    def follow(self, state: VehicleState, dt_s: float) -> Command:
        """The command for this tick (pure pursuit needs only the position)."""
        return self.update(state.north_m, state.east_m)

    def update(self, north_m: float, east_m: float) -> Command:
        seg, frac, offset = self._closest(north_m, east_m)
        self._seg = seg
        self.cross_track_m = offset
        cum = self._cum_list
        self.progress_m = cum[seg] + frac * (cum[seg + 1] - cum[seg])
        target_n, target_e = self._point_at(self.progress_m + self.lookahead_m)
        self.target = (target_n, target_e)
        heading = math.atan2(target_e - east_m, target_n - north_m)
        remaining = cum[-1] - self.progress_m
        speed = self._speeds_l[seg]
        if remaining < self.stop_distance_m:
            speed *= max(0.0, remaining / self.stop_distance_m)
        if self.finished:
            speed = 0.0
        return command_of(speed, heading)  # Command(speed_m_s, heading_rad), cheaper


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
    the whole segment.
    """
    pts, speeds = path.points, path.speeds_m_s
    out: list[FloatArray] = []
    out_speeds: list[FloatArray] = []
    for i in range(len(pts) - 1):
        length = float(np.hypot(*(pts[i + 1] - pts[i])))
        pieces = max(1, math.ceil(length / spacing_m))
        f = np.arange(pieces)[:, None] / pieces
        out.append(pts[i] + f * (pts[i + 1] - pts[i]))
        out_speeds.append(np.full(pieces, speeds[i]))
    out.append(pts[-1:])
    return Path(points=np.vstack(out), speeds_m_s=np.concatenate(out_speeds))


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
    limit = np.concatenate(
        [[path.speeds_m_s[0]], np.minimum(path.speeds_m_s[:-1], path.speeds_m_s[1:]), [0.0]]
    )
    limit = np.minimum(limit, cfg.max_speed_m_s)
    bend = np.maximum(smoothed, 1e-9)
    limit = np.minimum(limit, np.sqrt(cfg.lateral_accel_limit_m_s2 / bend))
    limit = np.minimum(limit, TURN_RATE_SHARE * turn_rate_limit_rad_s / bend)
    speed = limit.copy()
    for i in range(len(speed) - 2, -1, -1):  # brake into what follows
        speed[i] = min(
            speed[i], math.sqrt(speed[i + 1] ** 2 + 2.0 * cfg.decel_limit_m_s2 * lengths[i])
        )
    for i in range(1, len(speed)):  # and accelerate out of what went before
        speed[i] = min(
            speed[i], math.sqrt(speed[i - 1] ** 2 + 2.0 * cfg.accel_limit_m_s2 * lengths[i - 1])
        )
    return PathProfile(cum, tangent, curvature, smoothed, speed, eased_tangent, eased_curvature)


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


# (u - heading) of the command is kept within this: the heading reference turns the short
# way to its command, and a larger offset would wrap and turn it the long way round
MAX_COMMAND_OFFSET_RAD: Final = 1.5
MIN_STRETCH: Final = 0.2  # the bound on 1 - curvature x cross-track (inside a tight turn)
FINISH_TOLERANCE_M: Final = 0.05  # the end of a path is reached within this
INTEGRAL_BAND_M: Final = 0.5  # the cross-track is integrated only this near the line
INTEGRAL_ANGLE_RAD: Final = 0.2  # the most the integral may turn the line of sight
MAX_DRIFT_M_S: Final = 0.5  # the observer's sideways drift is bounded by this


class LineOfSightFollower(PathFollower):
    """Line-of-sight guidance with the path's curvature and speed profile fed forward.

    It keeps its own copy of the inner loop's heading reference model (un-hedged, as
    the controllers' own are when the actuators keep up) and commands the heading that
    makes that model follow the desired heading. Only the measured position and speed
    close the loop here: the heading the rover actually has is the inner loop's to
    track, so that a fault in it shows as that loop's error, not as a command that
    chases the rover.
    """

    def __init__(
        self,
        path: Path,
        cfg: GuidanceConfig,
        reference: ReferenceConfig,
        search_segments: int = 40,
    ) -> None:
        super().__init__(densify(path), search_segments=search_segments)
        self.source = path
        self.cfg = cfg
        self.profile = path_profile(self.path, cfg, reference.turn_rate_limit_rad_s)
        self._tangent = [float(v) for v in self.profile.eased_tangent_rad]
        self._curvature = [float(v) for v in self.profile.eased_curvature_1_m]
        self._speed2 = [float(v) ** 2 for v in self.profile.speed_m_s]
        self._ref = HeadingReference(reference)
        self._speed_ref = SpeedReference(reference)
        self._ref_wn2 = reference.heading_wn_rad_s**2
        self._ref_two_zeta_wn = 2.0 * reference.heading_zeta * reference.heading_wn_rad_s
        self._speed_tau_s = reference.speed_tau_s
        self._turn_accel_limit = reference.turn_accel_limit_rad_s2
        self._wn2 = cfg.heading_wn_rad_s**2
        self._two_zeta_wn = 2.0 * cfg.heading_zeta * cfg.heading_wn_rad_s
        self._started = False
        self._speed_command = 0.0
        # the observer of (cross-track, progress, speed): see _observe
        self._cross = self._along = self._speed = 0.0
        self._cross_rate = self._along_rate = 0.0
        self._drift = 0.0  # the cross-track's rate beyond the reference's heading [m/s]
        self._filter_dt = -1.0
        self._filter_gain = 0.0
        self._integral_m = 0.0  # the cross-track's time integral [m s]
        self._integral_rate = (
            1.0 / cfg.cross_track_integral_s if cfg.cross_track_integral_s else 0.0
        )
        self.curvature_1_m = 0.0
        self.desired_heading_rad = 0.0
        self.lookahead_m = cfg.lookahead_min_m

    def follow(self, state: VehicleState, dt_s: float) -> Command:
        seg, frac, cross = self._closest(state.north_m, state.east_m)
        self._seg = seg
        self.cross_track_m = cross
        cum = self._cum_list
        self.progress_m = cum[seg] + frac * (cum[seg + 1] - cum[seg])
        speed = max(state.speed_m_s, 0.0)
        if not self._started:
            self._ref.reset(state.heading_rad, state.yaw_rate_rad_s)
            self._speed_ref.reset(speed)
            self._speed_command = speed
            self._cross, self._along, self._speed = cross, self.progress_m, speed
            self._started = True
        else:
            self._observe(cross, self.progress_m, speed, dt_s)
        seg_here = self._segment_at(self._along)
        speed_command = self._profile_speed(self._along, dt_s)
        heading = self._heading_command(seg_here, dt_s)
        if self.finished:
            speed_command = 0.0
        return command_of(speed_command, heading)

    @property
    def finished(self) -> bool:
        # the speed reference's approach to the end is exponential: within this of it
        return self.progress_m >= self._cum_list[-1] - FINISH_TOLERANCE_M

    def _observe(self, cross_m: float, along_m: float, speed_m_s: float, dt_s: float) -> None:
        """Cross-track, progress and speed, each predicted from the last tick's rates
        (the reference's heading and the speed) and corrected by its measurement at
        ``cross_track_filter_rad_s`` (complementary filters; the cross-track's also
        learns a steady sideways drift). The law's gains would put
        the position's and speed's noise into the reference's turn acceleration, which
        the inner loop feeds forward to the steering; the prediction keeps the phase."""
        if dt_s != self._filter_dt:
            self._filter_dt = dt_s
            self._filter_gain = 1.0 - math.exp(-self.cfg.cross_track_filter_rad_s * dt_s)
        gain = self._filter_gain
        predicted = self._cross + (self._cross_rate + self._drift) * dt_s
        innovation = cross_m - predicted
        self._cross = predicted + gain * innovation
        # the sideways drift the prediction does not know of (the observer's second state,
        # both poles at half the bandwidth): without it a steady drift leaves the
        # estimate behind the measurement by drift / bandwidth
        rate = self.cfg.cross_track_filter_rad_s
        drift = self._drift + 0.25 * rate * gain * innovation
        self._drift = min(max(drift, -MAX_DRIFT_M_S), MAX_DRIFT_M_S)
        predicted = self._along + self._along_rate * dt_s
        self._along = predicted + gain * (along_m - predicted)
        self._speed += gain * (speed_m_s - self._speed)

    @staticmethod
    def _integrating(cross_m: float) -> bool:
        """Whether the cross-track is integrated: only near the line (far from it the
        law's own term is at work, and an integral wound up on the approach would carry
        the rover past the line)."""
        return abs(cross_m) < INTEGRAL_BAND_M

    def _integrate_cross_track(
        self, cross_m: float, integrating: bool, lookahead_m: float, dt_s: float
    ) -> None:
        """The integral, bounded so that it aims at most ``INTEGRAL_ANGLE_RAD`` off the
        tangent."""
        if integrating:
            self._integral_m += cross_m * dt_s
        ki = self._integral_rate
        if ki > 0.0:
            bound = lookahead_m * math.tan(INTEGRAL_ANGLE_RAD) / ki
            self._integral_m = min(max(self._integral_m, -bound), bound)

    def _segment_at(self, distance_m: float) -> int:
        cum = self._cum_list
        return min(max(bisect.bisect_right(cum, distance_m) - 1, 0), len(cum) - 2)

    def _profile_speed(self, along_m: float, dt_s: float) -> float:
        """The profile's speed a reference lag ahead: ``V_d(s + V_ref tau)``.

        The first-order speed reference ``tau V' = V_c - V`` lags its command by
        ``tau``; to first order ``V_d(s + V tau) = V_d(s) + tau V_d'(t)``, the command
        that makes the reference follow the profile, and it is never below zero: on the
        last ``V tau`` of a stop it is zero, and the reference's decay from ``V`` covers
        that distance. ``V_ref`` is the guidance's copy of the speed reference, driven by
        these commands (noise-free, and without a filter's lag). A rover at rest is sent
        on at the profile's speed where it is. The command also rises from the rover's
        speed at the start no faster than the acceleration limit.
        """
        reference = self._speed_ref
        command = self._profile_at(along_m + reference.speed_m_s * self._speed_tau_s)
        ceiling = self._speed_command + self.cfg.accel_limit_m_s2 * dt_s
        self._speed_command = command if command < ceiling else ceiling
        reference.advance(self._speed_command, dt_s)
        return self._speed_command

    def _profile_at(self, distance_m: float) -> float:
        """The speed profile at ``distance_m`` along the path (zero past its end); its
        square is linear in distance between vertices (a constant acceleration)."""
        cum = self._cum_list
        if distance_m >= cum[-1]:
            return 0.0
        seg = self._segment_at(distance_m)
        length = cum[seg + 1] - cum[seg]
        frac = min(max((distance_m - cum[seg]) / length, 0.0), 1.0) if length > 0.0 else 0.0
        v0, v1 = self._speed2[seg], self._speed2[seg + 1]
        return math.sqrt(max(v0 + frac * (v1 - v0), 0.0))

    def _heading_command(self, seg: int, dt_s: float) -> float:
        """The heading command that gives the reference the desired heading's dynamics.

        With ``D`` the lookahead, ``e`` the cross-track (right positive) and ``theta``
        the reference's heading less the tangent, the desired heading and its
        derivatives are (the rover on its reference; ``s`` the progress)::

            psi_d   = tangent - atan(e / D)
            e'      = V sin(theta),  s' = V cos(theta) / (1 - kappa e)
            psi_d'  = kappa s' - D e' / (D^2 + e^2)
            psi_d'' = -D e'' / (D^2 + e^2) + 2 e D e'^2 / (D^2 + e^2)^2
            e''     = V cos(theta) (r - kappa s')

        The reference is asked for ``psi'' = wn^2 (psi_d - psi) + 2 zeta wn (psi_d' - r) +
        psi_d''`` (clamped to its turn-acceleration limit), which its own law
        ``psi'' = wn_r^2 (u - psi) - 2 zeta_r wn_r r`` gives for the command ``u``.
        """
        ref = self._ref
        psi, rate = ref.heading_rad, ref.yaw_rate_rad_s
        cum, tangents = self._cum_list, self._tangent
        length = cum[seg + 1] - cum[seg]
        frac = min(max((self._along - cum[seg]) / length, 0.0), 1.0) if length > 0.0 else 0.0
        tangent = tangents[seg] + frac * (tangents[seg + 1] - tangents[seg])
        kappa = self._curvature[seg]
        v, cross = self._speed, self._cross
        cfg = self.cfg
        d = min(max(v * cfg.lookahead_time_s, cfg.lookahead_min_m), cfg.lookahead_max_m)
        theta = wrap_angle(psi - tangent)
        cos_t, sin_t = math.cos(theta), math.sin(theta)
        stretch = 1.0 - kappa * cross
        s_dot = v * cos_t / (stretch if stretch > MIN_STRETCH else MIN_STRETCH)
        e_dot = v * sin_t
        self._cross_rate, self._along_rate = e_dot, s_dot
        # the line of sight aims off the line by the integral of the cross-track too
        # (integral line of sight): a rover that drifts sideways at a steady heading (a
        # steering channel held off centre, a side slope) is brought back onto the line
        ki = self._integral_rate
        integrating = self._integrating(cross)
        aimed = cross + ki * self._integral_m
        aimed_rate = e_dot + (ki * cross if integrating else 0.0)
        denom = d * d + aimed * aimed
        desired = tangent - math.atan(aimed / d)
        desired_rate = kappa * s_dot - d * aimed_rate / denom
        e_ddot = v * cos_t * (rate - kappa * s_dot) + (ki * e_dot if integrating else 0.0)
        desired_accel = -d * e_ddot / denom + 2.0 * aimed * d * aimed_rate * aimed_rate / (
            denom * denom
        )
        self._integrate_cross_track(cross, integrating, d, dt_s)
        accel = (
            self._wn2 * wrap_angle(desired - psi)
            + self._two_zeta_wn * (desired_rate - rate)
            + desired_accel
        )
        limit = self._turn_accel_limit
        accel = -limit if accel < -limit else limit if accel > limit else accel
        offset = (accel + self._ref_two_zeta_wn * rate) / self._ref_wn2
        offset = (
            -MAX_COMMAND_OFFSET_RAD
            if offset < -MAX_COMMAND_OFFSET_RAD
            else MAX_COMMAND_OFFSET_RAD
            if offset > MAX_COMMAND_OFFSET_RAD
            else offset
        )
        command = wrap_angle(psi + offset)
        ref.advance(command, dt_s)
        self.curvature_1_m = kappa
        self.desired_heading_rad = wrap_angle(desired)
        self.lookahead_m = d
        self.target = self._point_at(self.progress_m + d)
        return command


def make_follower(
    path: Path,
    cfg: GuidanceConfig,
    reference: ReferenceConfig,
    pure_pursuit_lookahead_m: float = 2.0,
) -> PathFollower:
    """The follower ``cfg.law`` names, for ``path`` as it is (fillet it first)."""
    if cfg.law is GuidanceLaw.PURE_PURSUIT:
        return PathFollower(
            path, pure_pursuit_lookahead_m, stop_distance_m=cfg.pure_pursuit_stop_distance_m
        )
    return LineOfSightFollower(path, cfg, reference)
