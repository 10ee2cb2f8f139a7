"""The cadence the reference carries, for the simulated driver's motion-against-torque model
(:class:`DriverCadence`, a part of :class:`orthosis_ros.nodes.sim_driver.SimDriver`).

With a phase estimator the gait-phase node publishes, each tick, ``gait/estimate`` and the
reference time-scaled to the estimated cadence (``gait/reference``, the same stamp). The driver
reads the cadence from the estimate, as the dynamics node's time-scaled feed-forward does, and
hands the guard its ratio to the table's, ``gamma = cadence_hz * cycle_time_s``: the guard's
rows are then the gait time-scaled by it and its bound widened by the model's phase sensitivity
(:func:`orthosis_ros.control.drive.knee_model`). No estimate, one older than the guard's stale
limit, or a cadence that is not finite or outside ``[0, MAX_TIME_SCALE]``: None, the table's
own clock (the rows unscaled and no widening: the strict side).

The estimate's cadence is uncertain, most after the wearer changes pace (the estimate lags).
The EKF publishes its own standard deviation of the cadence (``cadence_sigma_hz``,
``sqrt(P[1, 1])``); the guard is handed ``u = CADENCE_SIGMAS x sigma x cycle_time_s``, the
span of time scales the wearer may be at, and widens its bound by the model's error over it
(:func:`orthosis_ros.control.drive.knee_model`, "The cadence's uncertainty"). An estimate
without one (another estimator, NaN): no uncertainty, the bound as before.

The estimate's phase is uncertain too: the EKF publishes ``phase_sigma`` (``sqrt(P[0, 0])``,
cycles) and the guard is handed ``PHASE_SIGMAS x sigma`` in ticks of its table. Where the
judged rows change (a contact switch, the front toe taking the root) the wearer may be on the
other side of the change that far from the reference's tick; the guard's model judges no knee
within that span of a change (:func:`orthosis_ros.control.drive.knee_model`, "The change of
the judged rows"). None given: the phase within half a tick, as before.
"""

from __future__ import annotations

import math
import time

from std_msgs.msg import Float64MultiArray

from ..ros import topics

__all__ = ["DriverCadence", "MAX_TIME_SCALE", "CADENCE_SIGMAS", "PHASE_SIGMAS"]

#: the largest cadence over the nominal the guard's model takes from an estimate (the
#: simulated wearer's cadence schedule allows up to 3)
MAX_TIME_SCALE = 3.0
#: the cadence's uncertainty handed to the guard, in the estimate's standard deviations: 3 (a
#: Gaussian's 99.7 %); the EKF's error on the simulated wearer through a 15 % step stayed
#: within 1.7 of them (README, "The cadence's uncertainty")
CADENCE_SIGMAS = 3.0
#: the phase's uncertainty handed to the guard, in the estimate's standard deviations: 3, as
#: the cadence's; the EKF's phase error on the simulated wearer through a 15 % step stayed
#: within 1.4 of them (README, "The change of the judged rows")
PHASE_SIGMAS = 3.0


class DriverCadence:
    """``gait/estimate``'s cadence as the guard's time scale (a mixin over the driver's
    ``gait`` and ``guard``)."""

    est_scale: float | None = None
    est_sigma: float | None = None  # the time scale's standard deviation, if given
    est_phase_sigma: float | None = None  # the phase's (cycles), if given
    est_at_s = -math.inf

    def estimate_subscription(self):
        """Subscribe to ``gait/estimate`` (forgetting any earlier estimate)."""
        self.est_scale, self.est_sigma, self.est_at_s = None, None, -math.inf
        self.est_phase_sigma = None
        return self.create_subscription(Float64MultiArray, topics.GAIT_ESTIMATE,
                                        self._on_estimate, 10)

    def _on_estimate(self, msg: Float64MultiArray) -> None:
        d = msg.data
        gamma = float(d[2]) * self.gait.cycle_time_s if len(d) >= 3 else math.nan
        ok = math.isfinite(gamma) and 0.0 <= gamma <= MAX_TIME_SCALE
        sigma = float(d[7]) * self.gait.cycle_time_s if len(d) >= 8 else math.nan
        self.est_sigma = sigma if ok and math.isfinite(sigma) and sigma >= 0.0 else None
        phase_sigma = float(d[8]) if len(d) >= 9 else math.nan
        self.est_phase_sigma = (phase_sigma if ok and math.isfinite(phase_sigma)
                                and phase_sigma >= 0.0 else None)
        self.est_scale, self.est_at_s = (gamma if ok else None), time.monotonic()

    def time_scale(self, now_s: float) -> float | None:
        """The guard's time scale at ``now_s`` (monotonic s): the last estimate's, or None."""
        if self.est_scale is None or now_s - self.est_at_s > self.guard.config.stale_s:
            return None
        return self.est_scale

    def time_scale_uncertainty(self, now_s: float) -> float | None:
        """How far the wearer's time scale may be from :meth:`time_scale`'s at ``now_s``:
        :data:`CADENCE_SIGMAS` of the estimate's own standard deviation, or None (none given,
        or no time scale)."""
        if self.est_sigma is None or self.time_scale(now_s) is None:
            return None
        return CADENCE_SIGMAS * self.est_sigma

    def phase_uncertainty_ticks(self, now_s: float, n_ticks: int) -> float | None:
        """How far the wearer's phase may be from the reference's, in ticks of a table of
        ``n_ticks`` per cycle: :data:`PHASE_SIGMAS` of the estimate's own standard deviation,
        or None (none given, or no time scale)."""
        if self.est_phase_sigma is None or self.time_scale(now_s) is None:
            return None
        return PHASE_SIGMAS * self.est_phase_sigma * n_ticks
