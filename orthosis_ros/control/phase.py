"""Gait-phase estimators: phase (0-1), cadence and a confidence from the orthosis's sensors.

Inputs per sample (:class:`PhaseInput`): a timestamp, the thigh IMU's sagittal angle and rate,
and the heel/toe switches. Time comes from the timestamps only (never a sample count): every
estimator integrates over ``t - t_prev``, and a timestamp that does not increase, or a gap
longer than ``max_gap_s``, is a sensor fault.

Estimators, chosen by name (:func:`make_estimator`):

``clock``
    The paper's fixed playback: ``phi = (t - t0) / T_nominal``. It ignores the wearer; the
    baseline the others are measured against. Its confidence is always 1 (it cannot know).
``phase_portrait``
    Quintero, Villarreal & Gregg (2018): the thigh angle ``theta`` and its integral ``Phi``,
    each normalised by the previous stride's range (centre and half range), give a point of
    the phase portrait whose polar angle ``atan2(Phi_n, theta_n)`` advances with the gait
    phase. The reference gait's own portrait maps that point to a gait phase: the phase is
    the one whose reference point is nearest to the measured one, searched around the
    predicted phase. For a circular portrait (a sinusoidal thigh) this is exactly the atan2
    of the paper; for a thigh trajectory with a reversal in stance, as the configured gait
    has, the local search keeps the map one-to-one where the polar angle turns back. The
    integral is re-anchored and the normalisation renewed at every right heel strike.
``ekf``
    An extended Kalman filter on ``[phi, phi']`` with the reference thigh trajectory as the
    measurement model, ``theta = theta_ref(phi)``, ``theta' = theta_ref'(phi) phi'``, and each
    right heel strike as a measurement of the phase itself.
``adaptive_oscillator``
    After Ronsse et al. (2011): an adaptive frequency oscillator learns the thigh signal's
    Fourier series while its phase and frequency lock to it (the harmonics on one phase; see
    :class:`AdaptiveOscillatorEstimator` for the equations and why). It starts on the
    reference's series, so its phase is the gait phase; heel strikes trim an offset.

Confidence (0-1), the smallest of: a fault term (0 on a non-finite or implausible input, a
timestamp that does not increase or jumps; back to 1 over ``fault_recovery_s`` of good
samples), a motion term (0 when standing: the low-passed thigh rate's peak, held with a decay
time of ``still_hold`` of the estimated stride time, below ``still_share`` of the same peak of
the rate the estimate predicts and below ``still_stride_share`` of the peak over about the
last stride, so that the turning points of a slow stride, where the first two are small, do
not count (the held peak there stays near a third of the stride's); or the cadence below
``min_rate_factor`` of nominal, or no heel strike for 1.6 strides), a fit term (how far the thigh is from what the estimate predicts: a
stumble), a phase-jump term (a heel strike far from where the estimate had it), and a start-up
term (0 until the first heel strikes have calibrated the estimate). Pure numpy, no rclpy.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .phase_base import (_TAU, EstimatorConfig, PhaseEstimate, PhaseEstimator, PhaseInput,
                         ThighReference, _wrap)

__all__ = [
    "ESTIMATORS",
    "PhaseInput",
    "PhaseEstimate",
    "ThighReference",
    "EstimatorConfig",
    "PhaseEstimator",
    "ClockEstimator",
    "PhasePortraitEstimator",
    "PhaseEKF",
    "AdaptiveOscillatorEstimator",
    "make_estimator",
]

ESTIMATORS: tuple[str, ...] = ("clock", "phase_portrait", "ekf", "adaptive_oscillator")
class ClockEstimator(PhaseEstimator):
    """The paper's fixed playback: the phase advances at the nominal rate from the first
    sample (``phase0`` there); the sensors are ignored, the confidence is 1."""

    name = "clock"

    def __init__(self, reference: ThighReference, config: EstimatorConfig | None = None,
                 phase0: float = 0.0) -> None:
        self.phase0 = float(phase0)
        super().__init__(reference, config)

    def reset(self) -> None:
        super().reset()
        self.t0: float | None = None

    def update(self, x: PhaseInput) -> PhaseEstimate:
        if self.t0 is None:
            self.t0 = x.t_s
        self.phase = self.phase0 + (x.t_s - self.t0) * self.ref.nominal_rate_hz
        self.last = PhaseEstimate(x.t_s, self.phase % 1.0, self.ref.nominal_rate_hz, 1.0)
        return self.last


class PhasePortraitEstimator(PhaseEstimator):
    """Thigh phase portrait (Quintero et al. 2018) with heel-strike resets; see module notes.

    Until the first right heel strike the estimate only runs at the nominal cadence (its
    confidence is 0): the strike anchors the integral and the phase. After it, the portrait
    phase ``phi_m`` drives a second-order phase-locked loop,
    ``phi' = phi'_est + 2 zeta w_n e``, ``phi'_est' = w_n^2 e`` with ``e = phi_m - phi``, and
    each stride's duration (heel strike to heel strike) pulls the cadence towards
    ``1 / duration``.

    Parameters
    ----------
    search_window : half width (cycles) of the search around the predicted phase.
    natural_frequency_rad_s, damping : the loop's ``w_n`` and ``zeta``.
    stride_gain : share of the stride-duration cadence taken at each heel strike.
    """

    name = "phase_portrait"

    def __init__(self, reference: ThighReference, config: EstimatorConfig | None = None,
                 search_window: float = 0.12, natural_frequency_rad_s: float = 1.5,
                 damping: float = 1.0, stride_gain: float = 0.5) -> None:
        self.window = float(search_window)
        self.wn = float(natural_frequency_rad_s)
        self.zeta = float(damping)
        self.stride_gain = float(stride_gain)
        super().__init__(reference, config)

    def reset(self) -> None:
        super().reset()
        ref = self.ref
        self.centre = ref.mean  # integrand centre: the last stride's mean angle
        self.mid, self.half = ref.mid, ref.half
        period = 1.0 / ref.nominal_rate_hz
        self.i_mid, self.i_half = ref.integral_mid * period, ref.integral_half * period
        self.integral = 0.0  # rad s
        self.locked = False
        self._stride = _StrideStats()
        self._stride_t0: float | None = None

    def _portrait_phase(self, theta: float, predicted: float) -> float:
        ref = self.ref
        px = (theta - self.mid) / self.half
        py = (self.integral - self.i_mid) / self.i_half
        n = ref.n
        c = int(round((predicted % 1.0) * n))
        h = int(math.ceil(self.window * n))
        idx = np.arange(c - h, c + h + 1) % n
        d = (ref.portrait_x[idx] - px) ** 2 + (ref.portrait_y[idx] - py) ** 2
        j = int(np.argmin(d))
        k = int(idx[j])
        # refine between the neighbours by a parabola through the three distances
        dm = (ref.portrait_x[(k - 1) % n] - px) ** 2 + (ref.portrait_y[(k - 1) % n] - py) ** 2
        dp = (ref.portrait_x[(k + 1) % n] - px) ** 2 + (ref.portrait_y[(k + 1) % n] - py) ** 2
        den = dm - 2 * d[j] + dp
        off = 0.5 * (dm - dp) / den if den > 1e-15 else 0.0
        return (k + max(-0.5, min(0.5, off))) / n

    def _heel_strike(self, x: PhaseInput) -> None:
        st = self._stride
        if self._stride_t0 is not None and st.n > 10:
            duration = x.t_s - self._stride_t0
            self.centre = st.mean()
            self.mid, self.half = st.mid_half_angle()
            self.i_mid, self.i_half = st.mid_half_integral()
            self.rate += self.stride_gain * (1.0 / duration - self.rate)
        # re-anchor the integral on the reference portrait at the heel-strike phase
        hs = self.ref.heel_strike_phase
        self.integral = self.i_mid + self.i_half * float(
            np.interp(hs * self.ref.n, np.arange(self.ref.n), self.ref.portrait_y))
        self._stride = _StrideStats()
        self._stride_t0 = x.t_s
        self.phase = self.phase + _wrap(hs - self.phase)
        self.locked = True

    def _on_resume(self, x: PhaseInput) -> None:
        # after standing the integral and the stride statistics are stale: wait for the next
        # heel strike to anchor them, the confidence held at 0 until then
        self.locked = False
        self.strikes = 0
        self._stride_t0 = None

    def _advance(self, x: PhaseInput, dt_s: float) -> None:
        theta = x.thigh_angle_rad
        if self.still:  # standing: the gait phase holds
            return
        self.integral += (theta - self.centre) * dt_s
        self._stride.add(theta, self.integral, dt_s)
        predicted = self.phase + self.rate * dt_s
        if not self.locked:
            self.phase = predicted
            return
        e = _wrap(self._portrait_phase(theta, predicted) - predicted)
        # a gait phase does not run backwards: the loop may slow the phase, not reverse it
        step = max(self.rate * dt_s + 2 * self.zeta * self.wn * e * dt_s, 0.0)
        self.phase += step
        self.rate += self.wn * self.wn * e * dt_s


class _StrideStats:
    """Running extremes and mean of the thigh angle and its integral over one stride."""

    def __init__(self) -> None:
        self.n = 0
        self.a_min = self.i_min = math.inf
        self.a_max = self.i_max = -math.inf
        self.sum_a = 0.0
        self.sum_t = 0.0

    def add(self, angle: float, integral: float, dt: float) -> None:
        self.n += 1
        self.a_min, self.a_max = min(self.a_min, angle), max(self.a_max, angle)
        self.i_min, self.i_max = min(self.i_min, integral), max(self.i_max, integral)
        self.sum_a += angle * dt
        self.sum_t += dt

    def mean(self) -> float:
        return self.sum_a / self.sum_t if self.sum_t > 0 else 0.0

    def mid_half_angle(self) -> tuple[float, float]:
        return 0.5 * (self.a_max + self.a_min), max(0.5 * (self.a_max - self.a_min), 1e-3)

    def mid_half_integral(self) -> tuple[float, float]:
        return 0.5 * (self.i_max + self.i_min), max(0.5 * (self.i_max - self.i_min), 1e-6)


class PhaseEKF(PhaseEstimator):
    """Extended Kalman filter on ``[phase, phase rate]``; see module notes.

    Parameters
    ----------
    angle_sigma_rad, rate_sigma_rad_s : measurement noise of the thigh angle and rate,
        including how far the wearer's thigh may differ from the reference's.
    heel_sigma : heel strike as a phase measurement (cycles).
    phase_noise, rate_noise : process noise densities, cycles^2/s and (strides/s)^2/s.
    """

    name = "ekf"

    def __init__(self, reference: ThighReference, config: EstimatorConfig | None = None,
                 angle_sigma_rad: float = math.radians(2.0),
                 rate_sigma_rad_s: float = math.radians(6.0), heel_sigma: float = 0.01,
                 phase_noise: float = 1e-5, rate_noise: float = 2e-4) -> None:
        self.r_angle = angle_sigma_rad ** 2
        self.r_rate = rate_sigma_rad_s ** 2
        self.r_heel = heel_sigma ** 2
        self.q_phase = phase_noise
        self.q_rate = rate_noise
        super().__init__(reference, config)

    def reset(self) -> None:
        super().reset()
        # start unsure of the phase and the cadence: the heel strike settles the phase.
        # P = [[p00, p01], [p01, p11]] in plain floats (2x2 numpy costs more than the maths)
        self.p00, self.p01, self.p11 = 0.25 ** 2, 0.0, (0.3 * self.ref.nominal_rate_hz) ** 2

    @property
    def P(self) -> NDArray[np.float64]:
        """State covariance (cycles, strides/s)."""
        return np.array([[self.p00, self.p01], [self.p01, self.p11]])

    @property
    def rate_sigma_hz(self) -> float:
        """The phase rate's standard deviation, ``sqrt(P[1, 1])`` (strides/s)."""
        return math.sqrt(max(self.p11, 0.0))

    @property
    def phase_sigma(self) -> float:
        """The phase's standard deviation, ``sqrt(P[0, 0])`` (cycles)."""
        return math.sqrt(max(self.p00, 0.0))

    def _start(self, x: PhaseInput) -> None:
        # the reference phase that best explains the first sample (angle and rate sign)
        ref = self.ref
        r = self.rate
        d = ((ref.angle - x.thigh_angle_rad) / math.radians(3.0)) ** 2 \
            + ((ref.slope * r - x.thigh_rate_rad_s) / math.radians(10.0)) ** 2
        self.phase = float(np.argmin(d)) / ref.n

    def _known_start(self, x: PhaseInput, phase: float) -> bool:
        # the phase as sure as a heel strike makes it; the cadence as unsure as ever
        self.phase = phase
        self.p00, self.p01 = self.r_heel, 0.0
        return True

    def _heel_strike(self, x: PhaseInput) -> None:
        e = _wrap(self.ref.heel_strike_phase - self.phase)
        s = self.p00 + self.r_heel
        k0, k1 = self.p00 / s, self.p01 / s
        self.phase += k0 * e
        self.rate += k1 * e
        self.p00, self.p01, self.p11 = ((1 - k0) * self.p00, (1 - k0) * self.p01,
                                        self.p11 - k1 * self.p01)

    def _advance(self, x: PhaseInput, dt_s: float) -> None:
        # predict: phase += rate dt, rate a random walk
        self.phase += self.rate * dt_s
        p00 = self.p00 + 2 * dt_s * self.p01 + dt_s * dt_s * self.p11 + self.q_phase * dt_s
        p01 = self.p01 + dt_s * self.p11
        p11 = self.p11 + self.q_rate * dt_s
        # update with z = [theta, theta'], h = [theta_ref(phi), theta_ref'(phi) r],
        # H = [[s1, 0], [s2 r, s1]]
        ref = self.ref
        phi, r = self.phase, self.rate
        s1, s2 = ref.slope_at(phi), ref.curvature_at(phi)
        y0 = x.thigh_angle_rad - ref.angle_at(phi)
        y1 = x.thigh_rate_rad_s - s1 * r
        h10, h11 = s2 * r, s1
        # PH^T (2x2): columns H rows
        a00 = p00 * s1
        a10 = p01 * s1
        a01 = p00 * h10 + p01 * h11
        a11 = p01 * h10 + p11 * h11
        # S = H P H^T + R
        S00 = s1 * a00 + self.r_angle
        S01 = s1 * a01
        S11 = h10 * a01 + h11 * a11 + self.r_rate
        det = S00 * S11 - S01 * S01
        i00, i01, i11 = S11 / det, -S01 / det, S00 / det
        # K = P H^T S^-1
        k00 = a00 * i00 + a01 * i01
        k01 = a00 * i01 + a01 * i11
        k10 = a10 * i00 + a11 * i01
        k11 = a10 * i01 + a11 * i11
        self.phase += k00 * y0 + k01 * y1
        self.rate += k10 * y0 + k11 * y1
        # P = (I - K H) P
        m00 = 1 - (k00 * s1 + k01 * h10)
        m01 = -k01 * h11
        m10 = -(k10 * s1 + k11 * h10)
        m11 = 1 - k11 * h11
        self.p00 = m00 * p00 + m01 * p01
        self.p01 = m00 * p01 + m01 * p11
        self.p11 = m10 * p01 + m11 * p11
        self.innovation = (y0, y1)
        if self.rate < self.cfg.min_rate_factor * ref.nominal_rate_hz:
            # standing or nearly: keep the cadence open for the restart
            self.p11 = max(self.p11, (0.3 * ref.nominal_rate_hz) ** 2)


class AdaptiveOscillatorEstimator(PhaseEstimator):
    """Adaptive oscillator with a learned Fourier series (Ronsse et al. 2011); see module notes.

    The harmonics are locked to one phase ``phi`` (rad), ``theta_hat = a0 + sum_i a_i cos(i phi)
    + b_i sin(i phi)``: Ronsse's pool lets every harmonic keep a phase of its own, and at a
    cadence away from the one its series was learned at those phases drift apart on a thigh
    signal as rich in harmonics as the configured gait's (tried: 12-24 % phase RMS at 0.6x).
    With ``F = theta - theta_hat`` and ``g = d theta_hat / d phi``,

        phi' = omega + nu F g / (g^2 + g0^2),   omega' = nu_omega F g / (g^2 + g0^2),
        a_i' = eta F cos(i phi),   b_i' = eta F sin(i phi),   a0' = eta F,

    the coupling being Ronsse's ``F cos(phi)`` generalised to the whole series (for one
    harmonic ``g`` is ``a_1 cos phi``). The series starts as the reference's, so ``phi / 2 pi``
    is the gait phase; each heel strike trims a phase offset.

    Parameters
    ----------
    harmonics : terms of the series. nu, nu_omega : phase and frequency coupling (rad/s and
    rad/s^2 per unit normalised error). eta : learning rate of the series (1/s).
    offset_gain : share of a heel strike's phase error taken into the offset.
    max_step_s : integration substep (explicit Euler).
    """

    name = "adaptive_oscillator"

    def __init__(self, reference: ThighReference, config: EstimatorConfig | None = None,
                 harmonics: int = 8, nu: float = 3.0, nu_omega: float = 1.0,
                 eta: float = 0.02, offset_gain: float = 0.5,
                 max_step_s: float = 0.005) -> None:
        self.m = int(harmonics)
        self.nu, self.nu_omega, self.eta = float(nu), float(nu_omega), float(eta)
        self.offset_gain = float(offset_gain)
        self.max_step = float(max_step_s)
        super().__init__(reference, config)

    def reset(self) -> None:
        super().reset()
        ref = self.ref
        m = self.m
        self.omega = _TAU * ref.nominal_rate_hz
        self.a0 = ref.fourier_mean
        amp, ph = ref.fourier_amp[:m], ref.fourier_phase[:m]
        # c sin(x + d) = c sin d cos x + c cos d sin x
        self.a = amp * np.sin(ph)
        self.b = amp * np.cos(ph)
        self.k = np.arange(1, m + 1, dtype=float)
        self.g0 = 0.2 * float(np.abs(ref.slope).max()) / _TAU  # rad/rad floor of g
        self.phi = 0.0
        self.offset = 0.0

    def _start(self, x: PhaseInput) -> None:
        ref = self.ref
        d = ((ref.angle - x.thigh_angle_rad) / math.radians(3.0)) ** 2 \
            + ((ref.slope * self.rate - x.thigh_rate_rad_s) / math.radians(10.0)) ** 2
        p = float(np.argmin(d)) / ref.n
        self.phi = _TAU * p
        self.phase = p

    def _known_start(self, x: PhaseInput, phase: float) -> bool:
        self.phi = _TAU * phase
        self.phase = phase
        self.offset = 0.0
        return True

    def _gait_phase(self) -> float:
        return self.phi / _TAU + self.offset

    def _heel_strike(self, x: PhaseInput) -> None:
        e = _wrap(self.ref.heel_strike_phase - self._gait_phase())
        self.offset += (1.0 if self.strikes == 0 else self.offset_gain) * e

    def _on_resume(self, x: PhaseInput) -> None:
        # an oscillator coasts on through a stop: after standing, start again from the best
        # match of the thigh at the nominal cadence, re-synchronised at the next heel strike
        self.omega = _TAU * self.ref.nominal_rate_hz
        self.rate = self.ref.nominal_rate_hz
        self.offset = 0.0
        self._start(x)
        self.strikes = 0

    def _advance(self, x: PhaseInput, dt_s: float) -> None:
        if self.still:  # standing: hold the oscillator where it is
            return
        n = max(1, int(math.ceil(dt_s / self.max_step - 1e-9)))
        h = dt_s / n
        theta = x.thigh_angle_rad
        k = self.k
        g02 = self.g0 * self.g0
        for _ in range(n):
            c, s = np.cos(k * self.phi), np.sin(k * self.phi)
            err = theta - (self.a0 + float(self.a @ c + self.b @ s))
            g = float((k * (self.b * c - self.a * s)).sum())
            couple = err * g / (g * g + g02)
            self.phi += h * (self.omega + self.nu * couple)
            self.omega += h * self.nu_omega * couple
            if self.eta:
                self.a = self.a + h * self.eta * err * c
                self.b = self.b + h * self.eta * err * s
                self.a0 += h * self.eta * err
        self.omega = min(max(self.omega, _TAU * self.cfg.min_rate_hz),
                         _TAU * self.cfg.max_rate_hz)
        self.phase = self.phase + _wrap(self._gait_phase() - self.phase)
        self.rate = self.omega / _TAU


def make_estimator(name: str, reference: ThighReference,
                   config: EstimatorConfig | None = None, **options) -> PhaseEstimator:
    """An estimator by name (:data:`ESTIMATORS`).

    Raises
    ------
    ValueError
        For an unknown name, listing the allowed ones.
    """
    classes = {"clock": ClockEstimator, "phase_portrait": PhasePortraitEstimator,
               "ekf": PhaseEKF, "adaptive_oscillator": AdaptiveOscillatorEstimator}
    if name not in classes:
        raise ValueError(f"estimator {name!r} unknown; allowed: {', '.join(ESTIMATORS)}")
    return classes[name](reference, config, **options)
