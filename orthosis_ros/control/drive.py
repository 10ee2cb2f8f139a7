"""One driver step (pure, no rclpy): driver guard -> motor -> plant -> sensing.

The control loop steps the knee drives through :meth:`Drive.step`. The limits are the driver
guard's (:class:`orthosis_ros.control.driver_guard.DriverGuard`, the one the simulated driver
node is a shell over): the torque applied is ``guard.step``'s, clamped through the tick's
transmission ratio, with its watchdog, heartbeat deadman, latch and graded hold/de-energise
reaction; the measured current and winding temperature go back to ``guard.measured`` (a trip
at the current limit). There is no second limit implementation here. The other parts are
handed in: ``plant`` integrates the knees (:class:`orthosis_ros.sim.plant.KneePlant` in
simulation), ``sensors`` reads and delivers (:class:`orthosis_ros.sim.sensors.SensorFaults`),
``thermal(winding_c, pinion_nm, dt_s)`` heats the windings. ``control`` does not import ``sim``:
the simulated parts come in from the shell.
"""

from __future__ import annotations

import bisect
import math
from typing import Any, Callable, NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..core.body import BodyModel
from ..core.analysis import gait_samples
from ..core.drive_limits import DesignLimits
from ..core.gait import GaitSpec, evaluate_gait
from ..core.knee_dynamics import MeasuredKneeDynamics
from ..core.reference import KNEE_INDEX, ReferenceTable
from ..core.time_scaling import knee_torque_core
from .driver_guard import DriverGuard, GuardConfig, GuardMode

__all__ = ["Measurement", "Drive", "guard_config", "design_limits", "knee_model",
           "cadence_allowance", "STALE_REASONS", "SENSITIVITY_OFFSETS_TICKS",
           "SENSITIVITY_STEP_S", "PHASE_UNCERTAINTY_MAX_S"]

_KNEE0, _KNEE1 = (int(i) for i in KNEE_INDEX)

#: the guard's reasons that ``driver/status`` reports as ``watchdog_tripped``
STALE_REASONS = ("stale_command", "stale_reference")


def guard_config(p, pinion_speed_limit_rad_s: float = math.inf) -> GuardConfig:
    """The guard's configuration from the simulated driver's parameters (as the node's) and
    the motor's speed at the pinion [rad/s] (the drivers pass ``config/optimizer.yaml``'s,
    :func:`orthosis_ros.nodes.driver_takeup.driver_guard_config`; inf: none)."""
    return GuardConfig(
        pinion_speed_limit_rad_s=float(pinion_speed_limit_rad_s),
        rate_hz=p["rate_hz"], knee_torque_limit_nm=p["knee_torque_limit_nm"],
        pinion_torque_limit_nm=p["torque_limit_nm"], current_limit_a=p["current_limit_a"],
        torque_constant_nm_per_a=p["torque_constant_nm_per_a"],
        stale_periods=p["stale_periods"], hold_kp_nm_per_rad=p["hold_kp_nm_per_rad"],
        hold_kd_nm_s_per_rad=p["hold_kd_nm_s_per_rad"], ramp_s=p["hold_ramp_s"],
        reset_holdoff_s=p["reset_holdoff_s"],
        residual_bound_nm=p.get("residual_bound_nm", GuardConfig.residual_bound_nm),
        residual_steps=p.get("residual_steps", GuardConfig.residual_steps),
        residual_cutoff_hz=p.get("residual_cutoff_hz", GuardConfig.residual_cutoff_hz),
        residual_settle_s=p.get("residual_settle_s", GuardConfig.residual_settle_s))


def design_limits(p, motor_speed_limit_rad_s: float) -> DesignLimits:
    """What a published design must stay within on the running gait
    (:func:`orthosis_ros.core.drive_limits.check_design`), for every node that takes one up:
    the pinion torque cap of the guard that :func:`guard_config` builds from the same driver
    parameters ``p`` (``torque_limit_nm``, ``current_limit_a``, ``torque_constant_nm_per_a``;
    absent ones at the guard's defaults), and the motor's pinion speed limit [rad/s]
    (:attr:`orthosis_ros.core.optimizer_config.MotorLimits.pinion_speed_limit_rad_s`, from
    ``config/optimizer.yaml``'s motor and gearhead: the optimiser's)."""
    g = GuardConfig(
        pinion_torque_limit_nm=p.get("torque_limit_nm", GuardConfig.pinion_torque_limit_nm),
        current_limit_a=p.get("current_limit_a", GuardConfig.current_limit_a),
        torque_constant_nm_per_a=p.get("torque_constant_nm_per_a",
                                       GuardConfig.torque_constant_nm_per_a))
    return DesignLimits(
        g.pinion_cap_nm, float(motor_speed_limit_rad_s),
        torque_source=(f"the driver's pinion cap (min(torque_limit_nm "
                       f"{g.pinion_torque_limit_nm:g}, {g.current_margin:g} x current_limit_a "
                       f"{g.current_limit_a:g} x torque_constant_nm_per_a "
                       f"{g.torque_constant_nm_per_a:g}))"),
        speed_source="the motor's pinion speed limit (config/optimizer.yaml)")


#: the phases (in ticks of a 100 Hz table, about the tick's own) at which the model's phase
#: sensitivity is taken within half a tick (knee_model's notes): eighths of a tick
#: (:data:`SENSITIVITY_STEP_S`), the tick itself and, where a knot of the gait falls on it,
#: either side of it (1e-8 of the cycle: the Akima acceleration steps at a knot); a wider phase
#: uncertainty continues the same grid, and every knot in the window is sampled either side
SENSITIVITY_OFFSETS_TICKS = (-0.5, -0.375, -0.25, -0.125, -8e-6, 0.0, 8e-6, 0.125, 0.25, 0.375,
                             0.5)
#: the largest spacing (s on the table's clock) of the phases the model's phase sensitivity is
#: sampled at: an eighth of a 100 Hz tick; at other rates the tick's largest unit fraction
#: within it (half a tick at 500 Hz)
SENSITIVITY_STEP_S = 1.25e-3
#: the widest phase uncertainty (s on the table's clock: 15 ticks at 100 Hz, 75 at 500 Hz) the
#: driver's model judges a knee under (its phase sensitivity is tabulated over it at start-up);
#: a wider one judges no knee (knee_model's notes)
PHASE_UNCERTAINTY_MAX_S = 0.15


def knee_model(body: BodyModel, gait: GaitSpec, table: ReferenceTable,
               dynamics: MeasuredKneeDynamics | None = None, *,
               phase_sensitivity: bool = False,
               max_phase_uncertainty_s: float = PHASE_UNCERTAINTY_MAX_S):
    """The driver's model of the knees for the motion-against-torque check
    (:class:`orthosis_ros.control.driver_guard.TorqueResidual`): ``rows(k, q, qd, time_scale)``
    gives the knees' rows ``A`` (2, 2), ``c`` (2,) of the equations of motion at tick ``k`` of
    ``table``'s grid with the measured knees (the other joints on the reference gait, as
    ``gait/reference`` carries it: :class:`orthosis_ros.core.knee_dynamics.MeasuredKneeDynamics`)
    and which knees they judge: both in single support, the rear one in double support (the
    front knee's torque goes into the loop through both feet), the knee torques (2,) the gait
    requires there, for the wearer's expected share, and, with a ``time_scale``, the model's
    own phase sensitivity (2,) N m, and, with an ``uncertainty`` ``u`` of the time scale, the
    model's error over ``gamma +- u`` (2,) N m (notes). ``dynamics``: those rows already folded
    on the same samples (the simulated plant's, which has them: folding costs ~0.3 ms a tick
    at start-up).

    ``time_scale``: None for a reference on the table's own clock (the rows are the table's
    and the phase is the tick's: sensitivity 0); else the cadence ``gamma`` the reference
    carries over the table's (a phase estimate's ``phase_rate * cycle_time_s``), and the rows
    are the gait time-scaled by it (``MeasuredKneeDynamics.knee_rows``, ``time_scale``), the
    required torque ``G + gamma^2 V`` (``G`` the model's torque in the tick's pose held still,
    ``V`` the rest of the table's: exact where the torque is affine in the rates' products and
    the accelerations, everywhere but where smooth sharing's centre of pressure reaches a
    patch's end) and, with ``phase_sensitivity`` (the driver of a wearer whose phase is
    estimated), the sensitivity below, over the phase uncertainty ``rows(...,
    phase_uncertainty_ticks=w)`` (at most ``max_phase_uncertainty_s`` on the table's clock,
    :data:`PHASE_UNCERTAINTY_MAX_S`; beyond it no knee is judged); without it 0.

    Notes
    -----
    The phase sensitivity. The rows are taken at the tick's phase ``phi_k`` while the wearer
    is anywhere within half a tick of it (the tick is their phase rounded to the table's
    grid; the rows of a step are held from its start, as the plant's), and with an estimated
    phase ``w`` ticks more either side (``phase_uncertainty_ticks``, the estimator's 3 sigma).
    For a wearer exactly on the gait at ``phi`` the residual then reads the model alone,

        e_k(phi) = A(k) q''(phi) + c(k; q(phi), q'(phi)) - tau(phi),

    the knees' state and the required torque ``tau`` of ``phi`` (0 at ``phi_k``;
    ``benchmarks/residual_phase_sensitivity.py`` tabulates it). Gravity does not scale with
    the cadence, every other term (velocity products, accelerations) goes with ``gamma^2``,
    so ``e_k(phi; gamma) = e_G(phi) + gamma^2 e_V(phi)`` and
    ``|e_k| <= max |e_G| + gamma^2 max |e_V|`` over the window ``|phi - phi_k| <= w + 1/2``
    ticks: that is the sensitivity, per knee (``e_G`` the model at ``gamma = 0`` against the
    core's ``G(phi)``, ``e_V`` its change to ``gamma = 1`` against the core's ``tau(phi)``; the
    gait's states and torques from the core,
    :func:`orthosis_ros.core.time_scaling.knee_torque_core`). The maxima are sampled every
    :data:`SENSITIVITY_STEP_S` (eighths of a tick at 100 Hz: :data:`SENSITIVITY_OFFSETS_TICKS`
    within the half tick) and either side of every tick and every knot of the gait (the Akima
    acceleration steps there; between them it is linear); ``test_residual_time_scale`` and
    ``test_residual_phase_window`` check the bound at sixteenths of a tick (at 500 Hz at
    eighths). It is all tabulated at start-up (:func:`_phase_table`: per tick, the running
    maxima over the window's half-width in steps, up to ``max_phase_uncertainty_s``,
    vectorised over the window's knee states by
    :meth:`~orthosis_ros.core.knee_dynamics.MeasuredKneeDynamics.knee_rows_many`; 0.6-1 s at
    100 Hz, 3-5 s at 500 Hz), so a tick is a look-up of its row at the window ``w + 1/2``
    rounded up to a step. A phase uncertainty over
    ``max_phase_uncertainty_s`` judges no knee (the strict side against a false trip: the
    check is blind there, and the window would widen the bound past use anyway).

    The bound assumes the rows' form is the tick's over the window. Where the judged rows
    change between neighbouring ticks (a contact switch; with rollover the front toe taking
    the root once it carries most of the load, after which the rear knee's own inertia
    vanishes with its share) the wearer may be in the other form: a knee's acceleration under
    the front-rooted rows read through the rear-rooted ones gave -210 N m a quarter tick from
    the switch at 1.25 times the cadence (``test_residual_time_scale``). So with the
    sensitivity a tick next to such a change judges no knee (two to four ticks per switch).

    The change of the judged rows, at an uncertain phase (``rows(..., phase_uncertainty_ticks=
    w)``, the estimator's, in ticks). The wearer may be ``w`` ticks from the reference's tick,
    and half a tick more by its rounding: a tick judges only while the judged rows are the same
    over every tick within ``ceil(w + 1/2)`` of it (w = 0 or None: the neighbours, as above).
    On the upright gait the EKF's phase error reached 3.5 ticks in the cycle after a 15 %
    cadence step (its sigma there 4 ticks); read through the rear-rooted rows, the front-rooted
    wearer gave -371 N m two ticks before the root switch, and a false trip. The window of the
    phase sensitivity is the same ``w + 1/2`` (above), so within it the form holds and the
    sensitivity bounds a wearer on the gait anywhere in it (README, "The smooth phase error").

    The cadence's uncertainty (``rows(k, q, qd, gamma, u)``: a sixth value, (2,) N m). The
    estimate's ``gamma`` lags the wearer's ``gamma_t`` after a change of pace. For a wearer on
    the gait at ``gamma_t``, ``q = q_0``, ``q' = gamma_t q_0'``, ``q'' = gamma_t^2 q_0''`` at
    the knees, the residual reads the rows at ``gamma`` against the torque required at
    ``gamma`` (the expected share is judged above that):

        d(gamma_t) = A q'' + c(gamma; q, q') - tau(gamma)
                   = alpha (gamma_t^2 - gamma^2) + beta1 gamma (gamma_t - gamma),

    with ``alpha = A q_0'' + kappa`` (``kappa`` the velocity products of the knees' own rates,
    ``c`` at the other joints still less gravity) and ``beta1`` the products of the knees'
    rates with the other joints' at the nominal cadence (``c`` at ``q_0'`` less ``c`` at rest
    less ``kappa``, both at ``gamma = 1``): ``c`` is gravity, plus the knees' own products
    (scale-free), plus their cross products with the other joints' rates (by ``gamma``), plus
    the other joints' products and accelerations (by ``gamma^2``, which cancel against
    ``tau(gamma)``). Gravity does not move, and the knees' own part is
    ``d tau / d gamma = 2 gamma (A q_0'' + velocity products)`` for the knees: the other
    joints are in the rows at ``gamma``. The allowance is the largest ``|d|`` over ``gamma_t``
    in ``gamma +- u`` (:func:`cadence_allowance`, exact: a quadratic), and the phase
    sensitivity is taken at ``(gamma + u)^2``. ``alpha`` and ``beta1`` are taken once per tick
    at the table's state and the nominal cadence; with smooth load sharing ``A`` itself moves
    with the accelerations (the feet's couple), 0.05 N m per unit of ``gamma^2`` on the
    upright gait (``test_residual_cadence``: equal to the reading to 1e-9 on the paper's
    gait, to 0.1 N m on the upright).
    """
    if table.double_support is not None and table.stance_right is not None:
        double, right = table.double_support, table.stance_right  # either contact model
    else:
        ref = evaluate_gait(gait, table.t_s)
        double, right = ref.double_support, ref.stance_right
    dyn = MeasuredKneeDynamics(body, table) if dynamics is None else dynamics
    # rows rooted at the front (loaded) toe in double support (a rollover plant's): the rear
    # knee's row is not the one judged there, and neither knee is
    front = getattr(dyn, "front_rooted", None)
    both, rear_r, rear_l, none = (True, True), (True, False), (False, True), (False, False)
    judged = [both if not d else none if front is not None and front[k] else
              rear_r if sr else rear_l
              for k, (d, sr) in enumerate(zip(np.asarray(double).tolist(),
                                              np.asarray(right).tolist()))]

    required = np.asarray(table.knee_torque_nm, dtype=float).tolist()
    n = len(required)
    # at an estimated phase the wearer may be in the neighbouring tick's load case: a tick
    # next to a change of the judged rows (a contact switch, the front toe taking the root)
    # judges no knee (the rows' form itself is uncertain there; the notes)
    reach = _constant_reach(judged)  # ticks each side over which a tick's judged rows hold
    zero = np.zeros(2)
    still: dict[int, tuple[float, float]] = {}  # tick -> the model's torque in its pose, still
    cad: dict[int, tuple] = {}  # tick -> ((alpha right, left), (beta1 right, left)) N m
    table_rate = float(table.rate_hz)
    cap_s = float(max_phase_uncertainty_s)
    if not (math.isfinite(cap_s) and 0.0 <= cap_s <= 0.5 * table.t_s.size / table_rate):
        raise ValueError(f"max_phase_uncertainty_s must be finite, >= 0 and at most half the "
                         f"cycle ({0.5 * table.t_s.size / table_rate:g} s), got "
                         f"{max_phase_uncertainty_s!r}")
    w_max = cap_s * table_rate  # ticks
    # the sensitivity's sampling step, a unit fraction of a tick (1/8 at 100 Hz)
    step = 1.0 / max(1, math.ceil(1.0 / (SENSITIVITY_STEP_S * table_rate) - 1e-9))
    window = (_phase_table(dyn, body, gait, n, judged, reach, w_max, step)
              if phase_sensitivity else None)
    sens_rows, sens_start = window if window is not None else (None, None)

    def gravity(k: int) -> tuple[float, float]:
        g = still.get(k)
        if g is None:
            g = still[k] = tuple(dyn.knee_torque(k, table.q[k, KNEE_INDEX], zero,
                                                 time_scale=0.0).tolist())
        return g

    def cadence_terms(k: int) -> tuple:
        # the residual's reading for a wearer on the gait at gamma_t, rows at gamma:
        # alpha (gamma_t^2 - gamma^2) + beta1 gamma (gamma_t - gamma), per knee (the notes)
        out = cad.get(k)
        if out is None:
            q0, v0 = table.q[k, KNEE_INDEX], table.qd[k, KNEE_INDEX]
            a0 = table.qdd[k, KNEE_INDEX]
            A1, c_v = dyn.knee_rows(k, q0, v0)  # the other joints at the nominal cadence
            c_0 = dyn.knee_rows(k, q0, zero)[1]
            kappa = dyn.knee_rows(k, q0, v0, time_scale=0.0)[1] - np.asarray(gravity(k))
            alpha = np.asarray(A1) @ a0 + kappa
            beta1 = np.asarray(c_v) - np.asarray(c_0) - kappa
            out = cad[k] = (tuple(alpha.tolist()), tuple(beta1.tolist()))
        return out

    if window is not None:
        # the driver of an estimated phase: every tick's still torque and cadence terms now,
        # not lazily in the tick that first needs them (~0.1-0.3 ms each)
        for k in range(n):
            gravity(k)
            if any(judged[k]):
                cadence_terms(k)

    def rows(k: int, q, qd, time_scale: float | None = None,
             uncertainty: float | None = None, *, phase_uncertainty_ticks: float | None = None):
        if time_scale is None:  # the table's clock: no phase sensitivity to give
            A, c = dyn.knee_rows(k, q, qd)
            return A, c, judged[k], required[k]
        gamma = float(time_scale)
        A, c = dyn.knee_rows(k, q, qd, time_scale=gamma)
        s2 = gamma * gamma
        g0, g1 = gravity(k)
        r0, r1 = required[k]
        req = (g0 + s2 * (r0 - g0), g1 + s2 * (r1 - g1))
        u = 0.0
        if uncertainty is not None and math.isfinite(uncertainty) and uncertainty > 0:
            u = float(uncertainty)
        extra = () if uncertainty is None else ((0.0, 0.0),)  # the cadence allowance
        if window is None:
            if u > 0 and any(judged[k]):
                extra = (cadence_allowance(gamma, u, *cadence_terms(k)),)
            return (A, c, judged[k], req, (0.0, 0.0), *extra)
        w = 0.0  # None or NaN: none given, the half tick; inf: over the cap
        if phase_uncertainty_ticks is not None and not math.isnan(phase_uncertainty_ticks):
            w = max(0.0, float(phase_uncertainty_ticks))
        if w > w_max or not any(judged[k]) or reach[k] < max(1, math.ceil(w + 0.5)):
            # next to a change of the judged rows, or a phase too uncertain for the table
            return (A, c, none, req, (0.0, 0.0), *extra)
        if u > 0:
            extra = (cadence_allowance(gamma, u, *cadence_terms(k)),)
        # the model's largest error over the window, its half-width rounded up to a step
        # (the reach above keeps it within the tick's own bins)
        eg0, eg1, ev0, ev1 = sens_rows[sens_start[k] + math.ceil((w + 0.5) / step - 1e-9)
                                       ].tolist()
        # at an uncertain cadence, the phase sensitivity at the fastest the wearer may walk
        s2 = (gamma + u) ** 2
        return (A, c, judged[k], req, (eg0 + s2 * ev0, eg1 + s2 * ev1), *extra)
    rows.max_phase_uncertainty_ticks = w_max if phase_sensitivity else None
    rows.phase_table_nbytes = 0 if window is None else sens_rows.nbytes
    return rows


def _constant_reach(judged: list) -> list[int]:
    """For each tick of a cyclic table, the most ticks ``m`` either side over which its entry
    of ``judged`` holds (``judged[(k + i) % n] == judged[k]`` for every ``|i| <= m``; ``n``
    for a table that never changes)."""
    n = len(judged)
    changes = [k for k in range(n) if judged[k] != judged[k - 1]]  # differs from the tick before
    if not changes:
        return [n] * n
    out = []
    for k in range(n):
        j = bisect.bisect_right(changes, k)  # the first change after k, cyclically
        ahead = (changes[j % len(changes)] - k) % n or n
        behind = (k - changes[j - 1]) % n + 1  # back to the tick before the last change
        out.append(min(ahead, behind) - 1)
    return out


def cadence_allowance(gamma: float, uncertainty: float, alpha, beta1) -> tuple[float, float]:
    """The largest ``|alpha (g^2 - gamma^2) + beta1 gamma (g - gamma)|`` per knee over the
    wearer's cadence ``g`` in ``[max(0, gamma - u), gamma + u]`` (N m): the residual's model
    error for a wearer on the gait at ``g`` while the rows are at ``gamma``
    (:func:`knee_model`'s notes, "The cadence's uncertainty"). ``alpha``, ``beta1`` (2,) N m;
    the largest of a quadratic that is 0 at ``gamma``: at an end of the interval or at its
    vertex."""
    lo, hi = max(0.0, gamma - uncertainty), gamma + uncertainty
    out = []
    for a, b in zip(alpha, beta1):
        bg = b * gamma

        def f(g: float) -> float:
            return abs(a * (g * g - gamma * gamma) + bg * (g - gamma))
        m = max(f(lo), f(hi))
        if a != 0.0:
            v = -bg / (2.0 * a)
            if lo < v < hi:
                m = max(m, f(v))
        out.append(m)
    return out[0], out[1]


#: how far either side of a knot (cycles) its two sides are sampled: ten times the gait's own
#: snapping of a time to a knot (1e-9 of the cycle, ``core.gait``; 1e-6 of a tick, as before,
#: is within it at 500 Hz, where the sample before a knot read the piece after it)
_EDGE_CYCLES = 1e-8


def _gait_phases(gait: GaitSpec, n: int, step: float) -> NDArray:
    """The phases (ticks of an ``n``-tick table, in ``[0, n)``, sorted) the model's phase
    sensitivity is sampled at: every ``step`` (a unit fraction of a tick: every tick among
    them), and either side (:data:`_EDGE_CYCLES`) of every knot of the gait (the left leg's
    half a cycle later when it mirrors the right) and contact event: the Akima accelerations
    step there."""
    per = round(1.0 / step)
    grid = np.arange(n * per) / per
    knots = np.asarray(gait.knot_time_s, dtype=float) / gait.cycle_time_s
    if gait.left is None:
        knots = np.concatenate((knots, knots + 0.5))
    events = np.asarray(list((gait.events or {}).values()), dtype=float)
    edges = np.mod(np.concatenate((knots, events)), 1.0) * n
    eps = _EDGE_CYCLES * n
    phases = np.concatenate((grid, edges - eps, edges + eps))
    return np.unique(np.mod(phases, n))


def _gait_states(body: BodyModel, gait: GaitSpec, phase: NDArray) -> tuple:
    """The gait at ``phase`` (cycles), by the core (vectorised, at start-up): knee angles,
    rates and accelerations at the nominal cadence, the torque held still ``G`` and the
    required torque, each (len(phase), 2)."""
    rate = 1.0 / gait.cycle_time_s
    g = gait_samples(body, gait.with_cycle_time(1.0), phase)
    return (g.q[:, KNEE_INDEX], g.qd[:, KNEE_INDEX] * rate, g.qdd[:, KNEE_INDEX] * rate * rate,
            knee_torque_core(body, gait, phase, 0.0), knee_torque_core(body, gait, phase, rate))


def _phase_table(dyn: MeasuredKneeDynamics, body: BodyModel, gait: GaitSpec, n: int,
                 judged: list, reach: list[int], w_max_ticks: float, step: float
                 ) -> tuple[NDArray, list[int]]:
    """The model's phase sensitivity per tick and window (:func:`knee_model`'s notes), at
    start-up: rows (m, 4) of ``max |e_G|`` right, left and ``max |e_V|`` right, left (N m)
    over the wearer's phases within ``b * step`` ticks of the tick, and each tick's first row
    (its bin ``b`` = 0; -1 for a tick that judges no knee). A tick has the bins up to
    ``(w_max_ticks + 1/2) / step`` or, where the judged rows change closer than that, to the
    ``reach`` over which they hold (the tick judges none with a wider window)."""
    nb = math.ceil((w_max_ticks + 0.5) / step - 1e-9) + 1
    parts, start, used = [], [-1] * n, 0
    phases = _gait_phases(gait, n, step)  # ticks
    q, qd, qdd, grav, tau = _gait_states(body, gait, phases / n)
    size = phases.size
    ext = np.concatenate((phases - n, phases, phases + n))  # cyclic
    zero = None
    for k in range(n):
        if not any(judged[k]) or reach[k] < 1:
            continue
        # the widest window the tick ever judges with: the judged rows hold over it
        top = min(nb - 1, math.ceil(min(w_max_ticks + 0.5, reach[k]) / step - 1e-9))
        # the closed window |phi - phi_k| <= top * step: at its edge the phase itself, and the
        # inner side of a knot or tick there, not the outer (past a change of the judged rows
        # at the edge, the other form)
        half = top * step + 1e-9
        lo = np.searchsorted(ext, k - half, side="left")
        hi = np.searchsorted(ext, k + half, side="right")
        i = np.arange(lo, hi) % size
        off = np.abs(ext[lo:hi] - k)
        bins = np.clip(np.ceil(off / step - 1e-7).astype(int), 0, top)
        if zero is None or zero.shape[0] != i.size:
            zero = np.zeros((i.size, 2))
        c0 = dyn.knee_rows_many(k, q[i], zero, time_scale=0.0)[1]
        A1, c1 = dyn.knee_rows_many(k, q[i], qd[i])
        g0 = c0 - grav[i]
        e_v = np.einsum("mij,mj->mi", A1, qdd[i]) + c1 - tau[i] - g0
        acc = np.zeros((top + 1, 4))
        np.maximum.at(acc, bins, np.abs(np.hstack((g0, e_v))))
        parts.append(np.maximum.accumulate(acc, axis=0))
        start[k], used = used, used + top + 1
    return (np.concatenate(parts) if parts else np.zeros((0, 4))), start


class Measurement(NamedTuple):
    """What the driver reports for one step: the stamp (ns) of the tick it answers, the knee
    angles (rad, as the encoders read them) and rates (rad/s), (2,) arrays, the device torques
    (N m) and the motor currents (A), pairs of floats; each [right, left]."""

    stamp_ns: int
    q_rad: NDArray
    qd_rad_s: NDArray
    device_nm: tuple[float, float]
    current_a: tuple[float, float]


class Drive:
    """The two knee drives stepped once per tick, under a :class:`DriverGuard`.

    Parameters
    ----------
    p : Mapping
        The simulated driver's parameters (``rate_hz``, ``torque_constant_nm_per_a``,
        ``fault_torque_saturation_nm``, ``fault_current_offset_a``, ...).
    table : ReferenceTable
        Its ``dknee_dpinion`` column is the transmission of each tick (replace the attribute to
        take up a new four-bar).
    guard : DriverGuard
        The limits and the reaction; its inputs (:meth:`DriverGuard.command`,
        :meth:`DriverGuard.reference`, :meth:`DriverGuard.heartbeat`) are the caller's.
    plant, sensors, thermal
        See the module notes.
    winding_c : NDArray
        Initial winding temperatures (2,) deg C.
    """

    def __init__(self, p, table: ReferenceTable, guard: DriverGuard, plant, sensors,
                 thermal: Callable[[NDArray, NDArray, float], NDArray],
                 winding_c: NDArray) -> None:
        self.p, self.table, self.guard = p, table, guard
        self.plant, self.sensors, self.thermal = plant, sensors, thermal
        self.winding_c = np.array(winding_c, dtype=float)
        self.out = None  # the guard's last output
        self.enc = None  # what the encoders read after the last step (q, qd)
        #: the last step's winding temperatures, device, patient and pinion torques and
        #: currents as plain float pairs (no arrays are built per step; the properties below
        #: give them as arrays)
        self._floats = (self.winding_c.tolist(), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0),
                        (0.0, 0.0))
        self._row_table, self._row_cache = None, {}
        for k in range(table.t_s.size):  # the start-up table's rows now, not in the loop
            self._table_row(table, k)

    @property
    def device_nm(self) -> NDArray:
        """The device's knee torques (2,) N m applied in the last step."""
        return np.array(self._floats[1])

    @property
    def patient_nm(self) -> NDArray:
        """The wearer's knee torques (2,) N m in the last step (the plant's, less the
        device's)."""
        return np.array(self._floats[2])

    @property
    def pinion_nm(self) -> NDArray:
        """The pinion torques (2,) N m of the last step."""
        return np.array(self._floats[3])

    @property
    def current_a(self) -> NDArray:
        """The motor currents (2,) A of the last step."""
        return np.array(self._floats[4])

    def _table_row(self, tb: ReferenceTable, k: int) -> tuple:
        """Tick ``k``'s transmission ratios [right, left], double support and reference knee
        rates of ``tb``, as plain floats: read from the arrays once per tick of a table
        (kept while ``tb`` is the drive's table; a new one starts a new cache)."""
        if tb is not self._row_table:
            self._row_table, self._row_cache = tb, {}
        row = self._row_cache.get(k)
        if row is None:
            ref_qd = tb.qd[k].tolist()
            row = self._row_cache[k] = (
                tb.dknee_dpinion[k].tolist(),
                tb.double_support is not None and bool(tb.double_support[k]),
                (ref_qd[_KNEE0], ref_qd[_KNEE1]))
        return row

    def _rate(self, qd) -> NDArray:
        """The encoders' knee rates (the sensors' faults on them, when they have any)."""
        rate = getattr(self.sensors, "read_rate", None)
        return np.array(qd, dtype=float) if rate is None else rate(qd)

    def command(self, knee_torque_nm, now_s: float) -> None:
        """A knee torque command (2,) N m at ``now_s`` (monotonic s), to the guard."""
        self.guard.command(now_s, knee_torque_nm)

    def status(self, now_s: float) -> tuple[float, ...]:
        """``driver/status`` values (``DRIVER_STATUS_LABELS`` order, as the driver node's)."""
        g, out = self.guard, self.out
        mode = g.level() if out is None else out.mode
        caps = (0.0, 0.0) if out is None else out.knee_cap_nm
        zero = mode != GuardMode.ASSIST and mode != GuardMode.HOLD
        latched = g.latched
        w, d, pt, pn, cu = self._floats
        return (float(bool(latched) and any(r in latched for r in STALE_REASONS)), float(zero),
                *w, *d, *pt, float(mode), float(bool(latched)),
                float(bool(latched) and any(latched.values())),
                float(now_s - g.last_active_s <= 1.0 / self.p["rate_hz"]),
                *pn, *cu, *caps, g.scale, float(g.heartbeat_seq or 0))

    def step(self, t_cycle_s: float, now_s: float, stamp_ns: int, payload: Any = None) -> list:
        """Advance one period from phase time ``t_cycle_s`` under the guard's output.

        Returns the readings delivered now (:class:`Measurement`, or ``payload(m)`` of each
        when given), oldest first: none while the injected latency holds them or one was
        dropped.
        """
        # plain floats for the two knees (numpy on (2,) arrays costs a microsecond a call;
        # the guard, the plant and the thermal model all take sequences)
        p = self.p
        rate = p["rate_hz"]
        dt = 1.0 / rate
        tb = self.table
        k = int(round(t_cycle_s * rate)) % tb.t_s.size
        ratio, double, ref_qd = self._table_row(tb, k)
        plant = self.plant
        if self.enc is None:  # the encoders' first reading
            self.enc = (self.sensors.read(plant.q), self._rate(plant.qd))
        q, qd = self.enc
        out = self.guard.step(now_s, q, qd, ratio, double, ref_qd, tick=k)
        self.out = out
        d0, d1 = out.knee_torque_nm
        p0, p1 = out.pinion_torque_nm
        sat = p.get("fault_torque_saturation_nm", 0.0)
        if sat > 0:  # a weak drive: less, never more
            p0, p1 = min(max(p0, -sat), sat), min(max(p1, -sat), sat)
            c0, c1 = out.knee_cap_nm
            d0 = p0 / ratio[0] if c0 > 0.0 else 0.0
            d1 = p1 / ratio[1] if c1 > 0.0 else 0.0
        # a transmission that delivers only a fraction of the torque it reports
        share = p.get("fault_torque_delivery", 1.0)
        delivered = (d0 * share, d1 * share)
        plant.step(t_cycle_s, dt, delivered)
        kt, offset = p["torque_constant_nm_per_a"], p.get("fault_current_offset_a", 0.0)
        i0, i1 = p0 / kt + offset, p1 / kt + offset
        self.winding_c = self.thermal(self.winding_c, (p0, p1), dt)
        winding = self.winding_c.tolist()
        guard = self.guard
        guard.measured(now_s, (i0, i1), winding)
        sensors = self.sensors
        q = sensors.read(plant.q)
        qd = self._rate(plant.qd)
        guard.observe(now_s, qd, getattr(plant, "last_dt_s", dt))
        self.enc = (q, qd)
        applied = plant.applied_torque_nm
        a0, a1 = applied.tolist() if isinstance(applied, np.ndarray) else \
            (float(applied[0]), float(applied[1]))
        device, current = (d0, d1), (i0, i1)
        self._floats = (winding, device, (a0 - delivered[0], a1 - delivered[1]), (p0, p1),
                        current)
        m = Measurement(stamp_ns, q, qd, device, current)
        return sensors.send(now_s, m if payload is None else payload(m))
