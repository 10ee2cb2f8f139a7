"""The driver's motion-against-torque model at an uncertain cadence (issue 10 item 6): the
allowance ``control.drive.knee_model`` gives for a wearer whose cadence may be ``u`` away from
the estimate's, against a closed form and the simulated wearer.

References: the residual's own reading for a wearer exactly on the gait at ``gamma_t`` while the
rows are at ``gamma`` (the rows evaluated at the wearer's state, ``A(k) gamma_t^2 q_0'' +
c(k; gamma; q_0, gamma_t q_0') - tau(gamma)``, a quadratic in ``gamma_t``, on a dense grid of
``gamma_t``: the allowance is its largest ``|.|``); and the simulated wearer
(:class:`orthosis_ros.sim.wearer.Wearer`, its own knee rows folded per sample from the core),
walking at 1.15 while the driver's estimate says 1.04 (the README's probed lag).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from orthosis_ros.control.drive import cadence_allowance
from orthosis_ros.control.driver_guard import GuardConfig
from orthosis_ros.core.reference import KNEE_INDEX

from orthosis_ros.control.torque_residual import TorqueResidual
from orthosis_ros.sim.wearer import CadenceSchedule, SensorConfig, Wearer

# the simulated driver's model on each gait at 100 Hz, as test_residual_time_scale builds it
from test_residual_time_scale import _judged, model  # noqa: E402,F401  (model: the fixture)


def _reading(rows, table, k, gamma, gamma_t):
    """The residual's model alone for a wearer on the gait at ``gamma_t``, rows at ``gamma``."""
    K = KNEE_INDEX
    A, c, judged, req, _ = rows(k, table.q[k, K], gamma_t * table.qd[k, K], gamma)
    e = np.asarray(A) @ (gamma_t ** 2 * table.qdd[k, K]) + np.asarray(c) - np.asarray(req)
    return np.where(judged, e, np.nan)


@pytest.mark.parametrize("gamma,u", [(0.9, 0.05), (1.04, 0.11), (1.2, 0.3)])
def test_the_allowance_is_the_models_largest_error_over_the_span(model, gamma, u):
    """At every judged knee of every tick, the cadence allowance equals the largest error of
    the rows at ``gamma`` for a wearer at any ``gamma_t`` within ``u`` (a grid of 401 cadences
    and the quadratic's vertex), to 1e-9 of the largest torque on the paper's equal-split gait.
    On smooth sharing the feet's centre of pressure moves ``A`` with the accelerations, so the
    allowance (taken at the nominal cadence's coefficients) is within 0.05 N m per unit of
    ``gamma^2`` away from 1 there, and never more than 0.1 N m under the reading."""
    body, gait, table, rows = model
    n = table.t_s.size
    grid = np.linspace(max(0.0, gamma - u), gamma + u, 401)
    scale = np.abs(table.knee_torque_nm).max()
    tol = 1e-9 * scale if gait.contact_model != "rollover" else 0.1
    worst, biggest = 0.0, 0.0
    for k in range(n):
        out = rows(k, table.q[k, KNEE_INDEX], table.qd[k, KNEE_INDEX], gamma, u)
        assert len(out) == 6
        allow = np.asarray(out[5])
        if not any(out[2]):
            assert allow.tolist() == [0.0, 0.0]
            continue
        # the quadratic in gamma_t, exactly (three readings), its vertex added to the grid
        e3 = np.array([_reading(rows, table, k, gamma, g) for g in (gamma - u, gamma, gamma + u)])
        for s in (0, 1):
            if not out[2][s]:
                continue
            co = np.polyfit((gamma - u, gamma, gamma + u), e3[:, s], 2)
            pts = list(grid)
            if co[0] != 0 and grid[0] < -co[1] / (2 * co[0]) < grid[-1]:
                pts.append(-co[1] / (2 * co[0]))
            want = np.abs(np.polyval(co, pts)).max()
            worst = max(worst, abs(allow[s] - want))
            biggest = max(biggest, want)
    assert worst <= tol, worst
    assert biggest > 1.0  # not vacuous: a knee reads more than 1 N m somewhere


def test_the_quadratic_is_the_rows_own_reading(model):
    """The closed form behind the allowance, ``alpha (g^2 - gamma^2) + beta1 gamma (g - gamma)``,
    is the rows' reading at cadences off the three it was fitted through (1e-9 of the largest
    torque; on smooth sharing 0.05 N m, as above): checked on every 7th tick at 0.7 and 1.4."""
    body, gait, table, rows = model
    n = table.t_s.size
    gamma = 1.1
    scale = np.abs(table.knee_torque_nm).max()
    tol = 1e-9 * scale if gait.contact_model != "rollover" else 0.05
    for k in range(0, n, 7):
        out = rows(k, table.q[k, KNEE_INDEX], table.qd[k, KNEE_INDEX], gamma, 0.3)
        if not any(out[2]):
            continue
        for g in (0.7, 1.4):
            e = _reading(rows, table, k, gamma, g)
            # the span is symmetric: the farther end of gamma +- |g - gamma| (a hand value)
            u = abs(g - gamma)
            lo = cadence_allowance(gamma, u, (1.0, 1.0), (0.0, 0.0))
            assert lo[0] == pytest.approx((gamma + u) ** 2 - gamma ** 2, abs=1e-12)
            for s in (0, 1):
                if out[2][s]:
                    # the allowance over exactly [gamma, g]'s span bounds this reading
                    a = cadence_allowance(gamma, u, *_coefs(rows, table, k))
                    assert abs(e[s]) <= a[s] + tol, (k, g, e[s], a[s])


def _coefs(rows, table, k):
    """alpha, beta1 of tick k from the rows' own readings at 0, 1 and 2 (gamma = 1)."""
    e = np.array([_reading(rows, table, k, 1.0, g) for g in (0.0, 1.0, 2.0)])
    # e(g) = alpha (g^2 - 1) + beta1 (g - 1): e(0) = -alpha - beta1, e(2) = 3 alpha + beta1
    alpha = (e[0] + e[2]) / 2.0
    beta1 = -e[0] - alpha
    return tuple(np.nan_to_num(alpha).tolist()), tuple(np.nan_to_num(beta1).tolist())


def _walk(body, gait, rows, table, gamma_t: float, gamma: float, u, cycles: float = 1.5,
          lag_ticks: float = 0.0, w=None, where=None):
    """The wearer at ``gamma_t`` times the nominal cadence, the device applying the required
    torque at their true phase and cadence, judged by a TorqueResidual on the driver's ticks
    (their phase less ``lag_ticks``, rounded to the grid) at the estimate's ``gamma`` with the
    uncertainty ``u`` (None: not given) and the phase uncertainty ``w`` ticks (None: not
    given): (|r| - every allowance) per judged knee-step, N m; ``where``, a list, gets each
    step's tick."""
    wearer = Wearer(body, gait, CadenceSchedule.constant(gamma_t),
                    sensors=SensorConfig.ideal(), phase0=0.0)
    plant = wearer.start_plant()
    res = TorqueResidual(rows, 40.0)
    n, dt = table.t_s.size, 1.0 / table.rate_hz
    out = []
    for _ in range(int(cycles * gait.cycle_time_s / gamma_t / dt)):
        phi, rate, acc = wearer.truth(wearer.t_s)
        k = int(round(phi % 1.0 * n - lag_ticks)) % n
        device = np.array(wearer.reference.at(phi, rate, acc)[6:])
        res.begin(k, plant.q.copy(), plant.qd.copy(), device, gamma, u, w)
        wearer.step(dt, device)
        r = res.end(plant.qd.copy(), dt)
        for x, a, p, c in zip(r, res.allowance_nm, res.phase_allowance_nm,
                              res.cadence_allowance_nm):
            if math.isfinite(x):
                out.append(abs(x) - a - p - c)
                if where is not None:
                    where.append(k)
    return np.array(out)


def test_a_wearer_ahead_of_the_estimate_is_judged_within_the_allowance(model):
    """The README's knife edge: the wearer walks at 1.15 while the estimate says 1.04. Without
    an uncertainty the upright gait's rear knee reads within a few N m of the 80 N m bound
    over its other allowances; with the cadence's uncertainty (``u`` = 0.11, the error itself)
    every knee-step is under 1/3 of the bound over them, on both gaits."""
    body, gait, table, rows = model
    bound = GuardConfig().residual_bound_nm
    bare = _walk(body, gait, rows, table, 1.15, 1.04, None)
    covered = _walk(body, gait, rows, table, 1.15, 1.04, 0.11)
    assert covered.size > 500
    assert covered.max() < bound / 3, covered.max()
    if gait.contact_model == "rollover":
        assert bare.max() > 0.75 * bound, bare.max()


def test_the_driver_reads_the_estimates_cadence_sigma_as_the_guards_uncertainty():
    """``gait/estimate``'s eighth value, the EKF's ``sqrt(P[1, 1])`` (strides/s), becomes the
    guard's time-scale uncertainty, ``CADENCE_SIGMAS`` of it in time scale; an estimate
    without one (seven values, NaN: an estimator with no covariance) gives none, and a stale
    estimate neither a time scale nor an uncertainty. The ninth, ``sqrt(P[0, 0])`` (cycles),
    becomes the phase uncertainty, ``PHASE_SIGMAS`` of it in ticks, the same way."""
    import time
    from types import SimpleNamespace

    from std_msgs.msg import Float64MultiArray

    from orthosis_ros.control.phase import PhaseEKF, PhasePortraitEstimator, ThighReference
    from orthosis_ros.nodes.driver_cadence import CADENCE_SIGMAS, PHASE_SIGMAS, DriverCadence

    d = DriverCadence()
    d.gait = SimpleNamespace(cycle_time_s=8.0)
    d.guard = SimpleNamespace(config=GuardConfig())
    d._on_estimate(Float64MultiArray(data=[0.0, 0.1, 0.135, 1.0, 0.8, 0.0, 0.0, 0.01]))
    now = time.monotonic()
    assert d.time_scale(now) == pytest.approx(0.135 * 8.0)
    assert d.time_scale_uncertainty(now) == pytest.approx(CADENCE_SIGMAS * 0.01 * 8.0)
    assert d.time_scale_uncertainty(now + 1.0) is None and d.time_scale(now + 1.0) is None
    for data in ([0.0, 0.1, 0.135, 1.0, 0.8, 0.0, 0.0],
                 [0.0, 0.1, 0.135, 1.0, 0.8, 0.0, 0.0, math.nan]):
        d._on_estimate(Float64MultiArray(data=data))
        assert d.time_scale(time.monotonic()) == pytest.approx(1.08)
        assert d.time_scale_uncertainty(time.monotonic()) is None
    grid = np.arange(64) / 64
    ref = ThighReference(np.cos(2 * np.pi * grid), -2 * np.pi * np.sin(2 * np.pi * grid),
                         0.875, 0.125)
    ekf = PhaseEKF(ref)
    assert ekf.rate_sigma_hz == pytest.approx(math.sqrt(ekf.P[1, 1]), rel=1e-15)
    assert math.isnan(PhasePortraitEstimator(ref).rate_sigma_hz)
    # the ninth value, the phase's sigma (cycles), as ticks of the guard's table
    assert d.phase_uncertainty_ticks(time.monotonic(), 800) is None  # the last had none
    d._on_estimate(Float64MultiArray(data=[0.0, 0.1, 0.135, 1.0, 0.8, 0.0, 0.0, 0.01, 0.003]))
    now = time.monotonic()
    assert d.phase_uncertainty_ticks(now, 800) == pytest.approx(PHASE_SIGMAS * 0.003 * 800)
    assert d.phase_uncertainty_ticks(now + 1.0, 800) is None  # stale, as the time scale
    for bad in (math.nan, -0.1):
        d._on_estimate(Float64MultiArray(data=[0.0, 0.1, 0.135, 1.0, 0.8, 0.0, 0.0, 0.01, bad]))
        assert d.phase_uncertainty_ticks(time.monotonic(), 800) is None
    assert ekf.phase_sigma == pytest.approx(math.sqrt(ekf.P[0, 0]), rel=1e-15)
    assert math.isnan(PhasePortraitEstimator(ref).phase_sigma)


def _changes(rows, n):
    """The ticks whose judged rows differ from the tick before's (on the table's clock)."""
    j = [tuple(x) for x in _judged(rows, n).tolist()]
    return j, [k for k in range(n) if j[k] != j[k - 1]]


@pytest.mark.parametrize("w", [0.0, 0.4, 2.5, 7.0])
def test_a_tick_judges_only_where_its_rows_hold_over_the_phase_uncertainty(model, w):
    """With a phase uncertainty of ``w`` ticks a tick judges its knees only if the judged rows
    are the same over every tick within ``ceil(w + 1/2)`` of it (at least its neighbours), a
    brute-force count over the table's own judged rows; elsewhere it judges as on the table's
    clock."""
    body, gait, table, rows = model
    n = table.t_s.size
    judged, changes = _changes(rows, n)
    assert changes  # not vacuous: the gait switches contact
    m = max(1, math.ceil(w + 0.5))
    for k in range(n):
        out = rows(k, table.q[k, KNEE_INDEX], table.qd[k, KNEE_INDEX], 1.0, 0.1,
                   phase_uncertainty_ticks=w)
        holds = all(judged[(k + i) % n] == judged[k] for i in range(-m, m + 1))
        assert tuple(out[2]) == (judged[k] if holds else (False, False)), (k, w)


def test_a_wearer_ahead_of_the_reference_is_not_judged_across_the_root_switch(model):
    """The false trip of session 9's upright main job: the wearer 2.5 ticks ahead of the
    reference (the EKF's error after the 15 % step reached 3.5 ticks, its 3 sigma 12), the rear
    knee near the front toe taking the root read through the rear-rooted rows. Without the phase
    uncertainty the knee-steps within 3 ticks before a change of the judged rows read over the
    80 N m bound on the upright gait; with it (w = the lag: ceil(w + 1/2) = 3 ticks) none is
    judged there. Elsewhere the smooth phase error stays (README, "The change of the judged
    rows")."""
    body, gait, table, rows = model
    n = table.t_s.size
    _, changes = _changes(rows, n)
    bound = GuardConfig().residual_bound_nm

    def near(ticks):  # within 3 ticks before a change (the wearer may be past it)
        return np.array([any(0 < (c - k) % n <= 3 for c in changes) for k in ticks])

    worst = {}
    for w in (None, 2.5):
        where = []
        e = _walk(body, gait, rows, table, 1.0, 1.0, None, lag_ticks=2.5, w=w, where=where)
        m = near(where)
        worst[w] = e[m].max() if m.any() else -math.inf
    if gait.contact_model == "rollover":
        assert worst[None] > bound, worst
    assert worst[2.5] == -math.inf, worst


@pytest.mark.parametrize("lag", [1.5, 2.5, 3.5, -1.5, -2.5, -3.5])
def test_a_wearer_steadily_off_the_reference_is_judged_within_the_window(model, lag):
    """The smooth phase error (README, "The smooth phase error"): the wearer a steady ``lag``
    ticks ahead of the driver's tick (behind, negative), the device at their own phase. With
    the phase uncertainty ``w`` = ``|lag|`` the phase sensitivity covers every phase within
    ``w + 1/2`` of the tick, and every judged knee-step reads under 1/3 of the 80 N m bound over
    the allowances, on both gaits; most knee-steps are still judged (over 90 % of those judged
    without ``w``). Without it, on the upright gait 2.5 ticks ahead reads over the bound (the
    false trip of an estimator with a steady 25 ms lag)."""
    body, gait, table, rows = model
    bound = GuardConfig().residual_bound_nm
    covered = _walk(body, gait, rows, table, 1.0, 1.0, None, lag_ticks=lag, w=abs(lag))
    bare = _walk(body, gait, rows, table, 1.0, 1.0, None, lag_ticks=lag)
    assert covered.size > 0.9 * bare.size, (covered.size, bare.size)
    assert covered.max() < bound / 3, covered.max()
    if gait.contact_model == "rollover" and lag == 2.5:
        assert bare.max() > bound, bare.max()
