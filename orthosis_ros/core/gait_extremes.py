"""Continuous extremes of the knee trajectories: what the gait does between its samples.

The gait's joint angles are periodic Akima splines (paper assumption 11), and in double support
the front leg follows the closed loop (:mod:`orthosis_ros.core.closure`). A constraint checked
only at the 40 ms analysis samples is not held between them: the knee's largest flexion, for
one, falls between two samples. This module finds the knee angle's and rate's extremes over
the continuous cycle, for both knees, and gives the grid the design is checked on.

Method (a grid provably fine enough, then refined)
--------------------------------------------------
The check grid is a uniform grid of step ``h`` (default 1 ms) joined with every knot time of
both legs' splines and both sides of every contact-phase switch. Between two grid points the
knee angle is then smooth (one cubic piece of the spline, or the analytic inverse kinematics
of the closure over one piece of the rear leg's splines), and C1 with ``|q''| <= A`` on the
pieces. At an interior extremum ``q' = 0``, so by Taylor the true extreme exceeds the nearest
grid value by at most ``A h^2 / 8`` (:attr:`KneeExtremes.angle_bound_rad`); a rate extreme
exceeds the grid's by at most ``A h / 2`` (:attr:`KneeExtremes.rate_bound_rad_s`; ``A`` is the
grid's largest ``|q''|``). Each grid extremum is then refined on 401 points over its two
neighbouring intervals (step ``h / 200``), which shrinks those bounds 200-fold (angle: 40 000
fold); the refined values are the ones returned, and they never fall below the grid values.

References
----------
.. [1] Knee-orthosis paper, /work/shared/paper/knee-orthosis-paper.txt, assumption 11 (Akima).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .analysis import KNEE_COLUMNS, gait_samples
from .body import BodyModel
from .gait import EVENTS, GaitSpec

__all__ = ["SIDES", "KneeExtremes", "event_times", "check_grid", "knee_states",
           "knee_extremes"]

FloatArray = npt.NDArray[np.float64]
SIDES: tuple[str, ...] = ("right", "left")
_REFINE_POINTS = 401
#: Knee-rate local maxima kept (besides the global one): those above this share of the peak.
_RATE_PEAK_SHARE = 0.5


def event_times(gait: GaitSpec) -> FloatArray:
    """The gait's phase switches in one cycle ``[0, T)`` [s], sorted and unique (to 1 ns).

    Rollover contact: right heel strike (0), left toe-off, left heel strike and right toe-off
    (``gait.events``) and the same half a cycle on. The paper's contact: the start, the end of
    flat foot and of the toe-only phase of each half cycle.
    """
    T = gait.cycle_time_s
    if gait.contact_model == "rollover":
        f = [0.0] + [float(gait.events[k]) for k in EVENTS]
    else:
        h = 0.5
        f = [0.0, h * gait.flat_foot_fraction, h * gait.double_support_fraction, h]
        f = f + [h + x for x in f[1:3]]
    f = np.mod(np.array(f + [x + 0.5 for x in f]), 1.0)
    return np.unique(np.round(f * T, 9))


def check_grid(gait: GaitSpec, dt_s: float) -> FloatArray:
    """Times of one cycle ``[0, T)`` [s]: a ``dt_s`` grid, every knot, both sides of a switch.

    The switches are :func:`event_times` (heel strikes and toe-offs of a rollover gait too).

    Parameters
    ----------
    gait : GaitSpec
    dt_s : float
        Uniform step [s], > 0.

    Returns
    -------
    ndarray, shape (N,)
        Sorted, unique (to 1 ns) times in ``[0, T)``.
    """
    if not (np.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be positive and finite, got {dt_s!r}")
    period = gait.cycle_time_s
    half = gait.half_cycle_s
    uniform = np.arange(int(np.ceil(period / dt_s))) * dt_s
    knots = np.asarray(gait.knot_time_s, dtype=float)
    switches = event_times(gait)
    # the phase label flips at the switch: its left limit is the other phase's end
    before = switches - min(1e-9, 1e-3 * dt_s)
    t = np.concatenate([uniform, knots, knots + half, switches, before])
    t = np.mod(t, period)
    t = np.unique(np.round(t, 9))
    return t[t < period]


def knee_states(body: BodyModel, gait: GaitSpec, t: npt.ArrayLike
                ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Knee angle, rate and acceleration of both knees at times ``t`` (closure included).

    Returns
    -------
    q, qd, qdd : ndarray, shape (2, N)
        Rows ``SIDES`` (right, left) [rad, rad/s, rad/s^2].
    """
    g = gait_samples(body, gait, np.asarray(t, dtype=float))  # either contact model
    cols = [KNEE_COLUMNS[s] for s in SIDES]
    return g.q[:, cols].T.copy(), g.qd[:, cols].T.copy(), g.qdd[:, cols].T.copy()


@dataclass(frozen=True)
class KneeExtremes:
    """Extremes of both knees over the continuous cycle.

    Attributes
    ----------
    grid_dt_s : float
        Uniform step of the check grid [s].
    t_s : ndarray, shape (K,)
        Times of the extremes [s] (the angle's minimum and maximum and the rate's peaks of
        each knee), in ``[0, T)``.
    side : ndarray of int, shape (K,)
        Knee of each extreme (index into :data:`SIDES`).
    kind : ndarray of str, shape (K,)
        ``"angle_min"``, ``"angle_max"`` or ``"rate_peak"``.
    knee_angle_rad, knee_velocity_rad_s, knee_acceleration_rad_s2 : ndarray, shape (K,)
        The knee's state at each extreme.
    angle_range_rad : tuple of float
        Smallest and largest knee angle of both knees over the cycle [rad].
    max_abs_rate_rad_s : float
        Largest ``|knee rate|`` of both knees [rad/s].
    grid_angle_range_rad : tuple of float
        The same range on the check grid alone [rad] (no refinement).
    grid_max_abs_rate_rad_s : float
    angle_bound_rad, rate_bound_rad_s : float
        How far the true extreme may lie beyond the grid's: ``A h^2 / 8`` and ``A h / 2`` with
        ``A`` the grid's largest ``|knee acceleration|`` (see the module Notes).
    """

    grid_dt_s: float
    t_s: FloatArray
    side: npt.NDArray[np.int64]
    kind: npt.NDArray[np.str_]
    knee_angle_rad: FloatArray
    knee_velocity_rad_s: FloatArray
    knee_acceleration_rad_s2: FloatArray
    angle_range_rad: tuple[float, float]
    max_abs_rate_rad_s: float
    grid_angle_range_rad: tuple[float, float]
    grid_max_abs_rate_rad_s: float
    angle_bound_rad: float
    rate_bound_rad_s: float


def _local_peaks(y: FloatArray) -> npt.NDArray[np.intp]:
    """Indices of periodic local maxima of y (ties: the first)."""
    prev, nxt = np.roll(y, 1), np.roll(y, -1)
    return np.flatnonzero((y > prev) & (y >= nxt))


def knee_extremes(body: BodyModel, gait: GaitSpec, grid_dt_s: float = 1e-3) -> KneeExtremes:
    """Continuous extremes of both knees' angle and rate (see the module Notes).

    Parameters
    ----------
    body : BodyModel
    gait : GaitSpec
    grid_dt_s : float
        Step of the check grid [s] (1 ms: the fastest controller period).

    Returns
    -------
    KneeExtremes
    """
    t = check_grid(gait, grid_dt_s)
    period = gait.cycle_time_s
    q, qd, qdd = knee_states(body, gait, t)
    n = t.size
    accel = float(np.abs(qdd).max())
    h = float(np.max(np.diff(np.concatenate([t, [t[0] + period]]))))
    candidates: list[tuple[int, str, int, int]] = []      # (side, kind, index, sign)
    for k in range(len(SIDES)):
        candidates.append((k, "angle_min", int(np.argmin(q[k])), -1))
        candidates.append((k, "angle_max", int(np.argmax(q[k])), 1))
        rate = np.abs(qd[k])
        peaks = _local_peaks(rate)
        keep = peaks[rate[peaks] >= _RATE_PEAK_SHARE * rate.max()]
        for i in np.union1d(keep, [int(np.argmax(rate))]):
            candidates.append((k, "rate_peak", int(i), 1))
    # refine all candidates in one evaluation: 401 points over each one's two intervals
    lo = np.array([t[(i - 1) % n] - (period if i == 0 else 0.0) for _, _, i, _ in candidates])
    hi = np.array([t[(i + 1) % n] + (period if i == n - 1 else 0.0) for _, _, i, _ in candidates])
    frac = np.linspace(0.0, 1.0, _REFINE_POINTS)
    fine_t = np.mod(lo[:, None] + (hi - lo)[:, None] * frac, period)
    fq, fqd, fqdd = knee_states(body, gait, fine_t.ravel())
    rows = []
    for c, (k, kind, i, sign) in enumerate(candidates):
        sl = slice(c * _REFINE_POINTS, (c + 1) * _REFINE_POINTS)
        value = fq[k, sl] if kind.startswith("angle") else np.abs(fqd[k, sl])
        j = int(np.argmax(sign * value))
        grid_value = q[k, i] if kind.startswith("angle") else abs(qd[k, i])
        if sign * value[j] >= sign * grid_value:
            rows.append((fine_t.ravel()[sl][j], k, kind, fq[k, sl][j], fqd[k, sl][j],
                         fqdd[k, sl][j]))
        else:                                  # the grid point itself is the extreme
            rows.append((t[i], k, kind, q[k, i], qd[k, i], qdd[k, i]))
    tt, side, kinds, eq, eqd, eqdd = (np.array(v) for v in zip(*rows))
    angle = kinds != "rate_peak"
    return KneeExtremes(
        grid_dt_s=float(grid_dt_s),
        t_s=tt.astype(float), side=side.astype(np.int64), kind=kinds.astype(str),
        knee_angle_rad=eq.astype(float), knee_velocity_rad_s=eqd.astype(float),
        knee_acceleration_rad_s2=eqdd.astype(float),
        angle_range_rad=(float(min(q.min(), eq[angle].min())),
                         float(max(q.max(), eq[angle].max()))),
        max_abs_rate_rad_s=float(max(np.abs(qd).max(), np.abs(eqd).max())),
        grid_angle_range_rad=(float(q.min()), float(q.max())),
        grid_max_abs_rate_rad_s=float(np.abs(qd).max()),
        angle_bound_rad=accel * h * h / 8.0,
        rate_bound_rad_s=accel * h / 2.0,
    )
