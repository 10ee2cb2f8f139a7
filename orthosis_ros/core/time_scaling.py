"""The reference gait time-scaled by a phase variable, and its knee feed-forward torque.

A wearer walks the configured gait at their own cadence: the joint angles are a function of a
phase ``phi`` (cycles, wrapping at 1), not of the clock. With ``q(phi)`` the gait played over a
one-second cycle (so ``q' = dq/dphi``, ``q'' = d^2q/dphi^2``) and ``phi' = dphi/dt`` the phase
rate (strides per second, the cadence),

    q_t = q(phi),   q_t' = q'(phi) phi',   q_t'' = q''(phi) phi'^2 + q'(phi) phi''.

At constant ``phi' = 1/T`` that is exactly the gait spec played over a cycle time ``T``
(:meth:`.gait.GaitSpec.with_cycle_time`: the Akima splines commute with a scaling of time, and
so does the double-support loop closure, whose rates and accelerations are linear in the
others').

Inverse dynamics (paper eq. 8 as in :mod:`.dynamics`) is affine in the accelerations and, at a
fixed configuration and load case, quadratic in the rates (centrifugal and Coriolis terms),
``tau = M(q) q'' + C(q, q') + G(q)`` with ``C(q, s q') = s^2 C(q, q')``. So the knee torque at
any phase, phase rate and phase acceleration splits exactly into three functions of phase:

    tau(phi, phi', phi'') = G(phi) + phi'^2 V(phi) + phi'' W(phi),
    G = tau(q, 0, 0),  V = tau(q, q', q'') - G,  W = tau(q, 0, q') - G,

each the core's own inverse dynamics on one phase grid. One table over phase therefore covers
every cadence exactly: no table per cadence, no interpolation in cadence. Between grid phases
the three functions are interpolated linearly (the grid is fine enough that this error stays
far below the estimation errors it serves; tested against the core off the grid).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .analysis import KNEE_COLUMNS, gait_samples
from .body import SEGMENTS, BodyModel
from .dynamics import inverse_dynamics
from .gait import BaseMotion, GaitSpec
from .kinematics import forward_kinematics

__all__ = [
    "KNEE_INDEX",
    "THIGH_INDEX",
    "PhaseTable",
    "phase_table",
    "TimeScaledReference",
    "knee_torque_core",
]

KNEE_INDEX = np.array([KNEE_COLUMNS["right"], KNEE_COLUMNS["left"]])
THIGH_INDEX = np.array([SEGMENTS.index("right_thigh"), SEGMENTS.index("left_thigh")])


@dataclass(frozen=True)
class PhaseTable:
    """The reference gait on a phase grid ``phase = k / n``, ``k = 0..n-1``.

    Joint arrays are (n, 8) in :data:`.kinematics.JOINTS` order, knee and thigh arrays (n, 2)
    in [right, left] order. Derivatives are by phase (cycles): ``dq_dphase`` in rad/cycle,
    ``d2q_dphase2`` in rad/cycle^2. Torque terms: ``gravity_nm`` in N m, ``velocity_nm_s2`` and
    ``accel_nm_s2`` in N m s^2 (multiplied by a phase rate squared in 1/s^2 and a phase
    acceleration in 1/s^2 they give N m).
    """

    nominal_cycle_time_s: float
    phase: NDArray[np.float64]  # (n,)
    q: NDArray[np.float64]
    dq_dphase: NDArray[np.float64]
    d2q_dphase2: NDArray[np.float64]
    gravity_nm: NDArray[np.float64]  # (n, 2) G(phi): knee torque at rest in the pose
    velocity_nm_s2: NDArray[np.float64]  # (n, 2) V(phi)
    accel_nm_s2: NDArray[np.float64]  # (n, 2) W(phi)
    thigh_angle_rad: NDArray[np.float64]  # (n, 2) thigh from the vertical, flexion positive
    thigh_dangle_dphase: NDArray[np.float64]  # (n, 2) rad/cycle
    stance_right: NDArray[np.bool_]  # (n,)
    double_support: NDArray[np.bool_]  # (n,)
    #: the torque columns at the end of each cell [k, k+1), as the left limit at node k+1
    cell_end: dict = field(default_factory=dict, repr=False)

    @property
    def n(self) -> int:
        return int(self.phase.size)


def _knee_torques(body: BodyModel, q: NDArray, qd: NDArray, qdd: NDArray,
                  stance_right: NDArray, double: NDArray, root: NDArray, g=None,
                  base=None) -> NDArray:
    kin = forward_kinematics(body, q, qd, qdd, stance_right, root, base=base)
    if base is None:  # the paper's contact: its equal split, as before the rollover model
        return inverse_dynamics(body, kin, stance_right, double).torque_nm[:, KNEE_INDEX]
    return inverse_dynamics(body, kin, stance_right, double, rear_share=g.rear_share,
                            foot_patches_x_m=g.foot_patches_x_m).torque_nm[:, KNEE_INDEX]


def _at_rest(b):
    """The root toe's motion at rest: its angle, no rates (the gravity term)."""
    z, z2 = np.zeros_like(b.rate), np.zeros_like(b.vel)
    return BaseMotion(b.angle, z, z, z2, z2)


def _phase_columns(body: BodyModel, unit: GaitSpec, phase: NDArray,
                   nominal_rate_hz: float = 1.0) -> dict[str, NDArray]:
    # either contact model (rollover: the root toe's motion scales with the phase rate as the
    # joints' do; smooth sharing with the feet's reference patches)
    g = gait_samples(body, unit, phase)
    zero = np.zeros_like(g.q)
    sr, ds = g.stance_right, g.double_support
    b = g.base
    rolling = b is not None
    grav = _knee_torques(body, g.q, zero, zero, sr, ds, g.root, g,
                         _at_rest(b) if rolling else None)
    if not rolling:
        full = _knee_torques(body, g.q, g.qd, g.qdd, sr, ds, g.root)
        acc = _knee_torques(body, g.q, zero, g.qd, sr, ds, g.root)
    else:
        # Smooth sharing puts the feet's centres of pressure where the ZMP is, clipped to their
        # patches: the torque is affine in the phase rate squared and acceleration only
        # piecewise. The terms are taken at the nominal rate (and an acceleration of its
        # square), so the table is exact there (and in single support at any rate).
        r0 = float(nominal_rate_hz)
        a0 = r0 * r0
        scaled = BaseMotion(b.angle, b.rate * r0, b.acc * a0, b.vel * r0, b.acc_xy * a0)
        full = grav + (_knee_torques(body, g.q, g.qd * r0, g.qdd * a0, sr, ds, g.root, g,
                                     scaled) - grav) / a0
        accel = BaseMotion(b.angle, np.zeros_like(b.rate), b.rate * a0, np.zeros_like(b.vel),
                           b.vel * a0)
        acc = grav + (_knee_torques(body, g.q, zero, g.qd * a0, sr, ds, g.root, g, accel)
                      - grav) / a0
    kin = forward_kinematics(body, g.q, g.qd, g.qdd, sr, g.root, base=b)
    # the thigh segment's axis runs knee -> hip (pi/2 standing); flexion swings the knee
    # forward (+x), turning the axis counter-clockwise
    return dict(q=g.q, dq_dphase=g.qd, d2q_dphase2=g.qdd, gravity_nm=grav,
                velocity_nm_s2=full - grav, accel_nm_s2=acc - grav,
                thigh_angle_rad=kin.theta[:, THIGH_INDEX] - np.pi / 2,
                thigh_dangle_dphase=kin.omega[:, THIGH_INDEX], stance_right=sr.copy(),
                double_support=ds.copy())


#: Phase (cycles) before a grid node at which its left limit is taken: far above the gait's
#: 1e-9 rounding of contact switches and knots, far below the grid step.
LEFT_LIMIT_PHASE = 1e-7


def phase_table(body: BodyModel, gait: GaitSpec, n: int = 4000) -> PhaseTable:
    """Evaluate the core once, vectorised, on ``n`` phases of one cycle.

    The gait is played over a one-second cycle, so its rates and accelerations are the
    derivatives by phase; the double-support loop is closed as in the controller's reference.
    Each node is also evaluated just before it (:data:`LEFT_LIMIT_PHASE`), in the load case
    and spline piece of the cell that ends there, so interpolation inside a cell never blends
    across a contact switch or a knot (where the torque jumps).

    Raises
    ------
    ValueError
        If ``n`` is below 16.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 16:
        raise ValueError(f"phase table: n must be an integer >= 16, got {n!r}")

    unit = gait.with_cycle_time(1.0)
    phase = np.arange(n) / n
    r0 = 1.0 / gait.cycle_time_s
    at = _phase_columns(body, unit, phase, r0)
    left = _phase_columns(body, unit, np.mod(phase + 1.0 / n - LEFT_LIMIT_PHASE, 1.0), r0)
    return PhaseTable(nominal_cycle_time_s=float(gait.cycle_time_s), phase=phase,
                      cell_end={k: left[k] for k in _TORQUE_COLS}, **at)


_TORQUE_COLS = ("gravity_nm", "velocity_nm_s2", "accel_nm_s2")


def knee_torque_core(body: BodyModel, gait: GaitSpec, phase: NDArray, phase_rate_hz: float,
                     phase_accel_hz_s: float = 0.0) -> NDArray[np.float64]:
    """Knee torques (N, 2) by the core directly at phases of the time-scaled gait.

    The reference for :class:`TimeScaledReference`: the states
    ``(q, q' phi', q'' phi'^2 + q' phi'')`` of the closed-loop gait, through forward kinematics
    and :func:`.dynamics.inverse_dynamics` (about 2 ms a call; not a per-tick path).
    """
    unit = gait.with_cycle_time(1.0)
    g = gait_samples(body, unit, np.asarray(phase, dtype=float) % 1.0)
    r, a = float(phase_rate_hz), float(phase_accel_hz_s)
    base = None
    if g.base is not None:  # the root toe's motion, time-scaled as the joints'
        b = g.base
        base = BaseMotion(b.angle, b.rate * r, b.acc * r * r + b.rate * a, b.vel * r,
                          b.acc_xy * r * r + b.vel * a)
    return _knee_torques(body, g.q, g.qd * r, g.qdd * r * r + g.qd * a, g.stance_right,
                         g.double_support, g.root, g, base)


class TimeScaledReference:
    """Knee reference and feed-forward torque at a (phase, phase rate, phase acceleration).

    Per tick: one index, one interpolation weight and a few float operations on a row of
    plain floats (no numpy), a few microseconds in CPython.

    Parameters
    ----------
    table : the reference on a phase grid (:func:`phase_table`).
    """

    def __init__(self, table: PhaseTable) -> None:
        self.table = table
        n = table.n
        kq = table.q[:, KNEE_INDEX]
        kd = table.dq_dphase[:, KNEE_INDEX]
        kdd = table.d2q_dphase2[:, KNEE_INDEX]
        cols = np.column_stack([kq, kd, kdd, table.gravity_nm, table.velocity_nm_s2,
                                table.accel_nm_s2])  # (n, 12)
        nxt = np.roll(cols, -1, axis=0)
        end = table.cell_end
        if end:  # torques at a cell's end in the cell's own load case (left limits)
            nxt[:, 6:] = np.column_stack([end[c] for c in _TORQUE_COLS])
        # each row with its cell's end, so a tick reads one tuple
        self._rows = [tuple(float(x) for x in np.concatenate([a, b]))
                      for a, b in zip(cols, nxt)]
        self._n = n
        self._peak = float(np.max(np.abs(table.gravity_nm + table.velocity_nm_s2
                                          / table.nominal_cycle_time_s ** 2)))

    @property
    def nominal_peak_torque_nm(self) -> float:
        """Largest knee torque magnitude of the gait at its nominal cycle time (N m)."""
        return self._peak

    def at(self, phase: float, phase_rate_hz: float, phase_accel_hz_s: float = 0.0
           ) -> tuple[float, float, float, float, float, float, float, float]:
        """Knee reference at one phase, plain floats in [right, left] pairs.

        Returns ``(q_r, q_l, qd_r, qd_l, qdd_r, qdd_l, tau_r, tau_l)``: knee angles (rad),
        rates (rad/s), accelerations (rad/s^2) and the required knee torques (N m) of the
        gait time-scaled to ``phase_rate_hz`` (strides per second) and ``phase_accel_hz_s``
        (1/s^2). ``phase`` in cycles, any real (wrapped to [0, 1)).
        """
        x = (phase % 1.0) * self._n
        k = round(x)
        if abs(x - k) > 1e-9:  # off a node (on one, up to rounding, take the node itself)
            k = int(x)
        w = max(x - k, 0.0)
        if k >= self._n:  # phase % 1.0 can round up to 1.0
            k = 0
        r = self._rows[k]
        u = 1.0 - w
        q0 = u * r[0] + w * r[12]
        q1 = u * r[1] + w * r[13]
        d0 = u * r[2] + w * r[14]
        d1 = u * r[3] + w * r[15]
        dd0 = u * r[4] + w * r[16]
        dd1 = u * r[5] + w * r[17]
        s, a = phase_rate_hz, phase_accel_hz_s
        s2 = s * s
        t0 = (u * r[6] + w * r[18]) + s2 * (u * r[8] + w * r[20]) + a * (u * r[10] + w * r[22])
        t1 = (u * r[7] + w * r[19]) + s2 * (u * r[9] + w * r[21]) + a * (u * r[11] + w * r[23])
        return (q0, q1, d0 * s, d1 * s, dd0 * s2 + d0 * a, dd1 * s2 + d1 * a, t0, t1)

    def knee_torque(self, phase: NDArray, phase_rate_hz: NDArray,
                    phase_accel_hz_s: NDArray | float = 0.0) -> NDArray[np.float64]:
        """Vectorised :meth:`at`'s torques: (N, 2) N m at arrays of phases and rates."""
        phase = np.atleast_1d(np.asarray(phase, dtype=float)) % 1.0
        s = np.broadcast_to(np.asarray(phase_rate_hz, dtype=float), phase.shape)
        a = np.broadcast_to(np.asarray(phase_accel_hz_s, dtype=float), phase.shape)
        tb = self.table
        x = phase * self._n
        near = np.round(x)
        k = np.where(np.abs(x - near) <= 1e-9, near, np.floor(x)).astype(np.int64)
        w = np.maximum(x - k, 0.0)[:, None]
        k = k % self._n
        k1 = (k + 1) % self._n

        def lerp(name):
            arr = getattr(tb, name)
            end = tb.cell_end[name][k] if tb.cell_end else arr[k1]
            return (1.0 - w) * arr[k] + w * end

        return (lerp("gravity_nm") + (s * s)[:, None] * lerp("velocity_nm_s2")
                + a[:, None] * lerp("accel_nm_s2"))

