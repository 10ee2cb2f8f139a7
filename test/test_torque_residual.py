"""The driver guard's motion-against-torque check (issue 15, item 5): the momentum residual
against closed forms and an independent integration, and its trip in the guard.

References: a free rotor under constant torque (exact), a pair of pendulums integrated by
scipy's ``solve_ivp`` at tight tolerance (independent of the observer's discretisation), and the
knee plant stepped through the core's own equations of motion (``KneePlant.step_core``, not the
folded rows the driver's model uses) with a known torque injected that the driver does not
report.
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from orthosis_ros.control.drive import knee_model
from orthosis_ros.control.driver_guard import (ACTUATOR_FAULTS, DriverGuard, GuardConfig,
                                               GuardMode, TorqueResidual)


def _rotor_rows(inertia):
    def rows(k, q, qd):
        return np.eye(2) * inertia, np.zeros(2), (True, True)
    return rows


@pytest.mark.parametrize("rate_hz", [100.0, 500.0])
def test_free_rotor_step_response_is_the_first_order_closed_form(rate_hz):
    """A = I, c = 0: q' = q'0 + (tau_a + tau_e) t / I exactly, so the residual of an external
    torque stepping in at step 0 is tau_e (1 - (1 - a)^n), a = 1 - exp(-2 pi f_c dt)."""
    inertia, tau_a, tau_e, fc = 0.4, np.array([12.0, -3.0]), np.array([7.0, -25.0]), 40.0
    dt = 1.0 / rate_hz
    res = TorqueResidual(_rotor_rows(inertia), fc)
    qd = np.array([0.3, -1.0])
    a = 1.0 - math.exp(-2 * math.pi * fc * dt)
    for n in range(1, 30):
        res.begin(0, np.zeros(2), qd, tau_a)
        qd = qd + (tau_a + tau_e) * dt / inertia
        r = res.end(qd, dt)
        np.testing.assert_allclose(r, tau_e * (1 - (1 - a) ** n), rtol=0, atol=1e-9)


@pytest.mark.parametrize("rate_hz", [100.0, 500.0])
def test_pendulums_against_an_independent_integration(rate_hz):
    """Two pendulums (A = m l^2, c = m g l sin q), the applied torque held over each period
    (as a drive's), an external torque of +6 / -9 N m from 0.1 s; the truth from solve_ivp.

    With A and c held over the step from its start, the one-step estimate is off the mean
    external torque by the change of ``c`` within the step, at most
    ``m g l max|q'| dt / 2``; the tolerance is that bound, plus 1e-6 for the integration."""
    m, length, g = np.array([3.0, 5.0]), np.array([0.3, 0.25]), 9.81
    inertia, mgl = m * length ** 2, m * g * length
    dt = 1.0 / rate_hz

    def rows(k, q, qd):
        return np.diag(inertia), mgl * np.sin(q), (True, True)
    res = TorqueResidual(rows, 40.0)
    y = np.array([0.4, -0.2, 0.0, 1.5])  # q (2), qd (2)
    ext = np.array([6.0, -9.0])
    speed_max, worst = 0.0, 0.0
    for k in range(int(0.6 * rate_hz)):
        t = k * dt
        tau_a = np.array([2.0 * math.sin(3 * t), -4.0 + 3.0 * math.cos(2 * t)])
        tau_e = ext if t >= 0.1 - 1e-12 else np.zeros(2)
        res.begin(k, y[:2], y[2:], tau_a)
        sol = solve_ivp(lambda _, s: np.concatenate(
            [s[2:], (tau_a + tau_e - mgl * np.sin(s[:2])) / inertia]), (0, dt), y,
            rtol=1e-11, atol=1e-12)
        y = sol.y[:, -1]
        speed_max = max(speed_max, float(np.abs(y[2:]).max()))
        r = res.end(y[2:], dt)
        if t >= 0.3:  # settled: the filter's lag (40 Hz) is e^-75 gone
            worst = max(worst, float(np.abs(np.array(r) - ext).max()))
    tol = float(mgl.max()) * speed_max * dt / 2 + 1e-6
    assert worst <= tol, (worst, tol)
    assert worst > 0.0  # the check measures something (the discretisation is not exact)


@pytest.fixture(scope="module")
def world():
    from orthosis_ros.core import fourbar as fb
    from orthosis_ros.core.body import load_body
    from orthosis_ros.core.device import dressed_body, load_device_option
    from orthosis_ros.core.gait import load_gait
    from orthosis_ros.core.reference import reference_table
    from orthosis_ros.ros.params import config_path
    mech = fb.load_mechanism(config_path("mechanism_paper.yaml"))
    body = dressed_body(load_body(config_path("body.yaml")),
                        load_device_option(config_path("device.yaml")), mech)
    gait = load_gait(config_path("gait_reduced.yaml"), cycle_time_s=8.0)
    table = reference_table(body, gait, mech, 100.0)
    return body, gait, table


@pytest.mark.parametrize("t0_s, judged", [(1.0, (True, True)), (3.2, (True, False)),
                                          (7.2, (False, True))],
                         ids=["single_support", "double_right_rear", "double_left_rear"])
def test_knee_model_finds_an_injected_torque(world, t0_s, judged):
    """The knee plant stepped through the core's equations of motion (``step_core``: the
    core's ``equations_of_motion``/``inverse_dynamics`` rows), the patient's torque off
    (share, stiffness, damping 0), the device's 40 / -25 N m reported to the observer while the
    plant receives 15 / 30 N m more: the residual is +15 / +30 N m on each knee the model
    judges (both in single support, the rear one in double support; NaN for the front one), to
    the folded rows' agreement with the core's (1e-6 N m) and the filter's settling."""
    from orthosis_ros.sim.plant import KneePlant
    body, gait, table = world
    rate = table.rate_hz
    rows = knee_model(body, gait, table)
    plant = KneePlant(body, gait, table, patient_share=0.0, patient_kp_nm_per_rad=0.0,
                      patient_kd_nm_s_per_rad=0.0, t0_s=t0_s)
    res = TorqueResidual(rows, 40.0)
    device, extra = np.array([40.0, -25.0]), np.array([15.0, 30.0])
    k0 = int(round(t0_s * rate))
    for j in range(12):
        k = k0 + j
        res.begin(k, plant.q.copy(), plant.qd.copy(), device)
        plant.step_core(k / rate, 1.0 / rate, device + extra)
        r = res.end(plant.qd.copy(), 1.0 / rate)
    assert res.judged == judged
    a = 1 - math.exp(-2 * math.pi * 40.0 / rate)
    want = extra * (1 - (1 - a) ** 12)
    for i in (0, 1):
        if judged[i]:
            assert abs(r[i] - want[i]) <= 1e-6, (r, want)
        else:
            assert math.isnan(r[i])


def _guard(rows, **kw):
    kw.setdefault("residual_settle_s", 0.0)
    g = DriverGuard(GuardConfig(rate_hz=100.0, residual_bound_nm=50.0, residual_steps=3,
                                **kw), rows)
    g.heartbeat(0.0, 1, 0, ())
    g.reference(0.0)
    g.command(0.0, (10.0, 10.0))
    return g


def _run(g, steps, tau_e, t0=0.0, inertia=0.4):
    qd = np.zeros(2)
    modes = []
    for n in range(steps):
        now = t0 + n * 0.01
        g.heartbeat(now, 2 + int(now * 1000), 0, ())
        g.reference(now)
        g.command(now, (10.0, 10.0))
        out = g.step(now, np.zeros(2), qd, (0.05, 0.05), False, None, tick=0)
        modes.append(out.mode)
        qd = qd + (np.array(out.knee_torque_nm) + tau_e) * 0.01 / inertia
        g.observe(now, qd, 0.01)
    return modes


def test_guard_trips_after_the_steps_over_the_bound_and_de_energises():
    """At 100 Hz (a = 0.92) an external 80 N m puts the residual over the 50 N m bound from
    the first step: the third step over trips ``torque_residual``, an actuator fault, and the
    next step is OFF at zero torque. 40 N m (under the bound) never trips."""
    assert "torque_residual" in ACTUATOR_FAULTS
    g = _guard(_rotor_rows(0.4))
    assert _run(g, 50, np.array([40.0, 0.0])) == [GuardMode.ASSIST] * 50
    assert not g.latched
    g = _guard(_rotor_rows(0.4))
    modes = _run(g, 6, np.array([0.0, -80.0]))
    assert modes[:3] == [GuardMode.ASSIST] * 3 and modes[3:] == [GuardMode.OFF] * 3, modes
    assert g.latched == {"torque_residual": True}
    assert "over the 50 N m bound for 3 steps" in g.detail["torque_residual"]


def test_the_wearers_expected_share_is_not_a_fault():
    """Assist below 1: the wearer supplies what the gait requires less what the driver
    applies. With the required knee torque from the model (the rows' 4th value, as the
    driver's knee_model gives it: 200 N m) and 10 N m applied, a wearer supplying the other
    190 N m (far over the 50 N m bound) does not trip; a torque 50 N m beyond that share and
    the bound does. Found in a full run: at assist 0.5 the check tripped ``torque_residual``
    mid-gait and de-energised the knee."""
    def rows(k, q, qd):
        return np.eye(2) * 0.4, np.zeros(2), (True, True), (200.0, 200.0)
    g = _guard(rows)
    assert _run(g, 50, np.array([190.0, 190.0])) == [GuardMode.ASSIST] * 50
    assert not g.latched
    # an outside torque the expected share does not cover: 190 expected + 50 bound + 60
    g = _guard(rows)
    modes = _run(g, 6, np.array([190.0, 190.0 + 60.0 + 50.0]))
    assert GuardMode.OFF in modes and g.latched == {"torque_residual": True}
    assert "wearer's expected share 190.0, 190.0 N m" in g.detail["torque_residual"]


def test_guard_judges_only_while_assisting():
    """Holding (here the monitor's STOP_ASSIST), the wearer's torque against the hold is not
    judged: no trip however large."""
    g = _guard(_rotor_rows(0.4))
    g.heartbeat(0.001, 2, 2, ("dbm_below_margin",))
    qd = np.zeros(2)
    for n in range(20):
        now = 0.01 * (n + 1)
        out = g.step(now, np.zeros(2), qd, (0.05, 0.05), True, None, tick=0)
        assert out.mode in (GuardMode.HOLD, GuardMode.RELEASED)
        qd = qd + (np.array(out.knee_torque_nm) + 500.0) * 0.01 / 0.4
        g.observe(now, qd, 0.01)
    assert "torque_residual" not in g.latched
    assert g.residual.n == 0


def test_guard_judges_only_once_assist_has_settled():
    """With ``residual_settle_s`` 0.5 s at 100 Hz, an external 80 N m from the first step is
    judged from the 51st step of assist on (t - t_assist >= 0.5 s): OFF three steps later."""
    g = _guard(_rotor_rows(0.4), residual_settle_s=0.5)
    modes = _run(g, 60, np.array([80.0, 0.0]))
    assert modes[:53] == [GuardMode.ASSIST] * 53 and modes[53:] == [GuardMode.OFF] * 7, \
        modes.index(GuardMode.OFF)


@pytest.mark.parametrize("kw", [dict(residual_bound_nm=0.0), dict(residual_bound_nm=math.nan),
                                dict(residual_steps=0), dict(residual_cutoff_hz=-1.0),
                                dict(residual_settle_s=-1.0)])
def test_guard_config_refuses_bad_residual_settings(kw):
    with pytest.raises(ValueError, match="residual_"):
        GuardConfig(**kw)


def test_driver_parameters_are_validated_with_ranges(tmp_path):
    """The node parameters (sim_driver's, and the control loop's copy of them) have ranges: a
    params file with a bound over 300 N m gives the one-line error naming file, key, value and
    range."""
    from orthosis_ros.nodes import sim_driver
    from orthosis_ros.ros.param_file import ConfigError, check_params_file, load_params_file
    for name, lo, hi in (("residual_bound_nm", 5.0, 300.0), ("residual_steps", 1, 50),
                         ("residual_cutoff_hz", 1.0, 200.0), ("fault_torque_delivery", 0.0, 1.0),
                         ("fault_encoder_offset_rad", -1.0, 1.0)):
        spec = sim_driver.SPECS[name]
        assert (spec.lo, spec.hi) == (lo, hi), name
    f = tmp_path / "bad.yaml"
    f.write_text("sim_driver:\n  ros__parameters:\n    residual_bound_nm: 1000.0\n")
    with pytest.raises(ConfigError) as e:
        check_params_file(load_params_file(f), {"sim_driver": sim_driver.SPECS})
    msg = str(e.value)
    assert "bad.yaml" in msg and "residual_bound_nm" in msg and "1000.0" in msg \
        and "300.0" in msg and "\n" not in msg, msg


def test_knee_model_takes_a_rollover_gait():
    """The driver's model once read the gait with ``evaluate_gait``, which refuses rollover
    contact: a driver on config/gait_upright.yaml failed its configure. Its labels now come
    from the driver's table (the same as evaluate_gait's for the paper gait, checked here);
    rows rooted at the loaded front toe (a rollover plant's) judge no knee in double support."""
    from pathlib import Path

    from orthosis_ros.core import fourbar as fb
    from orthosis_ros.core.body import load_body
    from orthosis_ros.core.gait import evaluate_gait, load_gait
    from orthosis_ros.core.knee_dynamics import MeasuredKneeDynamics
    from orthosis_ros.core.reference import reference_table

    config = Path(__file__).resolve().parents[1] / "config"
    body = load_body(config / "body.yaml")
    mech = fb.load_mechanism(config / "mechanism_paper.yaml")
    paper = load_gait(config / "gait_reduced.yaml")
    table = reference_table(body, paper, mech, 100.0)
    ref = evaluate_gait(paper, table.t_s)
    rows = knee_model(body, paper, table)
    for k in range(table.t_s.size):
        want = (True, True) if not ref.double_support[k] else \
            (True, False) if ref.stance_right[k] else (False, True)
        assert rows(k, np.full(2, 0.3), np.zeros(2))[2] == want, k
    upright = load_gait(config / "gait_upright.yaml")
    table = reference_table(body, upright, mech, 100.0)
    dyn = MeasuredKneeDynamics(body, table, root_at_load=True)
    rows = knee_model(body, upright, table, dyn)
    labels = [rows(k, np.full(2, 0.3), np.zeros(2))[2] for k in range(table.t_s.size)]
    double = np.asarray(table.double_support)
    assert all(lab == (True, True) for lab, d in zip(labels, double) if not d)
    front = np.asarray(dyn.front_rooted)
    assert front.any() and all(labels[k] == (False, False) for k in np.flatnonzero(front))
    _, _, _, required = rows(10, np.full(2, 0.3), np.zeros(2))
    np.testing.assert_array_equal(required, table.knee_torque_nm[10])


@pytest.mark.parametrize("offset_nm", [0.0, 60.0])
@pytest.mark.parametrize("seed", range(6))
def test_quantiles_are_numpys_of_the_same_residuals(seed, offset_nm):
    """The histogram's one-pass quantiles against numpy's of the residuals the observer
    returned (``inverted_cdf``: the smallest value whose share of the samples is at least p),
    rounded up to their 0.25 N m bin's upper edge (the last bin holds everything to and above
    1000 N m), at p = 0 and p = 1 too, unsorted and repeated p, on random residual paths: a
    free rotor under random external torques of several scales (some beyond the histogram's
    range), with or without a steady 60 N m on top (no residual then falls in the first bin),
    and, now and then, a step with one knee not judged (double support: NaN, not counted)."""
    rng = np.random.default_rng(seed)
    dt, inertia = 0.01, 0.3
    obs = [(True, True)]
    res = TorqueResidual(lambda k, q, qd: (np.eye(2) * inertia, np.zeros(2), obs[0]),
                         rng.uniform(20.0, 80.0))
    scale = rng.choice([0.2, 3.0, 40.0, 700.0])
    qd = np.zeros(2)
    got = []
    for n in range(int(rng.integers(1, 3000))):
        obs[0] = (True, bool(rng.random() > 0.1)) if rng.random() < 0.2 else (True, True)
        res.begin(n, np.zeros(2), qd, np.zeros(2))
        qd = qd + (offset_nm + rng.normal(0.0, scale, 2)) * dt / inertia
        got += [abs(x) for x in res.end(qd, dt) if not math.isnan(x)]
    got = np.array(got)
    assert res.n == got.size > 0
    ps = [0.999, 0.0, 0.5, 1.0, 0.9, 0.5, 0.01, 0.99]
    ref = np.quantile(got, ps, method="inverted_cdf")
    edge = np.minimum(np.floor(ref / res.BIN_NM) + 1, res.N_BINS) * res.BIN_NM
    assert res.quantiles(ps) == pytest.approx(edge.tolist(), abs=1e-12)
    assert res.quantiles([1.0]) == [min(math.floor(got.max() / res.BIN_NM) + 1,
                                        res.N_BINS) * res.BIN_NM]
