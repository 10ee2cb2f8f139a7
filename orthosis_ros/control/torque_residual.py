"""Measured knee motion against the applied torque (pure Python, no rclpy): a discrete
generalized-momentum residual per knee (:class:`TorqueResidual`), which the driver's guard
(:class:`orthosis_ros.control.driver_guard.DriverGuard`) judges against its bound.
"""

from __future__ import annotations

import math

__all__ = ["TorqueResidual"]


class TorqueResidual:
    """Measured knee motion against the applied torque: a discrete generalized-momentum
    residual per knee (the observer of De Luca and Mattone, on the knees' rows).

    The model is the knees' rows of the equations of motion at tick ``k`` (the other joints on
    the reference), ``A q''_K = tau_applied + tau_ext - c``: ``rows(k, q, qd)`` gives ``A``
    (2, 2), ``c`` (2,) at the measured knees and which knees the rows judge (in double support
    only the rear knee: the front one's torque goes into the loop through both feet). With
    ``A`` and ``c`` held over the step from the state at its start (as the driver's period),
    the generalized momentum ``p = A q'`` changes by
    ``A (q'_1 - q'_0) = dt (tau_applied - c + tau_ext)``; the residual

        r_1 = r_0 + a (d - r_0),   d = A (q'_1 - q'_0) / dt + c - tau_applied,
        a = 1 - exp(-2 pi f_c dt)

    is the discrete form of De Luca's ``r' = K (tau_ext - r)``: ``r`` follows ``tau_ext``,
    everything the knee received that the driver did not apply (the wearer's muscles, model
    error, a fault), through a first-order lag of cut-off ``f_c``, from the measured rate
    without differentiating the angle. ``r`` in N m (2,); NaN for a knee not judged.

    With a reference at an estimated phase and cadence, :meth:`begin` takes the time scale
    ``gamma`` the reference carries and asks the model for its rows at it
    (``rows(k, q, qd, gamma)``: the gait time-scaled, :func:`orthosis_ros.control.drive.
    knee_model`); a model that gives a fifth value, its own phase sensitivity (2,) N m, has it
    kept in :attr:`phase_allowance_nm`, which the guard adds to its bound. With a
    ``time_scale_uncertainty`` ``u`` too (how far the wearer's cadence may be from ``gamma``,
    from the estimator's own covariance) the model is asked ``rows(k, q, qd, gamma, u)`` and a
    sixth value, the model's error for a wearer anywhere in ``gamma +- u`` (2,) N m, is kept in
    :attr:`cadence_allowance_nm`, which the guard adds as well
    (:func:`orthosis_ros.control.drive.knee_model`'s notes). A phase uncertainty (ticks, from
    the estimator's covariance) goes to the model as ``phase_uncertainty_ticks=``: it judges no
    knee that near a change of its rows.

    Also kept: a histogram of ``|r|`` (0.25 N m bins to 1000 N m) for the distribution the
    bound is set from (:meth:`quantiles`).
    """

    BIN_NM = 0.25
    N_BINS = 4000

    def __init__(self, rows, cutoff_hz: float) -> None:
        if not (math.isfinite(cutoff_hz) and cutoff_hz > 0):
            raise ValueError(f"cutoff_hz must be finite and > 0, got {cutoff_hz!r}")
        self.rows, self.cutoff_hz = rows, float(cutoff_hz)
        self.r = [0.0, 0.0]
        self.allowance_nm = (0.0, 0.0)  # the wearer's expected share at the step (N m)
        self.phase_allowance_nm = (0.0, 0.0)  # the model's phase sensitivity at it (N m)
        self.cadence_allowance_nm = (0.0, 0.0)  # its sensitivity to the cadence's error (N m)
        self.judged = (False, False)
        self._pending = None  # (A, c, observed, tau, qd) of the step in progress
        self.hist = [0] * self.N_BINS
        self.n = 0
        self.max_abs_nm = 0.0

    def clear(self) -> None:
        """Forget the filter state and the step in progress (a reset, a restart)."""
        self.r, self.judged, self._pending = [0.0, 0.0], (False, False), None

    def begin(self, k: int, q, qd, tau_applied, time_scale: float | None = None,
              time_scale_uncertainty: float | None = None,
              phase_uncertainty_ticks: float | None = None) -> None:
        """A step from the measured state ``q`` (rad), ``qd`` (rad/s) at tick ``k`` under the
        knee torques ``tau_applied`` (N m), each (2,); ``time_scale`` the cadence the
        reference carries over the table's (None: the table's own clock);
        ``time_scale_uncertainty`` how far the wearer's may be from it (None or 0: known);
        ``phase_uncertainty_ticks`` how far the wearer's phase may be from the tick's (None:
        within half a tick), handed to the model as ``phase_uncertainty_ticks=`` (with a time
        scale only)."""
        extra = ({} if phase_uncertainty_ticks is None
                 else {"phase_uncertainty_ticks": phase_uncertainty_ticks})
        if time_scale is None:
            out = self.rows(k, q, qd)
        elif time_scale_uncertainty is None:
            out = self.rows(k, q, qd, time_scale, **extra)
        else:
            out = self.rows(k, q, qd, time_scale, time_scale_uncertainty, **extra)
        A, c, observed = out[:3]
        # the wearer's expected share: what the gait requires at the tick (a 4th value of the
        # rows, when the model gives it) less what the driver applies. A wearer assisted at
        # less than 1 supplies the rest; the bound is judged above it (DriverGuard.observe)
        if len(out) > 3:
            req = out[3]
            self.allowance_nm = (abs(float(req[0]) - float(tau_applied[0])),
                                 abs(float(req[1]) - float(tau_applied[1])))
        else:
            self.allowance_nm = (0.0, 0.0)
        self.phase_allowance_nm = ((float(out[4][0]), float(out[4][1])) if len(out) > 4
                                   else (0.0, 0.0))
        self.cadence_allowance_nm = ((float(out[5][0]), float(out[5][1])) if len(out) > 5
                                     else (0.0, 0.0))
        (a00, a01), (a10, a11) = (float(x) for x in A[0]), (float(x) for x in A[1])
        self._pending = ((a00, a01, a10, a11), (float(c[0]), float(c[1])),
                         (bool(observed[0]), bool(observed[1])),
                         (float(tau_applied[0]), float(tau_applied[1])),
                         (float(qd[0]), float(qd[1])))

    def end(self, qd, dt_s: float):
        """The step is done: ``qd`` (2,) rad/s measured after ``dt_s`` (s). Returns the
        residual (2,) N m, NaN for a knee not judged, or None without a step begun."""
        if self._pending is None or not (math.isfinite(dt_s) and dt_s > 0):
            self._pending = None
            return None
        (a00, a01, a10, a11), (c0, c1), obs, (t0, t1), (v0, v1) = self._pending
        self._pending = None
        w0, w1 = float(qd[0]), float(qd[1])
        if not (math.isfinite(w0) and math.isfinite(w1)):
            return None
        x0, x1 = (w0 - v0) / dt_s, (w1 - v1) / dt_s
        if obs[0] and obs[1]:  # single support: the coupled rows
            d = (a00 * x0 + a01 * x1 + c0 - t0, a10 * x0 + a11 * x1 + c1 - t1)
        else:  # one knee's own row (the other is held by the loop)
            d = (a00 * x0 + c0 - t0, a11 * x1 + c1 - t1)
        a = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * dt_s)
        out = []
        for i in (0, 1):
            if not obs[i]:
                self.r[i] = 0.0  # judged again from its next single-support step
                out.append(math.nan)
                continue
            self.r[i] += a * (d[i] - self.r[i])  # from 0 when judged again
            m = abs(self.r[i])
            self.hist[min(int(m / self.BIN_NM), self.N_BINS - 1)] += 1
            self.n += 1
            self.max_abs_nm = max(self.max_abs_nm, m)
            out.append(self.r[i])
        self.judged = obs
        return out

    def quantiles(self, ps=(0.5, 0.99, 0.999)) -> list[float]:
        """Quantiles of ``|r|`` (N m, the bins' upper edges) over every judged knee-step: for
        each p in [0, 1], the upper edge of the bin of the smallest ``|r|`` with at least a
        share p of the samples at or below it (numpy's ``inverted_cdf``, binned)."""
        if not self.n:
            return [math.nan] * len(ps)
        # one pass over the bins for every quantile, in increasing order (a pass per quantile
        # took 2.3 ms here: called for diagnostics under the control loop's lock)
        order = sorted(range(len(ps)), key=lambda j: ps[j])
        out = [math.nan] * len(ps)
        acc, j = 0, 0
        # p = 0 is reached at the first bin that holds a sample (the smallest |r|), as any p
        for i, h in enumerate(self.hist):
            if not h:
                continue
            acc += h
            while j < len(order) and acc >= ps[order[j]] * self.n:
                out[order[j]] = (i + 1) * self.BIN_NM
                j += 1
            if j == len(order):
                break
        return out
