"""Closed-loop path guidance: position and heading in, speed and heading commands out.

The path is a polyline in the local NED plane with a speed per segment. The
follower keeps its progress along the path (so that a path that crosses
itself is not short-cut), finds the closest point ahead of it, and aims at a
point a lookahead distance further along: the heading command points at that
point (pure pursuit on the heading channel, which is what the inner loop
takes). The speed command is the segment's speed, ramped to zero over the
last ``stop_distance_m`` of the path.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Final

import numpy as np

from roverd.control.mathutil import FloatArray
from roverd.control.types import Command, command_of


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
