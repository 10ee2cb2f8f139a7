"""Safety logic of the monitor node (pure, no rclpy): measured ZMP/DBM, graded latched trips.

Graded response: ``WARN`` (DBM under the warning margin; not latched) -> ``STOP_ASSIST``
(zero device torque: DBM under the margin, stale inputs, out-of-range angle) -> ``DE_ENERGISE``
(non-finite values, torque/speed/current over their limits, or a stop that persists for
``escalate_after`` evaluations). A condition must hold for ``debounce_count`` consecutive
evaluations to trip; a trip latches until :meth:`SafetyLogic.reset`, which is refused while a
condition still holds. The exception is :data:`UNLATCHED`: a gait-phase estimate below
``min_phase_confidence`` stops assist while it holds and clears by itself (standing still is
not a fault to be reset, nor one to escalate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

from ..core.body import SEGMENTS, BodyModel
from ..core.dynamics import segment_inertia
from ..core.analysis import gait_samples
from ..core.gait import GaitSpec
from ..core.kinematics import build_chain, forward_kinematics
from ..core.reference import KNEE_INDEX
from ..core.zmp import dynamic_balance_margin, support_polygon, zmp_x

__all__ = ["SafetyLevel", "SafetyLimits", "SafetyLogic", "SafetyTrip", "measured_balance",
           "MeasuredBalance", "CONDITION_LEVEL", "UNLATCHED", "RESET_IGNORES", "StuckEncoder",
           "STUCK_REFERENCE_SPEED_RAD_S",
           "ENCODER_RESOLUTION_RAD"]


class SafetyLevel(IntEnum):
    OK = 0
    WARN = 1
    STOP_ASSIST = 2
    DE_ENERGISE = 3


class SafetyTrip(RuntimeError):
    """Raised by callers that want an exception for a latched trip."""


CONDITION_LEVEL = {
    "dbm_warn": SafetyLevel.WARN,
    "dbm_below_margin": SafetyLevel.STOP_ASSIST,
    "stale_input": SafetyLevel.STOP_ASSIST,
    "out_of_range": SafetyLevel.STOP_ASSIST,
    "non_finite": SafetyLevel.DE_ENERGISE,
    "over_torque": SafetyLevel.DE_ENERGISE,
    "over_speed": SafetyLevel.DE_ENERGISE,
    "over_current": SafetyLevel.DE_ENERGISE,
    # the gait-phase estimate is not confident (standing, a stumble, a phase jump, a sensor
    # fault): no assist while it holds
    "phase_unconfident": SafetyLevel.STOP_ASSIST,
    # issue 15: a writer without this run's token, the driver's own latch (a restarted
    # monitor starts tripped by it), a frozen encoder, an applied torque over the limit
    "foreign_writer": SafetyLevel.STOP_ASSIST,
    "driver_latched": SafetyLevel.STOP_ASSIST,
    "encoder_stuck": SafetyLevel.DE_ENERGISE,
    "applied_over_torque": SafetyLevel.DE_ENERGISE,
}

#: Conditions that stop assist only while they hold: no latch, no escalation to DE_ENERGISE
#: (standing still is no fault), and assist comes back when they clear.
UNLATCHED = frozenset({"phase_unconfident"})

#: conditions a reset does not wait for: the driver's latch clears only after the monitor's
#: reset (the driver checks its own conditions and hold-off then)
RESET_IGNORES = frozenset({"driver_latched"})


@dataclass(frozen=True)
class SafetyLimits:
    dbm_margin_m: float = 0.02
    dbm_warn_m: float = 0.03
    knee_torque_limit_nm: float = 300.0
    knee_speed_limit_rad_s: float = 10.0
    motor_current_limit_a: float = 40.0
    knee_angle_min_rad: float = -0.2
    knee_angle_max_rad: float = 2.2
    debounce_count: int = 1
    escalate_after: int = 50
    min_phase_confidence: float = 0.0  # below: phase_unconfident; 0 = not checked
    #: a reset is refused unless every stop-level condition has been clear this long (s);
    #: only with the evaluation times given (SafetyLogic.update/reset ``now_s``)
    reset_holdoff_s: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_phase_confidence <= 1.0:
            raise ValueError(f"min_phase_confidence must be in [0, 1], got "
                             f"{self.min_phase_confidence!r}")
        if self.dbm_warn_m < self.dbm_margin_m:
            raise ValueError("dbm_warn_m must be >= dbm_margin_m")
        if self.knee_angle_min_rad >= self.knee_angle_max_rad:
            raise ValueError("knee_angle_min_rad must be < knee_angle_max_rad")
        if self.debounce_count < 1 or self.escalate_after < 1:
            raise ValueError("debounce_count and escalate_after must be >= 1")
        if not self.reset_holdoff_s >= 0:
            raise ValueError("reset_holdoff_s must be >= 0")


def measured_balance(body: BodyModel, gait: GaitSpec, t_s: float, knee_q_rad: NDArray,
                     knee_qd_rad_s: NDArray) -> tuple[float, float]:
    """ZMP x (m) and DBM (m) with the reference gait at ``t_s`` and the measured knees."""
    g = gait_samples(body, gait, t_s, close=False)
    q, qd = g.q.copy(), g.qd.copy()
    q[0, KNEE_INDEX], qd[0, KNEE_INDEX] = knee_q_rad, knee_qd_rad_s
    # rollover contact: the root toe keeps its reference motion (g.base) and the support
    # polygon is the reference feet's (the measured knees move the body above the stance foot)
    kin = forward_kinematics(body, q, qd, g.qdd, g.stance_right, g.root, base=g.base)
    z = zmp_x(body, kin)
    lo, hi = _support(body, g)
    return float(z[0]), float(dynamic_balance_margin(z, lo, hi)[0])


def _support(body: BodyModel, g) -> tuple[NDArray, NDArray]:
    """Rear and front edges (N,) of the support polygon of gait samples ``g``, m."""
    if g.support_x_m is not None:  # rollover: from the sole points on the floor
        return g.support_x_m[:, 0], g.support_x_m[:, 1]
    return support_polygon(body, g.contact, g.root[:, 0], g.front_root[:, 0])


class MeasuredBalance:
    """:func:`measured_balance` one tick at a time on the grid ``t_k = k / rate_hz``.

    The reference gait is evaluated once, vectorised, at every tick of one cycle; per tick
    only the knees change the state, so each row holds the stance tree's segment angles and
    rates without the knees, the segment accelerations, the root and the support polygon.
    A call is a few 9-element numpy operations and one (18, 18) @ (18, 2) product (~10 us
    instead of ~0.4 ms); off-grid times call :func:`measured_balance`.

    Notes
    -----
    The same equations as :func:`orthosis_ros.core.kinematics.forward_kinematics` and
    :func:`.core.zmp.zmp_x`: with ``theta = A q + b`` of the stance tree and ``a, b`` its COM
    coefficients, ``c - r0 = W [cos theta; sin theta]`` and ``c'' = W [P; R]``,
    ``W = [[a, -b], [b, a]]``, ``P = -sin theta theta'' - cos theta theta'^2``,
    ``R = cos theta theta'' - sin theta theta'^2``;
    ``x_zmp = sum m (x (y'' + g) - x'' y) + I theta'') / sum m (y'' + g)``.
    """

    def __init__(self, body: BodyModel, gait: GaitSpec, rate_hz: float) -> None:
        ticks = gait.cycle_time_s * rate_hz
        n = int(round(ticks))
        if not np.isfinite(rate_hz) or rate_hz <= 0 or n < 1 or abs(ticks - n) > 1e-6:
            raise ValueError(f"rate_hz={rate_hz!r} must give a whole number of ticks per "
                             f"{gait.cycle_time_s} s cycle")
        self.body, self.gait, self.rate_hz = body, gait, float(rate_hz)
        m, inertia = segment_inertia(body)
        self._m, self._g = m, body.gravity_m_s2
        self._mg = float(m.sum() * body.gravity_m_s2)
        zero = np.zeros((len(SEGMENTS), 2))
        trees = {}
        for side in ("right", "left"):
            tree = build_chain(body, side)
            coef = np.stack([tree.coef.get(f"{s}_com", zero) for s in SEGMENTS])
            a, b = coef[..., 0], coef[..., 1]
            trees[side == "right"] = (tree, np.block([[a, -b], [b, a]]))
        g = gait_samples(body, gait, np.arange(n) / rate_hz, close=False)
        lo, hi = _support(body, g)
        # rollover contact: the root toe's reference angle, rate and acceleration add to every
        # segment's, its tip's acceleration to every COM's (zero for the paper's flat toe)
        if g.base is not None:
            b_ang, b_rate, b_acc, b_lin = g.base.angle, g.base.rate, g.base.acc, g.base.acc_xy
        else:
            b_ang = b_rate = b_acc = np.zeros(n)
            b_lin = np.zeros((n, 2))
        # per stance side, folded (see at_tick): the knee columns of theta and omega for
        # [theta + pi/2, theta, theta + pi, theta + pi/2, omega, omega] (sin of the first four
        # gives [cos; sin] and [-sin; cos]), and [K; m W_x; m W_y] with K = Q - Q^T,
        # Q = sum_i m_i W_x,i^T W_y,i
        nseg = len(SEGMENTS)
        folded = {}
        for right, (tree, W) in trees.items():
            D = tree.A[:, KNEE_INDEX]
            big = np.zeros((6 * nseg, 4))
            big[:4 * nseg, :2] = np.vstack([D] * 4)
            big[4 * nseg:, 2:] = np.vstack([D] * 2)
            wx, wy = W[:nseg], W[nseg:]
            Q = (m[:, None] * wx).T @ wy
            folded[right] = (big, np.vstack([Q - Q.T, m @ wx, m @ wy]), m @ wx)
        offset = np.concatenate([np.full(nseg, np.pi / 2), np.zeros(nseg), np.full(nseg, np.pi),
                                 np.full(nseg, np.pi / 2)])
        self._mass = float(m.sum())
        # per tick, vectorised over the ticks of each stance side
        right = np.asarray(g.stance_right, dtype=bool)
        theta0, omega0, alpha = (np.empty((n, nseg)) for _ in range(3))
        for side in (True, False):
            tree = trees[side][0]
            idx = right == side
            D = tree.A[:, KNEE_INDEX]
            alpha[idx] = g.qdd[idx] @ tree.A.T
            theta0[idx] = g.q[idx] @ tree.A.T + tree.b - g.q[idx][:, KNEE_INDEX] @ D.T
            omega0[idx] = g.qd[idx] @ tree.A.T - g.qd[idx][:, KNEE_INDEX] @ D.T
        theta0 += np.asarray(b_ang, dtype=float)[:, None]
        omega0 += np.asarray(b_rate, dtype=float)[:, None]
        alpha += np.asarray(b_acc, dtype=float)[:, None]
        base = np.hstack([np.tile(theta0, 4) + offset, omega0, omega0])
        alpha2 = np.hstack([alpha, alpha])
        i_alpha = alpha @ inertia
        b_lin = np.asarray(b_lin, dtype=float)
        self._rows = [(base[k], *folded[bool(right[k])][:1], alpha2[k],
                       *folded[bool(right[k])][1:], float(g.root[k, 0]), float(g.root[k, 1]),
                       float(i_alpha[k]), float(lo[k]), float(hi[k]),
                       float(b_lin[k, 0]), float(b_lin[k, 1])) for k in range(n)]

    def tick_index(self, t_s: float) -> int | None:
        """Row for ``t_s``, or None off the grid."""
        x = t_s * self.rate_hz
        k = round(x)
        if abs(x - k) > 1e-6:
            return None
        return k % len(self._rows)

    def at_tick(self, k: int, knee_q_rad, knee_qd_rad_s) -> tuple[float, float]:
        """ZMP x (m) and DBM (m) at tick ``k`` with the measured knees (2,) [right, left].

        With ``f = [cos theta; sin theta]`` and ``pr = [P; R]`` the COM positions from the
        root are ``W f``, the accelerations ``W pr`` (plus the root tip's own acceleration
        ``(b_x, b_y)`` with rollover contact); so ``sum m (x y'' - x'' y)`` is the bilinear form
        ``f^T (Q - Q^T) pr`` plus the root's terms, ``sum m y'' = m W_y pr + M b_y`` and
        ``sum m x = m W_x f + M x_root``: three fixed-size products per tick.
        """
        return self._at(k, np.concatenate((knee_q_rad, knee_qd_rad_s)))

    def _at(self, k: int, x) -> tuple[float, float]:
        """:meth:`at_tick` of ``x`` (4,): the knee angles then the knee rates."""
        base, big, alpha2, KW, wx, rx, ry, i_alpha, lo, hi, bx, by = self._rows[k]
        n2 = alpha2.size
        ang = base + big @ x
        s = np.sin(ang[:2 * n2])
        f, fp = s[:n2], s[n2:]
        w = ang[2 * n2:]
        pr = fp * alpha2 - f * (w * w)
        v = KW @ pr
        max_, may = float(v[n2]), float(v[n2 + 1])  # sum m x'', sum m y'' (from the root)
        mx_f = float(wx @ f)
        num = float(f @ v[:n2]) + rx * may - ry * max_ \
            + self._g * (mx_f + rx * self._mass) + i_alpha
        if bx or by:  # the root tip accelerates (rollover): its terms of the same sums
            my_f = float(KW[n2 + 1] @ f)
            num += by * mx_f - bx * my_f + self._mass * (rx * by - bx * ry)
            may += self._mass * by
        z = num / (may + self._mg)
        return z, min(z - lo, hi - z)

    def __call__(self, t_s: float, knee_q_rad, knee_qd_rad_s) -> tuple[float, float]:
        """ZMP x and DBM (m) at phase time ``t_s``: the grid's row, else the core."""
        k = self.tick_index(t_s)
        if k is None:
            return measured_balance(self.body, self.gait, t_s, np.asarray(knee_q_rad, float),
                                    np.asarray(knee_qd_rad_s, float))
        if type(knee_q_rad) is list and type(knee_qd_rad_s) is list:  # the loop's floats
            return self._at(k, np.array(knee_q_rad + knee_qd_rad_s))
        return self.at_tick(k, np.asarray(knee_q_rad, float),
                            np.asarray(knee_qd_rad_s, float))


def _floats(v) -> list[float]:
    """``v`` (a number, sequence or array) as a flat list of floats."""
    t = type(v)
    if (t is list or t is tuple) and len(v) == 2 and type(v[0]) is float \
            and type(v[1]) is float:  # the loop's knee pairs: already plain floats
        return v
    if isinstance(v, np.ndarray):
        return v.ravel().tolist() if v.dtype == np.float64 else \
            v.astype(float).ravel().tolist()
    if isinstance(v, (list, tuple)):
        return [float(x) for x in np.ravel(v)] if any(
            isinstance(x, (list, tuple, np.ndarray)) for x in v) else [float(x) for x in v]
    return [float(v)]


@dataclass
class SafetyLogic:
    limits: SafetyLimits = field(default_factory=SafetyLimits)
    latched: SafetyLevel = SafetyLevel.OK
    latched_reasons: tuple[str, ...] = ()
    _counts: dict = field(default_factory=dict)
    _stop_count: int = 0
    _last_conditions: frozenset = frozenset()
    _last_bad_s: dict = field(default_factory=dict)  # condition -> when it last held (s)

    def conditions(self, *, dbm_m: float | None = None, knee_q_rad=None, knee_qd_rad_s=None,
                   knee_torque_nm=None, motor_current_a=None, stale: bool = False,
                   phase_confidence: float | None = None) -> set[str]:
        """The set of condition names that hold for these inputs (None: not checked)."""
        # plain floats: a dozen numpy reductions over two-element arrays were ~30 us of CPU
        # per evaluation, the largest part of the control loop's safety step
        lim = self.limits
        out: set[str] = set()
        if phase_confidence is not None and lim.min_phase_confidence > 0 and not (
                float(phase_confidence) >= lim.min_phase_confidence):  # NaN included
            out.add("phase_unconfident")
        q, qd, tau, cur = (None if v is None else _floats(v) for v in
                           (knee_q_rad, knee_qd_rad_s, knee_torque_nm, motor_current_a))
        dbm = None if dbm_m is None else float(dbm_m)
        isfinite = math.isfinite
        given = [v for v in (q, qd, tau, cur) if v]
        if (dbm is not None and not isfinite(dbm)) or not all(
                all(map(isfinite, v)) for v in given):
            out.add("non_finite")
            return out | ({"stale_input"} if stale else set())
        if stale:
            out.add("stale_input")
        if dbm is not None:
            if dbm < lim.dbm_margin_m:
                out.add("dbm_below_margin")
            elif dbm < lim.dbm_warn_m:
                out.add("dbm_warn")
        # every value is finite here: the extremes decide each check
        if q and (min(q) < lim.knee_angle_min_rad or max(q) > lim.knee_angle_max_rad):
            out.add("out_of_range")
        if qd and max(map(abs, qd)) > lim.knee_speed_limit_rad_s:
            out.add("over_speed")
        if tau and max(map(abs, tau)) > lim.knee_torque_limit_nm:
            out.add("over_torque")
        if cur and max(map(abs, cur)) >= lim.motor_current_limit_a:  # at the limit: a clamp
            out.add("over_current")  # at it must trip
        return out

    def update(self, conditions: set[str], now_s: float | None = None) -> SafetyLevel:
        """One evaluation: debounce, grade, latch; returns the level in force. ``now_s``
        (monotonic s) dates the conditions for the reset's hold-off."""
        if not conditions and not self._last_conditions and self._counts:
            # nothing holds now nor held last time: every count stays 0, nothing trips; only
            # a latched stop's persistence count restarts (the general path's result, without
            # its dozen dict updates per evaluation)
            if self.latched == SafetyLevel.STOP_ASSIST:
                self._stop_count = 0
            return max(self.latched, SafetyLevel.OK)
        if now_s is not None:
            for name in conditions:
                if CONDITION_LEVEL[name] >= SafetyLevel.STOP_ASSIST:
                    self._last_bad_s[name] = now_s
        for name in CONDITION_LEVEL:
            self._counts[name] = self._counts.get(name, 0) + 1 if name in conditions else 0
        self._last_conditions = frozenset(conditions)
        tripped = [n for n in conditions if self._counts[n] >= self.limits.debounce_count]
        held = max((CONDITION_LEVEL[n] for n in tripped if n in UNLATCHED),
                   default=SafetyLevel.OK)
        tripped = [n for n in tripped if n not in UNLATCHED]
        level = max((CONDITION_LEVEL[n] for n in tripped), default=SafetyLevel.OK)
        if level >= SafetyLevel.STOP_ASSIST and level > self.latched:
            self.latched = level
            self.latched_reasons = tuple(sorted(n for n in tripped
                                                if CONDITION_LEVEL[n] >= SafetyLevel.STOP_ASSIST))
        if self.latched == SafetyLevel.STOP_ASSIST:
            self._stop_count = self._stop_count + 1 if level >= SafetyLevel.STOP_ASSIST else 0
            if self._stop_count >= self.limits.escalate_after:
                self.latched = SafetyLevel.DE_ENERGISE
                self.latched_reasons += ("persistent_stop",)
        return max(self.latched, level, held)

    def reset(self, now_s: float | None = None) -> tuple[bool, str]:
        """Clear the latch unless a stop-level condition still holds, or (with ``now_s``) one
        held within the last ``reset_holdoff_s``."""
        active = sorted(n for n in self._last_conditions
                        if CONDITION_LEVEL[n] >= SafetyLevel.STOP_ASSIST
                        and n not in UNLATCHED and n not in RESET_IGNORES)
        if active:
            return False, "refused: still active: " + ", ".join(active)
        hold = self.limits.reset_holdoff_s
        if now_s is not None and hold > 0:
            recent = sorted(n for n, t in self._last_bad_s.items()
                            if now_s - t < hold and n not in RESET_IGNORES)
            if recent:
                ago = min(now_s - self._last_bad_s[n] for n in recent)
                return False, (f"refused: {', '.join(recent)} held {ago:.2f} s ago, within the "
                               f"{hold:g} s hold-off")
        previous = self.latched
        self.latched, self.latched_reasons, self._stop_count = SafetyLevel.OK, (), 0
        return True, f"reset from {previous.name}"


#: Four least significant bits of the knees' 14-bit absolute encoders (rad).
ENCODER_RESOLUTION_RAD = 4 * 2 * math.pi / 2**14

#: The reference knee speed (rad/s) above which a reading that does not change is a frozen
#: encoder, for the monitor (``StuckEncoder(min_step_rad=STUCK_REFERENCE_SPEED_RAD_S / rate)``)
#: and the driver's guard (``GuardConfig.stuck_reference_speed_rad_s``) alike. Below it a
#: working encoder can hold one reading for tens of milliseconds: at an 8 s cycle a knee near
#: its extreme stays on one LSB while a reference a few mrad off it turns (seen: 2.2-2.9 mrad
#: over five ticks at 100 Hz, 0.06 rad/s, in the default run on the upright gait, a false
#: DE_ENERGISE:encoder_stuck). A slow freeze is the driver's motion-against-torque check's
#: (``torque_residual``), which trips on it within 10 periods.
STUCK_REFERENCE_SPEED_RAD_S = 0.2


class StuckEncoder:
    """A frozen encoder: the same reading, bit for bit, ``steps`` evaluations running while the
    reference knee angle moves by more than ``min_step_rad`` per evaluation and, since the
    reading froze, by more than ``min_change_rad`` in all (a real encoder's reading then changes
    too: 2 mrad per 10 ms at 0.2 rad/s, far over its resolution). The second condition keeps a
    still knee whose reference creeps (the upright gait's stance knee, held at 17.3 deg through
    single support: about 1e-5 rad per 10 ms) from reading as stuck: a reading below the
    encoder's resolution cannot change. The monitor builds it with ``min_step_rad`` at
    :data:`STUCK_REFERENCE_SPEED_RAD_S` per joint state, the driver guard's own speed gate."""

    def __init__(self, steps: int = 5, min_step_rad: float = 1e-5,
                 min_change_rad: float = ENCODER_RESOLUTION_RAD) -> None:
        if steps < 2:
            raise ValueError("steps must be >= 2")
        self.steps, self.min_step_rad = steps, min_step_rad
        self.min_change_rad = float(min_change_rad)
        self._last = self._last_ref = self._ref_at_freeze = None
        self._count = 0

    def update(self, knee_q_rad, reference_q_rad) -> bool:
        """True while the encoder reads as stuck (``reference_q_rad``: the commanded reference
        knee angles, None when there is none)."""
        q = tuple(float(x) for x in knee_q_rad)
        ref = None if reference_q_rad is None else tuple(float(x) for x in reference_q_rad)
        moving = ref is not None and self._last_ref is not None and max(
            abs(a - b) for a, b in zip(ref, self._last_ref)) > self.min_step_rad
        if moving and q == self._last:
            if self._count == 0:
                self._ref_at_freeze = self._last_ref
            self._count += 1
        else:
            self._count = 0
        self._last, self._last_ref = q, ref
        if self._count < self.steps - 1:
            return False
        return max(abs(a - b) for a, b in zip(ref, self._ref_at_freeze)) > self.min_change_rad
