"""Phase estimators against closed forms (a sinusoidal thigh) and the simulated wearer."""

import math

import numpy as np
import pytest

from orthosis_ros.control.phase import (ESTIMATORS, ClockEstimator, EstimatorConfig, PhaseInput,
                                        ThighReference, make_estimator)
from orthosis_ros.core.body import load_body
from orthosis_ros.core.gait import load_gait
from orthosis_ros.core.time_scaling import phase_table
from orthosis_ros.sim.wearer import SensorConfig, Wearer, parse_cadence_schedule

N = 1000
GRID = np.arange(N) / N
A, C, HS = math.radians(25.0), math.radians(10.0), 0.875
SINE = ThighReference(C + A * np.cos(2 * np.pi * GRID), -2 * np.pi * A * np.sin(2 * np.pi * GRID),
                      HS, 0.125)
ESTIMATING = [e for e in ESTIMATORS if e != "clock"]


def sine_inputs(t, rate_hz, phase0=0.0):
    """Closed form: theta = C + A cos(2 pi phi), phi = phase0 + r t; heel down 0.875-1.2."""
    phi = phase0 + rate_hz * t
    theta = C + A * np.cos(2 * np.pi * phi)
    dtheta = -2 * np.pi * A * rate_hz * np.sin(2 * np.pi * phi)
    heel = ((phi - HS) % 1.0) < 0.325
    return phi, [PhaseInput(float(ti), float(a), float(b), bool(h)) for ti, a, b, h
                 in zip(t, theta, dtheta, heel)]


def run(est, inputs):
    return np.array([[e.phase, e.phase_rate_hz, e.confidence]
                     for e in (est.update(x) for x in inputs)])


def wrap(x):
    return (x + 0.5) % 1.0 - 0.5


@pytest.mark.parametrize("name", ESTIMATING)
@pytest.mark.parametrize("rate_hz", [0.125, 0.16, 0.08])
def test_sinusoidal_thigh_gives_the_exact_phase(name, rate_hz):
    # For a pure sinusoid the portrait is a circle (phase = atan2 of the normalised integral
    # and angle), the EKF's and the oscillator's models are exact: after three strides the
    # phase is the closed form's to 0.3 % of a cycle and the cadence to 1 %.
    t = np.arange(0.0, 8.0 / rate_hz, 0.005)
    phi, inputs = sine_inputs(t, rate_hz, phase0=0.1)
    out = run(make_estimator(name, SINE), inputs)
    late = phi - phi[0] >= 3.0
    assert np.abs(wrap(out[late, 0] - phi[late])).max() < 3e-3
    assert np.abs(out[late, 1] / rate_hz - 1).max() < 0.01
    assert out[late, 2].min() > 0.9


@pytest.mark.parametrize("name", ESTIMATING)
def test_time_comes_from_timestamps_not_sample_count(name):
    # The same signal sampled at jittered intervals (2-15 ms): the same phase.
    rng = np.random.default_rng(4)
    t = np.cumsum(rng.uniform(0.002, 0.015, 9000))
    phi, inputs = sine_inputs(t, 0.14)
    out = run(make_estimator(name, SINE), inputs)
    late = phi >= 3.0
    assert np.abs(wrap(out[late, 0] - phi[late])).max() < 4e-3


def test_clock_is_the_fixed_playback():
    est = ClockEstimator(SINE, phase0=0.25)
    for t in (3.0, 3.5, 11.0, 20.01):
        e = est.update(PhaseInput(t, 0.0, 0.0))
    assert abs(e.phase - (0.25 + (20.01 - 3.0) / 8.0) % 1.0) < 1e-12
    assert e.phase_rate_hz == 0.125 and e.confidence == 1.0


@pytest.mark.parametrize("name", ESTIMATING)
def test_confidence_drops_on_standing_still(name):
    t = np.arange(0.0, 40.0, 0.01)
    phi, inputs = sine_inputs(t, 0.125)
    est = make_estimator(name, SINE)
    run(est, inputs)
    assert est.last.confidence > 0.9
    # the thigh stops where it is (the heel stays as it was)
    last = inputs[-1]
    still = [PhaseInput(40.0 + k * 0.01, last.thigh_angle_rad, 0.0, last.heel_right)
             for k in range(1, 600)]
    out = run(est, still)
    # within half a stride (4 s): the thigh's rate peak is held for a fraction of a stride,
    # so that the turning points of a slow stride are not taken for standing
    assert out[400:, 2].max() == 0.0


@pytest.mark.parametrize("name", ESTIMATING)
def test_confidence_drops_on_a_sensor_fault_and_recovers(name):
    t = np.arange(0.0, 40.0, 0.01)
    phi, inputs = sine_inputs(t, 0.125)
    est = make_estimator(name, SINE)
    run(est, inputs[:3000])
    bad = PhaseInput(inputs[3000].t_s, float("nan"), 0.0)
    assert est.update(bad).confidence == 0.0
    # a timestamp that does not increase is a fault too
    assert est.update(inputs[2990]).confidence == 0.0
    out = run(est, inputs[3001:])
    cfg = EstimatorConfig()
    back = int(cfg.fault_recovery_s / 0.01) + 5
    assert out[:int(cfg.fault_recovery_s / 0.01) - 5, 2].max() < 1.0
    assert out[back:, 2].min() > 0.9


@pytest.mark.parametrize("name", ESTIMATING)
def test_confidence_drops_on_a_stumble(name):
    t = np.arange(0.0, 40.0, 0.01)
    phi, inputs = sine_inputs(t, 0.125)
    est = make_estimator(name, SINE)
    run(est, inputs[:3000])
    # the thigh jerks 40 degrees off its path for 0.3 s
    jerk = [PhaseInput(x.t_s, x.thigh_angle_rad + math.radians(40), x.thigh_rate_rad_s,
                       x.heel_right) for x in inputs[3000:3030]]
    out = run(est, jerk)
    assert out[-1, 2] < 0.2


@pytest.mark.parametrize("name", ESTIMATING)
def test_confidence_drops_on_a_phase_jump(name):
    # The heel strikes a quarter cycle away from where the thigh had the phase.
    t = np.arange(0.0, 60.0, 0.01)
    phi, inputs = sine_inputs(t, 0.125)
    est = make_estimator(name, SINE)
    run(est, inputs[:3000])
    t2 = t[3000:]
    phi2, shifted = sine_inputs(t2, 0.125, phase0=0.25)
    out = run(est, shifted)
    strike = np.flatnonzero([x.heel_right for x in shifted])[0]
    assert out[strike, 2] < 0.1


def test_unknown_estimator_names_the_allowed():
    with pytest.raises(ValueError, match="allowed: clock, phase_portrait, ekf"):
        make_estimator("kalman", SINE)


@pytest.mark.parametrize("name", ESTIMATING)
def test_follows_the_simulated_wearer_through_a_cadence_step(name):
    # The wearer (sim) with its default sensor noise, quantisation and delay, walking the
    # configured gait and stepping 25 % faster: steady error <= 2 % of a cycle, back under
    # 3 % within two strides of the step.
    body, gait = load_body("config/body.yaml"), load_gait("config/gait_reduced.yaml")
    table = phase_table(body, gait)
    w = Wearer(body, gait, parse_cadence_schedule("step:1.0,1.25@40s"), stride_cv=0.02,
               sensors=SensorConfig(), rng=np.random.default_rng(2), table=table)
    t = np.arange(0.0, 90.0, 0.01)
    ang, rate = w.sense_thigh(t)
    sw = w.sense_contacts(t)
    inputs = [PhaseInput(float(a), float(b), float(c), *map(bool, s))
              for a, b, c, s in zip(t, ang, rate, sw)]
    out = run(make_estimator(name, ThighReference.from_table(table, gait)), inputs)
    phi = w.phase(t)
    err = np.abs(wrap(out[:, 0] - phi))
    steady = (phi >= 2.0) & (t < 40.0)
    assert np.sqrt(np.mean(err[steady] ** 2)) < 0.02
    after = phi >= float(w.phase(40.0)) + 2.0
    assert err[after].max() < 0.03


def _wearer_inputs(phase0, seconds=10.0):
    body, gait = load_body("config/body.yaml"), load_gait("config/gait_reduced.yaml")
    table = phase_table(body, gait)
    w = Wearer(body, gait, parse_cadence_schedule("constant:1.0"), phase0=phase0,
               sensors=SensorConfig(), rng=np.random.default_rng(3), table=table)
    t = np.arange(0.0, seconds, 0.01)
    ang, rate = w.sense_thigh(t)
    sw = w.sense_contacts(t)
    inputs = [PhaseInput(float(a), float(b), float(c), *map(bool, s))
              for a, b, c, s in zip(t, ang, rate, sw)]
    return ThighReference.from_table(table, gait), w.phase(t), inputs


@pytest.mark.parametrize("name", ["ekf", "adaptive_oscillator"])
def test_a_known_start_is_confident_from_the_first_sample(name):
    # The wearer starts at the gait's phase 0 (the agreed posture) and the estimator is told
    # so: confident at once, within 1 % of the wearer's phase; told nothing, it waits for the
    # first right heel strike (at 0.5 + ds/2 of a cycle: seconds of the 8 s cycle)
    ref, phi, inputs = _wearer_inputs(0.0)
    est = make_estimator(name, ref)
    est.set_known_start(0.0)
    out = run(est, inputs)
    assert out[:, 2].min() >= 0.5
    assert np.abs(wrap(out[:, 0] - phi)).max() < 0.01
    blind = run(make_estimator(name, ref), inputs)
    assert np.all(blind[:200, 2] == 0.0)  # 2 s without the known start


@pytest.mark.parametrize("phase0", [0.05, 0.15, 0.35, 0.7])
def test_a_wrong_known_start_is_refused(phase0):
    # The wearer is not in the agreed posture (starts phase0 cycles on): the first sample's
    # thigh does not fit the reference at phase 0, so the start counts as unknown, and the
    # estimate is never confident while more than 3 % wrong
    ref, phi, inputs = _wearer_inputs(phase0)
    est = make_estimator("ekf", ref)
    est.set_known_start(0.0)
    assert not est.start_fits(inputs[0], 0.0)
    out = run(est, inputs)
    assert out[0, 2] == 0.0
    confident = out[:, 2] >= 0.5
    assert not np.any(confident & (np.abs(wrap(out[:, 0] - phi)) > 0.03))


@pytest.mark.parametrize("name", ESTIMATING)
def test_an_estimate_with_no_new_sample_is_carried_then_not_confident(name):
    # A consumer ticking between samples: the last estimate carried forward at its cadence
    # (closed form phase + rate * age) with its confidence, up to max_age; past it the phase
    # holds at the prediction to max_age and the confidence is 0 (the samples stopped).
    t = np.arange(0.0, 30.0, 0.01)
    phi, inputs = sine_inputs(t, 0.125)
    est = make_estimator(name, SINE)
    last = run(est, inputs)[-1]
    t_last, max_age = inputs[-1].t_s, 0.2
    assert last[2] > 0.9
    for age in (0.0, 0.01, 0.15, 0.2):
        e = est.predict(t_last + age, max_age)
        assert abs(wrap(e.phase - (last[0] + last[1] * age))) < 1e-12
        assert e.confidence == last[2] and e.phase_rate_hz == last[1]
    held = last[0] + last[1] * max_age
    for age in (0.2001, 0.5, 10.0):
        e = est.predict(t_last + age, max_age)
        assert e.confidence == 0.0 and abs(wrap(e.phase - held)) < 1e-12
    # a tick before the newest sample's stamp: the sample's phase, nothing carried back
    assert abs(wrap(est.predict(t_last - 0.05, max_age).phase - last[0])) < 1e-12
    # the sample stream goes on: confident again at once (no fault was taken)
    nxt = sine_inputs(np.array([t_last + 0.01]), 0.125)[1][0]
    assert est.update(nxt).confidence > 0.9


def test_before_the_first_sample_the_prediction_is_the_start():
    est = make_estimator("ekf", SINE)
    e = est.predict(5.0, 0.2)
    assert e is est.last and e.confidence == 0.0
