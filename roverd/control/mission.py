"""Where a mission stands: the leg, the distance and the time to go along a path."""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Sequence

from roverd.control.guidance import LineOfSightFollower, Path, PathFollower


class MissionClock:
    """A path's cumulative lengths and times, to read progress against (built once a path,
    with its follower, where the upload is parsed).

    ``path`` is the path driven (line of sight's is filleted and densified); the
    segment reported is the uploaded ``waypoints``' leg at the same share of the way,
    and the time to go is the speed profile's (``vertex_speeds``) where there is one,
    else the segments' speeds.
    """

    def __init__(
        self,
        path: Path,
        waypoints: Sequence[Sequence[float]] = (),
        vertex_speeds: list[float] | None = None,
    ) -> None:
        self.path = path
        lengths = [float(x) for x in path.segment_lengths_m]
        self.cum = _cumulative(lengths)
        self.speeds = [float(v) for v in path.speeds_m_s]
        self.vertex_speeds = vertex_speeds
        legs = [math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(waypoints)]
        self.legs_cum = _cumulative(legs) if legs and sum(legs) > 0 else self.cum
        # time from each vertex to the end (inf: a speed of 0 on the way)
        self.rest_s = [0.0] * (len(lengths) + 1)
        for i in range(len(lengths) - 1, -1, -1):
            self.rest_s[i] = self.rest_s[i + 1] + self._segment_time(i, lengths[i])

    def _segment_time(self, i: int, length: float) -> float:
        if self.vertex_speeds is not None:  # constant acceleration between the vertices
            mean = 0.5 * (self.vertex_speeds[i] + self.vertex_speeds[i + 1])
            return length / mean if mean > 0 else (0.0 if length == 0 else math.inf)
        speed = self.speeds[i]
        return length / speed if speed > 0 else (0.0 if length == 0 else math.inf)

    def at(self, progress_m: float) -> tuple[int, float, float | None]:
        """(waypoint leg, distance to go [m], time to go [s] or None) at ``progress_m``."""
        cum = self.cum
        last = len(cum) - 2
        segment = min(max(bisect.bisect_right(cum, progress_m) - 1, 0), last)
        to_go = max(0.0, cum[-1] - progress_m)
        ahead = max(0.0, cum[segment + 1] - progress_m)
        if self.vertex_speeds is not None:
            v0, v1 = self.vertex_speeds[segment], self.vertex_speeds[segment + 1]
            length = cum[segment + 1] - cum[segment]
            frac = 1.0 - ahead / length if length > 0 else 1.0
            here_v = math.sqrt(max(v0 * v0 + frac * (v1 * v1 - v0 * v0), 0.0))
            mean = 0.5 * (here_v + v1)
            here = ahead / mean if mean > 0 else (0.0 if ahead == 0 else math.inf)
        else:
            speed = self.speeds[segment]
            here = ahead / speed if speed > 0 else (0.0 if ahead == 0 else math.inf)
        eta = here + self.rest_s[segment + 1]
        legs = self.legs_cum
        share = progress_m / cum[-1] if cum[-1] > 0 else 0.0
        leg = min(max(bisect.bisect_right(legs, share * legs[-1]) - 1, 0), len(legs) - 2)
        return leg, to_go, (eta if math.isfinite(eta) else None)


def _cumulative(lengths: Sequence[float]) -> list[float]:
    out = [0.0]
    for length in lengths:
        out.append(out[-1] + length)
    return out


def mission_clock(follower: PathFollower, waypoints: Sequence[Sequence[float]]) -> MissionClock:
    """The clock of ``follower``'s path, its legs those of the uploaded ``waypoints`` and
    its times the speed profile's where the follower has one."""
    speeds = (
        [float(v) for v in follower.profile.speed_m_s]
        if isinstance(follower, LineOfSightFollower)
        else None
    )
    return MissionClock(follower.path, waypoints, speeds)
