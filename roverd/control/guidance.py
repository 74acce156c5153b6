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
from array import array
from dataclasses import replace
from typing import Final

from roverd.control.grip import GripObserver
from roverd.control.mathutil import wrap_angle
from roverd.control.params import GuidanceConfig, GuidanceLaw, ReferenceConfig
from roverd.control.paths import (
    Path,
    PathProfile,
    densify,
    drivable,
    fillet_corners,
    floats,
    grip_levels,
    packed,
    path_profile,
    rounded_rectangle,
    segment_table,
    window_clearances,
)
from roverd.control.reference import HeadingReference, SpeedReference
from roverd.control.types import Command, VehicleState, command_of

# the paths' names, re-exported: a path and its follower are one thing to the callers
__all__ = [
    "LineOfSightFollower",
    "Path",
    "PathFollower",
    "PathProfile",
    "densify",
    "drivable",
    "fillet_corners",
    "make_follower",
    "path_profile",
    "prepare_follower",
    "rounded_rectangle",
    "window_clearances",
]

# the point's distance to the vertex in the window search is grown by 1e-9 of itself:
# the clearances (roverd.control.paths.window_clearances) are rounded down by more
_GROW: Final = 1.0 + 1e-9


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
        table = segment_table(path, search_segments)  # typed: compiled, Any would box
        self._dir_n, self._dir_e, self._inv_length2 = table.dir_n, table.dir_e, table.inv_length2
        self._north, self._east = table.north, table.east
        self._clearances, self._checks = table.clearances, table.checks
        self._speeds_l = table.speeds
        self._cum_list = table.cumulative
        self._reset_progress()

    def reset(self) -> None:
        """Back to the path's start, as made: a follower is built once for its path (off
        the loop's thread) and reset each time the rover enters PATH with it."""
        self._reset_progress()

    def _reset_progress(self) -> None:
        self._seg = 0
        self.cross_track_m = 0.0
        self.progress_m = 0.0
        self.target: tuple[float, float] | None = None  # the point aimed at, for displays
        # the lateral acceleration the speed profile is planned for (line of sight's grip
        # observer lowers it after a slide; inf: pure pursuit plans for none)
        self.lateral_accel_limit_m_s2 = math.inf

    @property
    def slides(self) -> int:
        """Slides seen on this path (line of sight's grip observer; 0 for pure pursuit)."""
        return 0

    @property
    def finished(self) -> bool:
        return self.progress_m >= self._cum_list[-1] - 1e-6

    def _point_at(self, distance_m: float) -> tuple[float, float]:
        """The point ``distance_m`` along the path; past its end, along the last segment."""
        north, east, cum = self._north, self._east, self._cum_list
        total = cum[-1]
        if distance_m >= total:
            n0, e0, n1, e1 = north[-2], east[-2], north[-1], east[-1]
            norm = math.hypot(n1 - n0, e1 - e0)
            extra = distance_m - total
            return (n1 + extra * (n1 - n0) / norm, e1 + extra * (e1 - e0) / norm)
        d = max(distance_m, 0.0)
        i = min(bisect.bisect_right(cum, d) - 1, len(north) - 2)
        seg_len = cum[i + 1] - cum[i]
        frac = 0.0 if seg_len == 0.0 else (d - cum[i]) / seg_len
        n0, e0, n1, e1 = north[i], east[i], north[i + 1], east[i + 1]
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
        north, east = self._north, self._east  # a segment starts at its vertex
        dir_n, dir_e, inv_length2 = self._dir_n, self._dir_e, self._inv_length2
        hi = min(lo + self._search, len(dir_n))
        # grown by 1e-9 of itself: the clearances are rounded down by more than this
        reach = math.hypot(north_m - north[lo], east_m - east[lo]) * _GROW
        clearances, checks = self._clearances, self._checks
        row = lo * checks - 1  # clearances[row + k]: the k-th of the window's
        best_i, best_d2, best_frac, best_on, best_oe = lo, math.inf, 0.0, 0.0, 0.0
        for i in range(lo, hi):
            an, ae = dir_n[i], dir_e[i]
            ap_n = north_m - north[i]
            ap_e = east_m - east[i]
            frac = (ap_n * an + ap_e * ae) * inv_length2[i]
            frac = 0.0 if frac < 0.0 else (1.0 if frac > 1.0 else frac)
            on = ap_n - frac * an
            oe = ap_e - frac * ae
            d2 = on * on + oe * oe
            if d2 < best_d2:  # the first of equal minima, as argmin
                best_i, best_d2, best_frac, best_on, best_oe = i, d2, frac, on, oe
            k = i + 1 - lo
            if k <= checks:
                gap = clearances[row + k] - reach  # the rest of the window is at least this far
                if gap > 0.0 and gap * gap > best_d2:  # false for NaN: the scan goes on
                    break
        # NED: a point to the right of the direction of travel has a positive cross product
        cross = dir_n[best_i] * best_oe - dir_e[best_i] * best_on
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


# (u - heading) of the command is kept within this: the heading reference turns the short
# way to its command, and a larger offset would wrap and turn it the long way round
MAX_COMMAND_OFFSET_RAD: Final = 1.5
MIN_STRETCH: Final = 0.2  # the bound on 1 - curvature x cross-track (inside a tight turn)
FINISH_TOLERANCE_M: Final = 0.05  # the end of a path is reached within this
INTEGRAL_BAND_M: Final = 0.5  # the cross-track is integrated only this near the line
INTEGRAL_ANGLE_RAD: Final = 0.2  # the most the integral may turn the line of sight
MAX_DRIFT_M_S: Final = 0.5  # the observer's sideways drift is bounded by this
# the reference's turn rate is brought back inside the grip's bound at this rate [1/s]
TURN_RATE_BOUND_GAIN: Final = 4.0
MIN_GRIP_SPEED_M_S: Final = 0.1  # below this the grip's turn-rate bound is that at this speed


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
        driven: Path | None = None,
        profile: PathProfile | None = None,
    ) -> None:
        """``driven``, ``profile``: ``path`` densified, and the speed profile of that
        (with ``reference``'s turn-rate limit), when they have been worked out already."""
        driven = densify(path) if driven is None else driven
        super().__init__(driven, search_segments=search_segments)
        self.source = path
        self.cfg = cfg
        if profile is None:
            profile = path_profile(driven, cfg, reference.turn_rate_limit_rad_s)
        self._tangent = floats(profile.eased_tangent_rad)
        self._curvature = floats(profile.eased_curvature_1_m)
        self._speed2 = floats(profile.speed_m_s**2)
        # the squared speeds of the grip levels below the configured one, as packed
        # doubles (a float object a value would be 7 MB a level on a 53 km path), and the
        # profile kept without its numpy copies of them
        self._levels = list(grip_levels(cfg)[: 1 + len(profile.slippery_speed_m_s)])
        self._slippery2: list[array[float]] = [packed(v**2) for v in profile.slippery_speed_m_s]
        self.profile = replace(profile, slippery_speed_m_s=())
        # the level driven's, below the configured one (read only then)
        self._level_speed2: array[float] = self._slippery2[0] if self._slippery2 else array("d")
        self._grip = GripObserver(cfg) if cfg.grip_aware else None
        self._ref = HeadingReference(reference)
        self._speed_ref = SpeedReference(reference)
        self._ref_wn2 = reference.heading_wn_rad_s**2
        self._ref_two_zeta_wn = 2.0 * reference.heading_zeta * reference.heading_wn_rad_s
        self._speed_tau_s = reference.speed_tau_s
        self._turn_accel_limit = reference.turn_accel_limit_rad_s2
        self._wn2 = cfg.heading_wn_rad_s**2
        self._two_zeta_wn = 2.0 * cfg.heading_zeta * cfg.heading_wn_rad_s
        self._filter_dt = -1.0  # the tick period _filter_gain was computed for
        self._filter_gain = 0.0
        self._integral_rate = (
            1.0 / cfg.cross_track_integral_s if cfg.cross_track_integral_s else 0.0
        )
        self._reset_guidance()

    def reset(self) -> None:
        self._reset_progress()
        self._reset_guidance()

    def _reset_guidance(self) -> None:
        # the reference models start again at the rover, on the first follow()
        self._started = False
        self._speed_command = 0.0
        # the observer of (cross-track, progress, speed): see _observe
        self._cross = self._along = self._speed = 0.0
        self._cross_rate = self._along_rate = 0.0
        self._drift = 0.0  # the cross-track's rate beyond the reference's heading [m/s]
        self._integral_m = 0.0  # the cross-track's time integral [m s]
        self.curvature_1_m = 0.0
        self.desired_heading_rad = 0.0
        self.lookahead_m = self.cfg.lookahead_min_m
        self._set_level(0)
        if self._grip is not None:
            self._grip.reset()

    def _set_level(self, level: int) -> None:
        self._level = level
        if level:
            self._level_speed2 = self._slippery2[level - 1]
        self.lateral_accel_limit_m_s2 = self._levels[level]

    @property
    def slides(self) -> int:
        return 0 if self._grip is None else self._grip.slides

    def _observe_grip(self, state: VehicleState, dt_s: float) -> None:
        """The grip observer's tick, and the profile of the grip it plans for."""
        grip = self._grip
        if grip is None:
            return
        error = wrap_angle(self._ref.heading_rad - state.heading_rad)
        planned = grip.update(state.speed_m_s, state.yaw_rate_rad_s, error, dt_s)
        levels = self._levels
        level = 0
        while level < len(levels) - 1 and levels[level] > planned:
            level += 1
        if level != self._level:
            self._set_level(level)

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
            self._observe_grip(state, dt_s)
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
        if self._level:
            table = self._level_speed2
            v0, v1 = table[seg], table[seg + 1]
        else:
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
        if self._level:
            # below the configured level no turn rate that level's profile does not give
            # at this speed (V^2 kappa at most the level, so V r at most the level)
            slow = v if v > MIN_GRIP_SPEED_M_S else MIN_GRIP_SPEED_M_S
            most = self.lateral_accel_limit_m_s2 / slow
            low = (-most - rate) * TURN_RATE_BOUND_GAIN
            high = (most - rate) * TURN_RATE_BOUND_GAIN
            accel = low if accel < low else high if accel > high else accel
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


def prepare_follower(
    path: Path,
    cfg: GuidanceConfig,
    reference: ReferenceConfig,
    pure_pursuit_lookahead_m: float = 2.0,
) -> tuple[PathFollower | None, str]:
    """``path`` (unfilleted) made into the follower ``cfg.law`` names, or why the rover
    cannot drive it: line of sight's filleted and judged on its own speed profile (worked
    out once for both)."""
    if cfg.law is GuidanceLaw.PURE_PURSUIT:
        return make_follower(path, cfg, reference, pure_pursuit_lookahead_m), ""
    path = fillet_corners(path, cfg.corner_radius_m)
    driven = densify(path)
    profile = path_profile(driven, cfg, reference.turn_rate_limit_rad_s)
    if reason := drivable(path, cfg, profile):
        return None, reason
    return LineOfSightFollower(path, cfg, reference, driven=driven, profile=profile), ""
