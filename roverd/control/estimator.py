"""Composite adaptation: estimate the plant, not the error.

Two faults the suite cares about are *control-effectiveness* faults: a
doubled mass or one axle's drive lost gives half the acceleration for the
same throttle, a steering linkage at 55% or one axle's steering stuck a
fraction of the yaw acceleration. A fixed-gain loop then tracks every later
change worse, for ever, and an error-driven (direct) law only learns as fast
as the error it sees. So, per channel, this module estimates the plant
itself (an indirect / composite law in the sense of Slotine and Li, Lavretsky):

    x' = b g - k c + d,    g = the model's control term for what was actually
                               applied (Kv u, or Kw V delta), c its damping
                               term (Kdv V, or Kdr r),

``b`` the effectiveness, ``k`` the damping's scale (``(1, 1, 0)``: the model
is right) and ``d`` a disturbance acceleration, and the controller inverts
``b g - k c + d = nu`` instead of ``g - c = nu``.

No derivative of a noisy signal is taken: both sides go through the same
filter ``F(z) = (1 - a) / (z - a)`` (``a = exp(-dt / filter_tau)``), and
since LTI filters commute with differencing, ``F(dx)/dt = b F(g) - k F(c) + d F(1)``
holds exactly for the Euler plant ``x[k+1] - x[k] = dt (b g[k] - k c[k] + d)``. The
regressor is the applied ``(g, c)`` of the tick *before* the one that made the
difference, so the measurement noise of the sample that ``dx`` starts from
(which the feedback put into ``g`` and ``c``) is not in the same product: the
closed-loop least-squares bias that would otherwise push ``b`` up.

The one tick keeps a sample's noise out of its own product, not the filter's memory:
``F(g)`` holds the noise the feedback put into ``g`` some ticks ago, and ``F(dx)`` the
same noise in the difference a tick after it. Cruising, when the regressor is all but
constant and only ``b g - k c + d`` at that point is known, that bias drives the
estimate along the unknown directions. With ``instruments`` (the speed channel) the
update correlates the error with the reference's terms instead, which move with the
regressor and hold no noise: an instrumental-variable estimate (Soderstrom and
Stoica, *System Identification*, ch. 8).

Estimator: a Kalman filter on a random walk of ``theta`` (recursive least
squares whose covariance grows by ``q dt`` each step instead of exponential
forgetting: a friction step under forgetting was explained by a collapse of
``b`` to its bound). ``q`` comes from the configured bandwidths (``d`` may
move faster than ``b`` and ``k``), the sample's variance is the larger of the
configured noise floor and the innovations' running variance (Mehra), the
covariance's trace is bounded (no wind-up while a direction is not excited),
``b`` projected onto ``[b_min, b_max]``, ``k`` onto ``[0, b_max]``
and ``d`` onto ``[-d_max, d_max]``; no update while the caller says the data say nothing
(saturated, standstill, too slow to steer).

Change-gated random walk (``quiet_fraction`` < 1, the speed channel): a random walk at
the bandwidth a fault needs is, on a plant that has not changed, a disturbance observer
that hands the sensor's noise to the actuator and lets the estimate wander at 0.05-1 Hz
(docs/controller.md, "The change-gated random walk"). So the walk runs at
``quiet_fraction`` of its intensity until the innovations say the plant changed -- their
mean, each divided by the sample deviation the update uses (the innovations' running
rms over 10 s, floored by the configured noise), averaged over ``change_window_s``,
beyond ``change_threshold`` -- and then at its whole intensity, back toward the quiet one
with the time constant ``change_hold_s`` once the mean is within half the threshold; at
the change's start the covariance's diagonal is raised back to its initial value on every
learned parameter, so that the change is learned at once (covariance resetting on a
change detector: Goodwin and Sin, *Adaptive Filtering Prediction and Control*, 1984, ch.
3; Astrom and Wittenmark, *Adaptive Control*, ch. 11). The window and the hold count
learning ticks: a saturated or standstill tick says nothing and moves neither. The walk
starts whole (the plant is not yet known), and the start's learning is not a change. A
false alarm costs the walk's whole intensity for a while and a covariance reset, which is
what the estimator without the gate does all the time. Convergence: with ``phi = [F(g),
-F(c), F(1)]`` persistently exciting, the RLS error ``theta~`` decays like
``lambda^k`` (Ioannou and Sun, ch. 4); without it the estimate stays where
the data put it and the bounded covariance caps how fast noise can move it.

The yaw channel learns ``b`` and ``d`` only (``estimate_yaw_damping``, off by
default): there ``b`` and ``k`` are nearly collinear in the data (a steady turn
gives only their ratio, ``r = b Kw V delta / (k Kdr)``) and their common scale
comes from the transients alone, where the Euler model and the regressor's tick
of delay are most wrong. On a crisp rover that scale is biased low: a MuJoCo
rover with a 0.02 s steering servo (``Kdr`` 39, ``Kdr dt`` 0.39) settled at ``b =
k = 0.46`` unfaulted, and the inversion's doubled gain chattered. The faults the
yaw estimator is for (a weak linkage, an axle's steering stuck) scale ``b``; a
change of yaw damping is left to ``d`` and the network.

Gyro bias (the yaw channel): a rate-sensor bias ``beta`` shifts ``c`` by
``Kdr beta`` and leaves ``dr`` unchanged, so ``d`` would learn ``k Kdr
beta`` and the inversion would hold ``r_measured = r_ref`` -- a true turn rate
of ``-beta`` that the heading integral must fight. :class:`GyroBiasObserver`
removes ``beta`` at its cause: the INS heading is not biased and ``psi' =
r``, so the second-order observer ``psi^' = r_m - beta^ + l1 e``, ``beta^' =
-l2 e`` (``e = wrap(psi - psi^)``) has the error dynamics ``s^2 + l1 s +
l2`` (both roots at ``-bandwidth``) and ``beta^ -> beta``.

Plain floats: a 3x3 covariance in numpy would cost more than its arithmetic.
"""

from __future__ import annotations

import math
from typing import Final

from roverd.control.delay import DelaySearch
from roverd.control.mathutil import wrap_angle

__all__ = ["EffectivenessEstimator", "GyroBiasObserver"]

# of the innovations' running variance (Mehra's adaptive filter)
NOISE_TIME_CONSTANT_S: Final = 10.0
# a white noise's second difference has the deviation sqrt(6) sigma, and the median of a
# normal's absolute value is 0.67449 of its deviation (roverd.sim.sysid.sensor_noise, the
# offline estimate, divides by the same)
SECOND_DIFFERENCE_MEDIAN: Final = 0.6744897501960817 * math.sqrt(6.0)
# of the running median of the second difference (the sensor noise's estimate)
SENSOR_NOISE_TIME_CONSTANT_S: Final = 5.0


class EffectivenessEstimator:
    """Random-walk Kalman (RLS) estimate of ``theta = (b, k, d)`` in ``x' = b g - k c + d``.

    ``g`` is the model's control term (``Kv u`` or ``Kw V delta``), ``c`` its
    damping term (``Kdv V`` or ``Kdr r``): ``b`` scales the control
    effectiveness (mass, a lost drive, a weak linkage), ``k`` the damping (a
    drag or friction that is not the model's), ``d`` is a constant
    acceleration. ``(1, 1, 0)`` is the model.
    """

    def __init__(
        self,
        *,
        filter_tau_s: float,
        gain_bandwidth_rad_s: float,
        disturbance_bandwidth_rad_s: float,
        noise_density: float,
        b_bounds: tuple[float, float],
        d_limit: float,
        covariance_limit: float,
        initial_covariance: float = 0.01,
        sign: float = 1.0,
        learn_damping: bool = True,
        reference_noise: float = 0.0,
        max_filter_tau_s: float = 0.0,
        max_delay_s: float = 0.0,
        instruments: bool = False,
        quiet_fraction: float = 1.0,
        change_threshold: float = 0.3,
        change_window_s: float = 1.0,
        change_hold_s: float = 20.0,
    ) -> None:
        """``learn_damping`` False: ``k`` stays the model's 1 (its variance is zero and has
        no random walk), and only ``b`` and ``d`` are learned.

        ``max_delay_s`` > 0: a :class:`DelaySearch` of the control term's transport delay,
        up to that long; the regressor is the control term that many ticks back.

        ``instruments``: the update correlates the error with the *reference's* terms
        (what :meth:`applied` is given as ``control_ref`` and ``damping_ref``, filtered
        alike) instead of the regressor's: an instrumental-variable estimate. In the
        closed loop the applied terms carry the sensor's noise that the feedback and the
        measured damping put in them, and the filter's memory pairs it with the same
        noise in the differenced signal: a bias, which with the regressor near constant
        (cruising) drove the estimate along the unexcited directions all run. The
        reference holds no noise.

        ``reference_noise`` > 0: the sensor's white-noise deviation at which
        ``filter_tau_s`` holds. The noise is measured online (the running median
        of the signal's second difference) and the filter lengthens as its square,
        up to ``max_filter_tau_s``, so that the noise the estimate hands back to the
        controlled signal stays what it is at the reference (see :meth:`filter_tau_s`).

        ``quiet_fraction`` < 1: the random walk's intensity while no change is seen
        (the module's docstring, "Change-gated random walk"); ``change_threshold`` the
        innovations' normalised mean over ``change_window_s`` that is a change; the walk
        is whole while it lasts, then decays back with the time constant
        ``change_hold_s``. 1: the walk always whole.
        """
        self._sign = sign  # -1 only in tests: the wrong sign must be seen to fail
        self._tau0 = self._tau = filter_tau_s
        self._sigma0 = reference_noise
        self._tau_max = max(max_filter_tau_s, filter_tau_s)
        self._d2_floor = reference_noise * SECOND_DIFFERENCE_MEDIAN  # the reference's median
        self._noise_step = 0.0  # the median's log step a tick (from dt, in _set_dt)
        # random-walk intensities from the bandwidths: omega = sqrt(q / r) for unit regressors
        qg = gain_bandwidth_rad_s**2 * noise_density
        self._q = (qg, qg if learn_damping else 0.0, disturbance_bandwidth_rad_s**2 * noise_density)
        self._learn_damping = learn_damping
        self._r_density = noise_density
        self._b_lo, self._b_hi = b_bounds
        self._k_hi = b_bounds[1]
        self._d_limit = d_limit
        self._p_limit = covariance_limit
        self._p0 = initial_covariance
        self._instruments = instruments
        self._quiet = min(1.0, max(0.0, quiet_fraction))
        self._change_threshold = change_threshold
        self._change_window_s = change_window_s
        self._change_hold_s = change_hold_s
        self._window_alpha = 0.0  # of the innovations' mean a tick (from dt, in _set_dt)
        self._hold_decay = 1.0
        self.changes = 0  # changes detected since the start (not reset: a count for the log)
        self._search: DelaySearch | None = (
            DelaySearch(max_delay_s, b_bounds) if max_delay_s > 0.0 else None
        )
        self._dt = -1.0
        self._a = 0.0
        self._r = 1.0
        self.reset()

    def reset(self) -> None:
        """Back to the model (``b = k = 1, d = 0``), nothing filtered."""
        self.theta = [1.0, 1.0, 0.0]
        p0 = self._p0
        pk = p0 if self._learn_damping else 0.0
        self._p = [[p0, 0.0, 0.0], [0.0, pk, 0.0], [0.0, 0.0, p0]]
        self._x_prev: float | None = None
        self._u_prev = (0.0, 0.0)  # (g, c) applied at the last tick
        self._u_prev2 = (0.0, 0.0)  # the tick before
        self._ref_prev = (0.0, 0.0)  # the reference's (g, c) at the last tick (instruments)
        self._ref_prev2 = (0.0, 0.0)
        self._z = [0.0, 0.0, 0.0]  # F(g_ref), F(-c_ref), F(1): the instruments
        self._y = 0.0  # F(dx / dt)
        self._phi = [0.0, 0.0, 0.0]  # F(g), F(-c), F(1) of the delayed regressor
        self._g_filtered = 0.0  # F(g) of the model's tick (with a search, beside phi's)
        self.residual = 0.0
        self.noise_var = 0.0  # running mean of the squared innovation
        self._innovation_mean = 0.0  # normalised, over change_window_s
        self._alert = 1.0  # the random walk's whole intensity: 1 just after a change
        self._in_change = False  # the mean beyond the threshold, not yet back within half
        self._armed = False  # the start's hold is over: a change can be told from it
        self._x_prev2: float | None = None
        # running median of |second difference|, started at the reference noise's
        self._d2_median = self._d2_floor
        if self._search is not None:
            self._search.reset()
        if self._sigma0 > 0.0:
            self._tau = self._tau0
            self._dt = -1.0  # the filter's coefficient is computed anew

    @property
    def sensor_noise(self) -> float:
        """The white-noise deviation of the observed signal as measured, floored at the
        reference (0: not measured): a quieter sensor keeps the reference's filter."""
        return self._d2_median / SECOND_DIFFERENCE_MEDIAN

    @property
    def filter_tau_s(self) -> float:
        """The filter's time constant now.

        A white noise ``sigma`` differenced at ``dt`` and filtered at ``tau`` has the
        deviation about ``sigma / tau`` (for ``tau >> dt``), and ``d`` follows it onto
        the actuator; the plant integrates that back, so in the controlled signal it
        is roughly the noise low-passed at ``1 / tau``, deviation ``sigma sqrt(dt / 2
        tau)``. At ``tau = tau0 (sigma / sigma0)^2`` that stays what it is at the
        reference; what the estimate gives up is the speed at which it follows a
        change.
        """
        return self._tau

    @property
    def delay_s(self) -> float:
        """The control term's transport delay the search found, beyond the model's one
        tick (0 without a search)."""
        return self._search.delay_s if self._search is not None else 0.0

    @property
    def b(self) -> float:
        return self.theta[0]

    @property
    def k(self) -> float:
        return self.theta[1]

    @property
    def d(self) -> float:
        return self.theta[2]

    def _set_dt(self, dt_s: float) -> None:
        self._dt = dt_s
        self._a = math.exp(-dt_s / self._tau)
        self._r = self._r_density / dt_s  # a sample's variance from the noise density
        self._r_alpha = min(1.0, dt_s / NOISE_TIME_CONSTANT_S)
        self._noise_step = dt_s / SENSOR_NOISE_TIME_CONSTANT_S
        self._window_alpha = min(1.0, dt_s / self._change_window_s)
        self._hold_decay = math.exp(-dt_s / self._change_hold_s)

    def observe(self, x: float, dt_s: float, learn: bool) -> bool:
        """Filter the new sample ``x``; one RLS step when ``learn``. Returns whether it learned.

        Call before :meth:`applied` of this tick: the difference ``x - x_prev``
        was made by what was applied at the previous tick; the regressor is
        the tick before that (see the module's docstring).
        """
        if dt_s != self._dt:
            self._set_dt(dt_s)
        search = self._search
        if self._x_prev is None:
            self._x_prev = x
            return False
        x_prev = self._x_prev
        dx = x - x_prev
        if self._sigma0 > 0.0:
            self._track_noise(x, x_prev, dt_s)
        self._x_prev2 = x_prev
        self._x_prev = x
        a = self._a
        w = 1.0 - a
        g, c = self._u_prev2
        phi = self._phi
        if search is None:
            phi[0] = a * phi[0] + w * g
        else:
            self._g_filtered = g_filtered = a * self._g_filtered + w * g
            phi[0] = search.regressor(g_filtered, dt_s)
        phi[1] = a * phi[1] - w * c
        phi[2] = a * phi[2] + w
        if self._instruments:
            z = self._z
            g_ref, c_ref = self._ref_prev2
            z[0] = a * z[0] + w * g_ref
            z[1] = a * z[1] - w * c_ref
            z[2] = phi[2]
        self._y = a * self._y + w * dx / dt_s
        if not learn:
            return False
        if search is not None:
            th = self.theta
            if search.weigh(self._y - th[1] * phi[1] - th[2] * phi[2], dt_s):
                phi[0] = search.in_use
        return self._rls(phi, self._y)

    def _track_noise(self, x: float, x_prev: float, dt_s: float) -> None:
        # the median by stochastic approximation, in log steps: up when above, down when
        # below, so it settles where half the samples are above (robust to manoeuvres,
        # whose second difference at the loop's rate is a fraction of the noise's)
        x_prev2 = self._x_prev2
        if x_prev2 is None:
            return
        d2 = abs(x - 2.0 * x_prev + x_prev2)
        if not math.isfinite(d2):
            return
        step = self._noise_step
        m = self._d2_median
        m = m * (1.0 + step) if d2 > m else m * (1.0 - step)
        floor = self._d2_floor
        self._d2_median = m = floor if m < floor else m
        ratio = m / floor
        tau = self._tau0 * ratio * ratio
        tau = self._tau_max if tau > self._tau_max else tau
        if abs(tau - self._tau) > 0.01 * self._tau:
            self._tau = tau
            self._a = math.exp(-dt_s / tau)

    def applied(
        self,
        control_term: float,
        damping_term: float,
        control_ref: float = 0.0,
        damping_ref: float = 0.0,
    ) -> None:
        """The model's control and damping terms of what was applied this tick, and (for
        ``instruments``) of what the reference asked for."""
        self._u_prev2 = self._u_prev
        self._u_prev = (control_term, damping_term)
        self._ref_prev2 = self._ref_prev
        self._ref_prev = (control_ref, damping_ref)

    def _rls(self, phi: list[float], y: float) -> bool:
        # Written out on floats (the step budget): the same operations in the same order
        # as loops over the rows would do, so the same bits. The covariance is
        # kept whole, not as its upper triangle: ``p - gain pf^T`` is symmetric only up to
        # rounding, and the triangle would round differently.
        (p00, p01, p02), (p10, p11, p12), (p20, p21, p22) = self._p
        dt = self._dt
        q0, q1, q2 = self._q
        quiet = self._quiet
        if quiet < 1.0:
            walk = dt * (quiet + (1.0 - quiet) * self._alert)
            self._alert *= self._hold_decay
        else:
            walk = dt
        p00 += q0 * walk  # the random walk: what may have changed since
        p11 += q1 * walk
        p22 += q2 * walk
        f0, f1, f2 = phi
        # the sample's variance: the configured floor, or what the innovations measure
        r = self._r if self.noise_var < self._r else self.noise_var
        if self._instruments:
            # IV: gain P z / (r + phi^T P z), covariance P - P z (P^T phi)^T / (...)
            z0, z1, z2 = self._z
            pz0 = p00 * z0 + p01 * z1 + p02 * z2
            pz1 = p10 * z0 + p11 * z1 + p12 * z2
            pz2 = p20 * z0 + p21 * z1 + p22 * z2
            denom = r + f0 * pz0 + f1 * pz1 + f2 * pz2
            if not denom > 0.5 * r:  # phi and z at odds: no information, no update
                self._p = [[p00, p01, p02], [p10, p11, p12], [p20, p21, p22]]
                return False
            # phi^T P (the IV recursion's P is not symmetric)
            pf0 = p00 * f0 + p10 * f1 + p20 * f2
            pf1 = p01 * f0 + p11 * f1 + p21 * f2
            pf2 = p02 * f0 + p12 * f1 + p22 * f2
            g0, g1, g2 = pz0 / denom, pz1 / denom, pz2 / denom
        else:
            pf0 = p00 * f0 + p01 * f1 + p02 * f2
            pf1 = p10 * f0 + p11 * f1 + p12 * f2
            pf2 = p20 * f0 + p21 * f1 + p22 * f2
            denom = r + f0 * pf0 + f1 * pf1 + f2 * pf2
            g0, g1, g2 = pf0 / denom, pf1 / denom, pf2 / denom
        th0, th1, th2 = self.theta
        err = self._sign * (y - (th0 * f0 + th1 * f1 + th2 * f2))
        isfinite = math.isfinite
        if isfinite(err):
            self.noise_var += self._r_alpha * (err * err - self.noise_var)
        b_lo, b_hi, d_lim = self._b_lo, self._b_hi, self._d_limit
        b = th0 + g0 * err
        b = b_lo if b < b_lo else b_hi if b > b_hi else b
        k = th1 + g1 * err
        k = 0.0 if k < 0.0 else self._k_hi if k > self._k_hi else k
        d = th2 + g2 * err
        d = -d_lim if d < -d_lim else d_lim if d > d_lim else d
        n00, n01, n02 = p00 - g0 * pf0, p01 - g0 * pf1, p02 - g0 * pf2
        n10, n11, n12 = p10 - g1 * pf0, p11 - g1 * pf1, p12 - g1 * pf2
        n20, n21, n22 = p20 - g2 * pf0, p21 - g2 * pf1, p22 - g2 * pf2
        trace = n00 + n11 + n22
        finite = isfinite(b) and isfinite(k) and isfinite(d) and isfinite(trace)
        if not finite or trace <= 0.0:
            # absurd data must not poison the estimate; the random walk's growth stays
            self._p = [[p00, p01, p02], [p10, p11, p12], [p20, p21, p22]]
            return False
        if trace > self._p_limit:
            s = self._p_limit / trace
            n00, n01, n02 = n00 * s, n01 * s, n02 * s
            n10, n11, n12 = n10 * s, n11 * s, n12 * s
            n20, n21, n22 = n20 * s, n21 * s, n22 * s
        if quiet < 1.0 and self._changed(err / math.sqrt(r)):
            # covariance resetting: what changed is learned at once (a larger diagonal
            # keeps the covariance positive definite)
            p0 = self._p0
            n00 = p0 if n00 < p0 else n00
            if self._learn_damping:
                n11 = p0 if n11 < p0 else n11
            n22 = p0 if n22 < p0 else n22
        self._p = [[n00, n01, n02], [n10, n11, n12], [n20, n21, n22]]
        self.theta = [b, k, d]
        self.residual = err
        return True

    def _changed(self, z: float) -> bool:
        """One normalised innovation into the change detector; whether a change starts.

        A change starts when the mean passes the threshold and lasts until it is back
        within half of it (a mean that hovers at the threshold is one change, not many);
        the walk stays whole while it lasts. Until the start's hold has decayed to half
        with the mean within the threshold, the start's own learning is not a change: a
        mean beyond it holds the walk whole as a change would, uncounted, unreset.
        """
        m = self._innovation_mean + self._window_alpha * (z - self._innovation_mean)
        self._innovation_mean = m
        threshold = self._change_threshold
        if self._in_change:
            if -0.5 * threshold < m < 0.5 * threshold:
                self._in_change = False
            else:
                self._alert = 1.0
            return False
        if -threshold <= m <= threshold:
            if not self._armed:
                self._armed = self._alert < 0.5
            return False
        if not self._armed:
            self._alert = 1.0  # the start's learning goes on
            return False
        self._in_change = True
        self._alert = 1.0
        self.changes += 1
        return True

    def control_term_for(self, nu: float, damping_term: float) -> float:
        """The model control term ``g`` to ask for so that ``b g - k c + d = nu``."""
        th = self.theta
        return (nu - th[2] + th[1] * damping_term) / th[0]


class GyroBiasObserver:
    """Heading-aided estimate of a constant rate-sensor bias (both poles at ``-bandwidth``)."""

    def __init__(self, bandwidth_rad_s: float, bias_limit_rad_s: float) -> None:
        self._l1 = 2.0 * bandwidth_rad_s
        self._l2 = bandwidth_rad_s * bandwidth_rad_s
        self._limit = bias_limit_rad_s
        self.reset()

    def reset(self) -> None:
        self.bias_rad_s = 0.0
        self._heading: float | None = None

    def update(self, heading_rad: float, yaw_rate_rad_s: float, dt_s: float) -> float:
        """One step with the measured heading and yaw rate; returns the bias estimate."""
        if self._heading is None:
            self._heading = heading_rad
            return self.bias_rad_s
        e = wrap_angle(heading_rad - self._heading)
        # semi-implicit Euler of the observer: the bias first, then the heading with it
        bias, limit = self.bias_rad_s - self._l2 * e * dt_s, self._limit
        self.bias_rad_s = bias = -limit if bias < -limit else limit if bias > limit else bias
        self._heading = wrap_angle(self._heading + (yaw_rate_rad_s - bias + self._l1 * e) * dt_s)
        return bias
