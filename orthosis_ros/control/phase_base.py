"""What every gait-phase estimator shares (pure numpy, no rclpy): its input sample
(:class:`PhaseInput`) and estimate (:class:`PhaseEstimate`), the thigh's reference over the
phase (:class:`ThighReference`), the configuration (:class:`EstimatorConfig`) and the base
class with the confidence terms (:class:`PhaseEstimator`). The estimators themselves and
:func:`~orthosis_ros.control.phase.make_estimator` are in :mod:`orthosis_ros.control.phase`,
whose notes describe them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..core.gait import GaitSpec
from ..core.time_scaling import PhaseTable

__all__ = ["PhaseInput", "PhaseEstimate", "ThighReference", "EstimatorConfig",
           "PhaseEstimator"]

_TAU = 2.0 * math.pi


def _wrap(x: float) -> float:
    """Wrap a phase difference (cycles) into [-0.5, 0.5)."""
    return (x + 0.5) % 1.0 - 0.5


@dataclass(frozen=True)
class PhaseInput:
    """One sensor sample: time (s), right thigh angle (rad) and rate (rad/s), switches."""

    t_s: float
    thigh_angle_rad: float
    thigh_rate_rad_s: float
    heel_right: bool = False
    toe_right: bool = False
    heel_left: bool = False
    toe_left: bool = False


@dataclass(frozen=True)
class PhaseEstimate:
    """Estimated gait phase (cycles, [0, 1)), phase rate (strides/s), confidence (0-1)."""

    t_s: float
    phase: float
    phase_rate_hz: float
    confidence: float
    heel_strike: bool = False  # a right heel strike was seen at this sample


class ThighReference:
    """The configured gait's right-thigh trajectory over phase, for the estimators.

    Parameters
    ----------
    angle_rad : (n,) thigh angle at phases ``k / n``.
    dangle_dphase : (n,) its derivative by phase (rad/cycle).
    heel_strike_phase : gait phase of the right heel strike (cycles).
    nominal_rate_hz : the gait's nominal phase rate, ``1 / cycle_time_s``.
    """

    def __init__(self, angle_rad: NDArray, dangle_dphase: NDArray, heel_strike_phase: float,
                 nominal_rate_hz: float) -> None:
        a = np.asarray(angle_rad, dtype=float)
        d = np.asarray(dangle_dphase, dtype=float)
        if a.ndim != 1 or a.shape != d.shape or a.size < 16:
            raise ValueError("thigh reference: angle and slope need the same (n >= 16,) shape")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(d))):
            raise ValueError("thigh reference: non-finite values")
        if not (math.isfinite(nominal_rate_hz) and nominal_rate_hz > 0):
            raise ValueError(f"nominal_rate_hz must be > 0, got {nominal_rate_hz!r}")
        self.n = a.size
        self.angle = a
        self.slope = d
        # second derivative by central differences of the slope (only the EKF's Jacobian)
        self.curvature = (np.roll(d, -1) - np.roll(d, 1)) * (self.n / 2.0)
        self.heel_strike_phase = float(heel_strike_phase) % 1.0
        self.nominal_rate_hz = float(nominal_rate_hz)
        self.mid = 0.5 * (a.max() + a.min())
        self.half = 0.5 * (a.max() - a.min())
        self.mean = float(a.mean())
        self.peak_slope = float(np.abs(d).max())  # rad/cycle
        # the reference portrait: integral of the centred angle (per unit phase rate),
        # normalised by its own centre and half range; the integral of a periodic signal
        # minus its mean is periodic
        integ = np.concatenate([[0.0], np.cumsum((a[:-1] + a[1:]) / 2 - self.mean)]) / self.n
        self.integral_mid = 0.5 * (integ.max() + integ.min())
        self.integral_half = 0.5 * (integ.max() - integ.min())
        self.portrait_x = (a - self.mid) / self.half
        self.portrait_y = (integ - self.integral_mid) / self.integral_half
        self._grid = np.arange(self.n) / self.n
        # first few Fourier harmonics, theta = a0 + sum c_i sin(2 pi i phi + delta_i)
        spec = np.fft.rfft(a) / self.n
        self.fourier_mean = float(spec[0].real)
        self.fourier_amp = 2 * np.abs(spec[1:])
        # sin(x + d) = sin x cos d + cos x sin d: Re/Im of the spectrum give the phase
        self.fourier_phase = np.angle(spec[1:]) + math.pi / 2

    @classmethod
    def from_table(cls, table: PhaseTable, gait: GaitSpec) -> ThighReference:
        """The right thigh of a core phase table; heel strike from the gait's contact phases
        (the paper's: the swing foot lands at the double-support fraction of the other leg's
        half; rollover: the right heel strikes at phase 0)."""
        hs = 0.0 if gait.contact_model == "rollover" else (
            0.5 + gait.double_support_fraction / 2) % 1.0
        return cls(table.thigh_angle_rad[:, 0], table.thigh_dangle_dphase[:, 0], hs,
                   1.0 / gait.cycle_time_s)

    def _lerp(self, arr: NDArray, phase: float) -> float:
        x = (phase % 1.0) * self.n
        k = int(x)
        w = x - k
        k %= self.n
        return float((1 - w) * arr[k] + w * arr[(k + 1) % self.n])

    def angle_at(self, phase: float) -> float:
        return self._lerp(self.angle, phase)

    def slope_at(self, phase: float) -> float:
        return self._lerp(self.slope, phase)

    def curvature_at(self, phase: float) -> float:
        return self._lerp(self.curvature, phase)


@dataclass(frozen=True)
class EstimatorConfig:
    """Settings shared by the estimators (SI; phase in cycles, rates in strides/s)."""

    max_gap_s: float = 0.1  # a longer gap between samples is a fault
    fault_recovery_s: float = 0.5  # confidence ramps back to 1 over this much good data
    max_angle_rad: float = math.radians(100.0)  # plausible thigh angle
    max_rate_rad_s: float = 15.0  # plausible thigh rate
    min_rate_factor: float = 0.3  # below this share of the nominal cadence: standing
    still_rate_rad_s: float = math.radians(1.0)  # thigh rate peak (held) below: standing
    still_share: float = 0.25  # ... or below this share of the peak the estimate predicts
    still_stride_share: float = 0.15  # ... and of the peak over the last stride
    still_hold: float = 0.15  # the peaks decay with this share of the estimated stride time
    still_filter_s: float = 0.2  # the rate is low-passed first, below the gyro's noise
    fit_sigma_rad: float = math.radians(6.0)  # thigh fit residual of confidence exp(-1/2)
    jump_tolerance: float = 0.06  # heel strike this far (cycles) from the estimate: a jump
    heel_refractory: float = 0.5  # a heel strike needs this share of a stride since the last
    min_rate_hz: float = 0.02
    max_rate_hz: float = 2.0
    # a known start (set_known_start) is taken only if the first sample's thigh is this close
    # to the reference there (angle; rate at the nominal cadence); else the start is unknown
    start_angle_tol_rad: float = math.radians(5.0)
    start_rate_tol_rad_s: float = math.radians(15.0)

    def __post_init__(self) -> None:
        for name, v in self.__dict__.items():
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"estimator.{name} must be finite and > 0, got {v!r}")


class PhaseEstimator:
    """Common part: timestamps, faults, heel strikes, standing and the confidence terms.

    Subclasses implement :meth:`_advance` (the estimate after ``dt_s``, given the sample) and
    may use :meth:`_heel_strike` (called on each right heel strike before ``_advance``).
    """

    name = "base"
    #: the estimate needs this many heel strikes before its confidence can rise
    calibration_strikes = 1

    def __init__(self, reference: ThighReference, config: EstimatorConfig | None = None
                 ) -> None:
        self.ref = reference
        self.cfg = config or EstimatorConfig()
        #: the gait phase (cycles) at the first sample when the walk starts from a known
        #: posture (:meth:`set_known_start`); None: unknown, wait for a heel strike
        self.known_start_phase: float | None = None
        self.reset()

    def set_known_start(self, phase: float | None) -> None:
        """The wearer's gait phase (cycles) at the first sample after a (re)set, or None.

        A walk that starts on a command from an agreed posture (for the simulated wearer the
        gait's phase 0) starts at a known phase: the estimate then starts there,
        calibrated, instead of waiting up to a stride for the first right heel strike (with
        the default 8 s cycle, up to 7 s without assist). The first sample must show the
        thigh where the reference has it at that phase (:meth:`start_fits`), else the start
        counts as unknown; after it the confidence's other terms apply as ever. Estimators
        without a start of this kind (the phase portrait, whose
        normalisation needs a stride) ignore it.
        """
        if phase is not None and not math.isfinite(phase):
            raise ValueError(f"known start phase must be finite or None, got {phase!r}")
        self.known_start_phase = None if phase is None else float(phase)

    def reset(self) -> None:
        self.t_prev: float | None = None
        self.phase = 0.0  # cycles, unwrapped
        self.rate = self.ref.nominal_rate_hz
        self.fault_since: float | None = None
        self.last_fault_t = -math.inf
        self.heel_prev = False
        self.t_last_strike = -math.inf
        self.strikes = 0
        self.jump_conf = 1.0
        self.fit_conf = 1.0
        self.rate_peak = 1.0  # |thigh rate| peak, held with a decay (rad/s)
        self.rate_lp = 0.0  # thigh rate low-passed over still_filter_s (rad/s)
        self.pred_peak = 1.0  # the same peak of the rate the estimate predicts (rad/s)
        self.stride_peak = 1.0  # |thigh rate| peak held over about a stride (rad/s)
        self.still = False  # the thigh is still (standing)
        self.last = PhaseEstimate(0.0, 0.0, self.rate, 0.0)

    # subclass hooks ---------------------------------------------------------------------
    def _start(self, x: PhaseInput) -> None:
        """First good sample."""

    def start_fits(self, x: PhaseInput, phase: float) -> bool:
        """Whether the sample's thigh is where the reference has it at ``phase`` (within
        ``start_angle_tol_rad`` and, at the nominal cadence, ``start_rate_tol_rad_s``): a
        wearer not in the agreed start posture gets no known start (measured on the
        configured gait: starts more than about 0.03 cycles off are refused; one accepted
        0.15 cycles off was confident and up to 0.42 cycles wrong for 1.5 s)."""
        ref, cfg = self.ref, self.cfg
        return (abs(x.thigh_angle_rad - ref.angle_at(phase)) <= cfg.start_angle_tol_rad
                and abs(x.thigh_rate_rad_s - ref.slope_at(phase) * ref.nominal_rate_hz)
                <= cfg.start_rate_tol_rad_s)

    def _known_start(self, x: PhaseInput, phase: float) -> bool:
        """First good sample of a walk known to start at ``phase``; False: not supported
        (then :meth:`_start` runs and the estimate waits for a heel strike)."""
        return False

    def _advance(self, x: PhaseInput, dt_s: float) -> None:
        raise NotImplementedError

    def _heel_strike(self, x: PhaseInput) -> None:
        """A right heel strike at ``x.t_s`` (default: nothing)."""

    def _on_still(self, x: PhaseInput) -> None:
        """The thigh has come to rest (default: nothing)."""

    def _on_resume(self, x: PhaseInput) -> None:
        """The thigh moves again after standing (default: nothing)."""

    def _fit_residual(self, x: PhaseInput) -> float:
        """Thigh angle minus what the current estimate predicts (rad)."""
        return x.thigh_angle_rad - self.ref.angle_at(self.phase)

    # -------------------------------------------------------------------------------------
    def _valid(self, x: PhaseInput) -> bool:
        a, r = x.thigh_angle_rad, x.thigh_rate_rad_s
        return (math.isfinite(x.t_s) and math.isfinite(a) and math.isfinite(r)
                and abs(a) <= self.cfg.max_angle_rad and abs(r) <= self.cfg.max_rate_rad_s)

    def update(self, x: PhaseInput) -> PhaseEstimate:
        """Take one sample; returns the estimate at ``x.t_s``."""
        cfg = self.cfg
        if not self._valid(x) or (self.t_prev is not None
                                  and not (x.t_s > self.t_prev
                                           and x.t_s - self.t_prev <= cfg.max_gap_s)):
            # a fault: hold the estimate (advanced by the clock when time moves forward) and
            # drop the confidence
            self.last_fault_t = x.t_s if math.isfinite(x.t_s) else self.last_fault_t
            if (self.t_prev is not None and math.isfinite(x.t_s) and x.t_s > self.t_prev):
                self.phase += self.rate * (x.t_s - self.t_prev)
                self.t_prev = x.t_s
            self.last = PhaseEstimate(x.t_s, self.phase % 1.0, self.rate, 0.0)
            return self.last
        if self.t_prev is None:
            self.t_prev = x.t_s
            self.heel_prev = bool(x.heel_right)  # a heel already down is no strike
            known = self.known_start_phase
            if known is not None and self.start_fits(x, known) and self._known_start(x, known):
                # the walk starts from the agreed posture: calibrated as by a heel strike
                # (the fit term still checks the thigh against it from the next sample on)
                self.strikes = max(self.strikes, self.calibration_strikes)
                self.t_last_strike = x.t_s
                self.last = PhaseEstimate(x.t_s, self.phase % 1.0, self.rate,
                                          self._confidence(x))
                return self.last
            self._start(x)
            self.last = PhaseEstimate(x.t_s, self.phase % 1.0, self.rate, 0.0)
            return self.last
        dt = x.t_s - self.t_prev
        self.t_prev = x.t_s
        strike = False
        if x.heel_right and not self.heel_prev:
            # at most half a nominal stride of refractory time, whatever the estimate thinks
            since = x.t_s - self.t_last_strike
            if since * max(self.rate, self.ref.nominal_rate_hz) >= cfg.heel_refractory:
                strike = True
        self.heel_prev = bool(x.heel_right)
        if strike:
            # the jump term sees where the estimate had the strike, before any correction
            before = _wrap(self.phase + self.rate * dt - self.ref.heel_strike_phase)
            if self.strikes >= self.calibration_strikes:
                excess = abs(before) - cfg.jump_tolerance
                self.jump_conf = min(self.jump_conf, max(0.0, 1.0 - excess / cfg.jump_tolerance))
            self._heel_strike(x)
            self.t_last_strike = x.t_s
            self.strikes += 1
        self._advance(x, dt)
        self.rate = min(max(self.rate, cfg.min_rate_hz), cfg.max_rate_hz)
        # confidence terms
        hold = cfg.still_hold / max(self.rate, cfg.min_rate_hz)
        self.rate_lp += min(1.0, dt / cfg.still_filter_s) * (x.thigh_rate_rad_s - self.rate_lp)
        decay = math.exp(-dt / hold)
        self.rate_peak = max(abs(self.rate_lp), self.rate_peak * decay)
        predicted = 0.0 if self.still else abs(self.ref.slope_at(self.phase) * self.rate)
        self.pred_peak = max(predicted, self.pred_peak * decay)
        self.stride_peak = max(abs(self.rate_lp), self.stride_peak * math.exp(
            -dt * max(self.rate, cfg.min_rate_hz)))
        # with hysteresis (leaving at twice the entering level); only after two heel strikes
        # (one measured stride), as before that the prediction's cadence may be far off
        level = max(cfg.still_rate_rad_s, min(cfg.still_share * self.pred_peak,
                                              cfg.still_stride_share * self.stride_peak))
        if self.strikes < max(2, self.calibration_strikes):
            still = False
        elif self.still:
            still = self.rate_peak < 2.0 * level
        else:
            still = self.rate_peak < level
        if still != self.still:
            self.still = still
            (self._on_still if still else self._on_resume)(x)
        res = self._fit_residual(x)
        fit_now = math.exp(-0.5 * (res / cfg.fit_sigma_rad) ** 2)
        kf = min(1.0, dt / 0.2)
        self.fit_conf += kf * (fit_now - self.fit_conf)
        if fit_now < 0.05:  # a stumble shows at once
            self.fit_conf = min(self.fit_conf, fit_now)
        self.jump_conf = min(1.0, self.jump_conf + dt * self.rate)  # back over one stride
        conf = self._confidence(x)
        self.last = PhaseEstimate(x.t_s, self.phase % 1.0, self.rate, conf, strike)
        return self.last

    @property
    def rate_sigma_hz(self) -> float:
        """The estimate's own standard deviation of the phase rate (strides/s), from the
        estimator's covariance; NaN for an estimator that keeps none (the driver then gives
        its motion check no cadence uncertainty: ``gait/estimate``'s ``cadence_sigma_hz``)."""
        return math.nan

    @property
    def phase_sigma(self) -> float:
        """The estimate's own standard deviation of the phase (cycles), from the estimator's
        covariance; NaN for an estimator that keeps none (the driver then takes the phase as
        within half a tick: ``gait/estimate``'s ``phase_sigma``)."""
        return math.nan

    def predict(self, t_s: float, max_age_s: float) -> PhaseEstimate:
        """The estimate at ``t_s`` (s), for a consumer that ticks between samples.

        Within ``max_age_s`` of the newest sample the phase is carried forward at the
        estimated cadence, ``phase + rate (t_s - t_sample)`` (a time before the sample: the
        sample's phase), with the sample's confidence. Past it the estimate is no longer fed,
        whether the sensor has stopped or its samples stopped coming: the phase holds where
        the prediction to ``max_age_s`` put it and the confidence is 0 (judged at the next
        sample otherwise, which may never come). Before the first sample: the estimate as it
        was at the start.
        """
        est = self.last
        if self.t_prev is None:
            return est
        age = t_s - est.t_s
        ahead = min(max(age, 0.0), max_age_s)
        confidence = est.confidence if age <= max_age_s else 0.0
        return PhaseEstimate(t_s, (est.phase + est.phase_rate_hz * ahead) % 1.0,
                             est.phase_rate_hz, confidence)

    def _confidence(self, x: PhaseInput) -> float:
        cfg = self.cfg
        c_fault = min(1.0, max(0.0, (x.t_s - self.last_fault_t) / cfg.fault_recovery_s))
        standing = (self.rate < cfg.min_rate_factor * self.ref.nominal_rate_hz
                    or self.still
                    or (x.t_s - self.t_last_strike) * self.rate > 1.6 and self.strikes > 0)
        c_motion = 0.0 if standing else 1.0
        c_start = 1.0 if self.strikes >= self.calibration_strikes else 0.0
        return float(min(c_fault, c_motion, c_start, self.fit_conf, self.jump_conf))
