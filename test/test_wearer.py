"""The simulated wearer: cadence schedule, phase, sensors and the knees under torque."""

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import quad

from orthosis_ros.core.body import load_body
from orthosis_ros.core.gait import evaluate_gait, load_gait
from orthosis_ros.core.time_scaling import phase_table
from orthosis_ros.sim.plant import KneePlant
from orthosis_ros.sim.wearer import (CadenceSchedule, SensorConfig, Wearer, contact_switches,
                                     heel_strike_phases, parse_cadence_schedule, quantise)

BODY = load_body("config/body.yaml")
GAIT = load_gait("config/gait_reduced.yaml")
TABLE = phase_table(BODY, GAIT)
SPECS = ["constant:0.8", "step:1.0,1.25@8s", "step:1.0,0.75@5s,1.4@20s",
         "ramp:0.6,1.4@10s-30s", "stop:1.0,0@10s-11s,1.0@16s-17.5s"]


@pytest.mark.parametrize("spec", SPECS)
def test_schedule_phase_is_the_integral_of_the_cadence(spec):
    # Reference: adaptive quadrature of the factor itself (breakpoints given to quad).
    w = Wearer(BODY, GAIT, parse_cadence_schedule(spec), table=TABLE)
    r0 = 1.0 / GAIT.cycle_time_s
    for t in (0.0, 3.3, 8.0, 10.5, 12.25, 16.9, 29.0, 45.0):
        expected = r0 * quad(lambda x: float(w.schedule.factor(x)), 0.0, t, limit=200,
                             points=[5, 8, 10, 11, 16, 17.5, 20, 30])[0] if t > 0 else 0.0
        assert abs(float(w.phase(t)) - expected) < 1e-9, t


def test_phase_with_stride_variability_is_the_integral_of_the_phase_rate():
    w = Wearer(BODY, GAIT, parse_cadence_schedule("step:1.0,1.25@20s"), stride_cv=0.05,
               rng=np.random.default_rng(3), table=TABLE)
    t = np.linspace(0.0, 60.0, 600001)
    rate = w.phase_rate(t)
    integral = np.concatenate([[0.0], np.cumsum((rate[1:] + rate[:-1]) / 2 * np.diff(t))])
    # the rate jumps at stride boundaries and at the step: trapezoid error <= jump * h / 2 each
    assert np.abs(w.phase(t) - integral).max() < 2e-5
    factors = np.asarray(w._strides.factor)
    assert 0.02 < factors.std() < 0.09 and np.all(np.abs(factors - 1) <= 0.15)
    # the per-tick scalar path gives the same numbers as the arrays
    for tk in (0.0, 7.77, 20.0, 33.3, 59.9):
        assert_allclose(w.truth(tk), (w.phase(np.array([tk]))[0], rate[int(tk * 1e4)],
                                      w.phase_accel(np.array([tk]))[0]), rtol=1e-12, atol=1e-12)
    # per stride the rate ratio to the schedule is that stride's own factor
    i = np.floor(w.phase(t)).astype(int)
    assert_allclose(rate / (w.schedule.factor(t) / GAIT.cycle_time_s), factors[i], rtol=1e-12)
    # seeded: the same generator seed gives the same wearer
    w2 = Wearer(BODY, GAIT, parse_cadence_schedule("step:1.0,1.25@20s"), stride_cv=0.05,
                rng=np.random.default_rng(3), table=TABLE)
    assert_allclose(w2.phase(t[::1000]), w.phase(t[::1000]), rtol=0, atol=0)


@pytest.mark.parametrize("spec, message", [
    ("", "empty"),
    ("walk:1.0", "unknown kind 'walk'"),
    ("step:fast", "first piece 'fast'"),
    ("step:1.0,1.25", "piece '1.25' must be 'factor@time'"),
    ("step:1.0,1.25@8s,1.0@4s", "before the previous change ends"),
    ("ramp:1.0,1.4@10s-5s", "must end after it starts"),
    ("step:1.0,4.0@8s", r"factors must lie in \[0, 3.0\]"),
    ("constant:1.0,1.2@3s", "'constant' takes one factor"),
])
def test_schedule_errors_name_the_piece(spec, message):
    with pytest.raises(ValueError, match=message):
        parse_cadence_schedule(spec)


def test_schedule_forms():
    s = parse_cadence_schedule("step:1.0,1.25@8s")
    assert_allclose(s.factor([0.0, 7.999, 8.0, 100.0]), [1.0, 1.0, 1.25, 1.25])
    r = parse_cadence_schedule("ramp:1.0,1.4@10s-30s")
    assert_allclose(r.factor([5.0, 10.0, 20.0, 30.0, 40.0]), [1.0, 1.0, 1.2, 1.4, 1.4])
    assert_allclose(r.factor_rate([5.0, 20.0, 35.0]), [0.0, 0.02, 0.0])
    assert_allclose(CadenceSchedule.constant(0.7).integral(10.0), 7.0)


def test_sensor_delay_and_quantisation_exactly_as_configured():
    sensors = SensorConfig(encoder_noise_rad=0.0, encoder_lsb_rad=1e-3, encoder_delay_s=0.005,
                           imu_angle_noise_rad=0.0, imu_angle_lsb_rad=2e-3,
                           imu_rate_noise_rad_s=0.0, imu_rate_lsb_rad_s=5e-3,
                           imu_delay_s=0.02, contact_delay_s=0.03)
    w = Wearer(BODY, GAIT, parse_cadence_schedule("step:1.0,1.3@3s"), sensors=sensors,
               table=TABLE)
    t = np.arange(0.05, 12.0, 0.01)
    ang, rate = w.sense_thigh(t)
    true_ang, true_rate = w.thigh(t - 0.02)
    assert_allclose(ang, np.round(true_ang / 2e-3) * 2e-3, rtol=0, atol=1e-15)
    assert_allclose(rate, np.round(true_rate / 5e-3) * 5e-3, rtol=0, atol=1e-15)
    assert np.abs(ang - true_ang).max() <= 1e-3 + 1e-15  # half an LSB
    assert np.array_equal(w.sense_contacts(t), w.contacts(t - 0.03))
    # encoders: the plant's knees 5 ms earlier, quantised (1 ms steps: the delay is 5 steps)
    qs = []
    for _ in range(60):
        qs.append(w.plant.q.copy() if w.plant is not None else None)
        w.step(0.001, np.zeros(2))
    hist = np.array([q for q in qs[1:]] + [w.plant.q])
    got = w.sense_knees(w.t_s)
    assert_allclose(got, np.round(hist[-6] / 1e-3) * 1e-3, rtol=0, atol=1e-15)


def test_sensor_noise_has_the_configured_spread():
    sensors = SensorConfig(imu_angle_noise_rad=0.01, imu_angle_lsb_rad=0.0,
                           imu_rate_noise_rad_s=0.05, imu_rate_lsb_rad_s=0.0, imu_delay_s=0.0)
    w = Wearer(BODY, GAIT, None, sensors=sensors, rng=np.random.default_rng(7), table=TABLE)
    t = np.arange(0.0, 80.0, 0.005)
    ang, rate = w.sense_thigh(t)
    true_ang, true_rate = w.thigh(t)
    assert abs(np.std(ang - true_ang) - 0.01) < 0.0005
    assert abs(np.std(rate - true_rate) - 0.05) < 0.0025


def test_heel_strikes_at_the_gaits_contact_phases():
    # Reference: the core's contact labels of the gait (evaluate_gait), a foot's heel being down
    # in its own flat-foot stance and when it has landed in front in double support; and the
    # hand value 0.5 + 0.75 / 2 = 0.875 (right), 0.375 (left) of this gait's contact table.
    phase = np.arange(0, 4000) / 4000
    g = evaluate_gait(GAIT.with_cycle_time(1.0), phase)
    heel_r = (g.stance_right & (g.contact == "flat_foot")) | (~g.stance_right & g.double_support)
    heel_l = (~g.stance_right & (g.contact == "flat_foot")) | (g.stance_right & g.double_support)
    sw = contact_switches(GAIT, phase)
    assert np.array_equal(sw[:, 0], heel_r) and np.array_equal(sw[:, 2], heel_l)
    assert heel_strike_phases(GAIT) == (0.875, 0.375)
    w = Wearer(BODY, GAIT, parse_cadence_schedule("step:1.0,1.3@20s,0.7@40s"), stride_cv=0.03,
               rng=np.random.default_rng(1), table=TABLE)
    t = np.arange(0.0, 80.0, 0.001)
    c = w.contacts(t)
    ph = w.phase(t)
    for col, expected in ((0, 0.875), (2, 0.375)):
        rise = np.flatnonzero(c[1:, col] & ~c[:-1, col]) + 1
        assert rise.size >= 7
        # the strike lies between the samples either side of the rising edge
        lag = (ph[rise] - expected) % 1.0
        assert np.all(lag < ph[rise] - ph[rise - 1] + 1e-12)


def test_knees_match_the_plant_at_nominal_cadence():
    # At the nominal cadence without variability the time-scaled reference is the gait
    # itself: the wearer's knees must integrate exactly as KneePlant.step_core does.
    # The fast path (reference on a fine phase grid) stays within 1e-6 rad of it.
    w = Wearer(BODY, GAIT, None, table=TABLE, plant_kwargs={"patient_share": 0.3},
               exact_reference=True)
    fast = Wearer(BODY, GAIT, None, table=TABLE, plant_kwargs={"patient_share": 0.3})
    plant = KneePlant(BODY, GAIT, None, patient_share=0.3)
    rng = np.random.default_rng(0)
    for k in range(40):
        torque = rng.normal(0, 5, 2)
        w.step(0.01, torque)
        fast.step(0.01, torque)
        plant.step_core(k * 0.01, 0.01, torque)
    assert_allclose(w.plant.q, plant.q, rtol=0, atol=1e-9)
    assert_allclose(w.plant.qd, plant.qd, rtol=0, atol=1e-8)
    assert_allclose(fast.plant.q, plant.q, rtol=0, atol=1e-6)


def test_knees_follow_the_time_scaled_reference_under_full_assist():
    # Device = assist * required, wearer = (1 - assist) * required: the knees stay on the
    # faster gait's reference (only the integration error and the stiff PD remain).
    w = Wearer(BODY, GAIT, parse_cadence_schedule("constant:1.3"), table=TABLE,
               plant_kwargs={"patient_share": 0.4})
    errs = []
    for _ in range(300):
        ref = w.knee_reference(w.t_s)
        w.step(0.01, 0.6 * np.array(ref[6:]))
        errs.append(np.abs(w.plant.q - np.array(w.knee_reference(w.t_s)[:2])).max())
    assert max(errs) < np.radians(1.0)


def test_quantise():
    assert_allclose(quantise([0.0014, -0.0016], 1e-3), [0.001, -0.002])
    assert quantise(0.123, 0.0) == 0.123


def test_wearer_through_the_drive_equals_the_wearer_stepped_by_hand():
    """The sim driver's wearer mode: control.drive.Drive over sim.wearer.WearerPlant. The
    reference is a second, identical wearer stepped by the stamp gaps (the first one not at
    all, one over 0.1 s as 0.1 s) under the device torque worked out by hand: the command
    through the four-bar ratio at the wearer's phase, clipped to the pinion cap, back through
    the ratio."""
    from functools import partial

    from orthosis_ros.control.drive import Drive
    from orthosis_ros.control.drive import guard_config
    from orthosis_ros.control.driver_guard import DriverGuard
    from orthosis_ros.core import fourbar as fb
    from orthosis_ros.core.reference import reference_table
    from orthosis_ros.sim.plant import MotorConfig, winding_step
    from orthosis_ros.sim.sensors import SensorFaults
    from orthosis_ros.sim.wearer import WearerPlant

    rate = 100.0
    p = {"rate_hz": rate, "torque_constant_nm_per_a": 0.5, "current_limit_a": 40.0,
         "torque_limit_nm": 1.5, "watchdog_timeout_s": 5.0, "fault_torque_saturation_nm": 0.0,
         "fault_encoder_stuck": False, "fault_encoder_noise_rad": 0.0,
         "fault_encoder_nan": False, "fault_latency_s": 0.0, "fault_drop_rate": 0.0,
         "knee_torque_limit_nm": 300.0, "stale_periods": 15, "hold_kp_nm_per_rad": 400.0,
         "hold_kd_nm_s_per_rad": 20.0, "hold_ramp_s": 0.5, "reset_holdoff_s": 0.0}
    table = reference_table(BODY, GAIT, fb.load_mechanism("config/mechanism_paper.yaml"), rate)
    n = table.t_s.size

    def wearer():
        return Wearer(BODY, GAIT, parse_cadence_schedule("step:1.0,1.3@0.2s"),
                      sensors=SensorConfig.ideal(), table=TABLE)
    plant = WearerPlant(wearer())
    ref = wearer()
    ref.start_plant()
    drive = Drive(p, table, DriverGuard(guard_config(p)), plant, SensorFaults(p, 0),
                  partial(winding_step, MotorConfig()), np.full(2, 25.0))
    drive.guard.heartbeat(0.0, 1, 0)  # armed by an OK heartbeat
    drive.guard.reference(0.0)
    cmd = np.array([30.0, -8.0])  # knee N m: the right one over the pinion cap
    drive.command(cmd, 0.0)
    stamps_ns = [1_000_000_000 + k * 10_000_000 for k in range(40)]
    stamps_ns[25:] = [s + 300_000_000 for s in stamps_ns[25:]]  # a 0.31 s gap: 0.1 s
    last = None
    for s_ns in stamps_ns:
        phase = float(ref.phase(ref.t_s)) % 1.0
        t_cycle = plant.at_stamp(s_ns)
        assert t_cycle == pytest.approx(phase * GAIT.cycle_time_s, abs=1e-12)
        (m,) = drive.step(t_cycle, 0.01, s_ns)
        ratio = table.dknee_dpinion[int(round(phase * n)) % n]
        pinion = np.clip(cmd * ratio, -1.5, 1.5)  # min(1.5 N m, 40 A * 0.5 N m/A)
        device = pinion / ratio
        if last is not None:
            ref.step(min((s_ns - last) * 1e-9, 0.1), device)
        last = s_ns
        assert_allclose(m.device_nm, device, rtol=0, atol=1e-12)
        assert_allclose(m.q_rad, ref.sense_knees(ref.t_s), rtol=0, atol=1e-12)
        assert_allclose(m.qd_rad_s, ref.plant.qd, rtol=0, atol=1e-12)
        assert_allclose(m.current_a, pinion / 0.5, rtol=0, atol=1e-12)
    # 39 gaps, one of them capped at 0.1 s: the wearer's own time, not 40 drive periods
    assert ref.t_s == pytest.approx(38 * 0.01 + 0.1, abs=1e-9)
    assert plant.wearer.t_s == ref.t_s
    assert np.all(np.abs(cmd[0] * table.dknee_dpinion[:, 0]) > 1.5)  # the cap acts on the right
    assert np.all(np.abs(cmd[1] * table.dknee_dpinion[:, 1]) < 1.5)  # and not on the left


def test_stamp_clock_never_runs_back_and_a_late_tick_reads_at_its_own_stamp():
    """The wearer's clock from tick stamps (sim.wearer.StampClock), by hand: gaps advance the
    wearer (a gap over the cap counts as the cap); a late stamp (the driver's own timer stepped
    the wearer to the clock's time while this tick waited) advances nothing, keeps the clock at
    the latest stamp (before, it set the clock back and the next step counted the overlap
    twice) and is read at its own time behind the wearer's present."""
    from orthosis_ros.sim.wearer import StampClock

    c = StampClock(0.1)
    s = 1_000_000_000
    assert c.advance(s) == 0.0
    assert c.advance(s + 10_000_000) == pytest.approx(0.01, abs=1e-15)
    assert c.advance(s + 500_000_000) == pytest.approx(0.1, abs=1e-15)  # capped
    assert c.read_time(3.0) == 3.0
    assert c.advance(s + 487_000_000) == 0.0  # late by 13 ms
    assert c.last_ns == s + 500_000_000
    assert c.read_time(3.0) == pytest.approx(3.0 - 0.013, abs=1e-12)
    assert c.advance(s + 500_000_000) == 0.0  # a repeat: behind by nothing
    assert c.read_time(3.0) == 3.0
    assert c.advance(s + 510_000_000) == pytest.approx(0.01, abs=1e-15)  # not 0.023
    assert c.read_time(3.0) == 3.0
    assert c.read_time(0.001) == 0.001 and StampClock().read_time(0.0) == 0.0


def test_a_late_tick_through_the_drive_is_no_repeated_reading():
    """A late tick through control.drive.Drive over sim.wearer.WearerPlant (as the sim driver's
    timer step followed by a reference that waited behind it): its reading is the wearer's
    knees at the tick's own stamp, from a second wearer stepped by hand at the rising stamps
    only, not a copy of the reading before it (with ideal sensors the moving knee reads
    differently at every time); the wearer's time is the latest stamp's, counted once."""
    from functools import partial

    from orthosis_ros.control.drive import Drive, guard_config
    from orthosis_ros.control.driver_guard import DriverGuard
    from orthosis_ros.core import fourbar as fb
    from orthosis_ros.core.reference import reference_table
    from orthosis_ros.sim.plant import MotorConfig, winding_step
    from orthosis_ros.sim.sensors import SensorFaults
    from orthosis_ros.sim.wearer import WearerPlant

    rate = 100.0
    p = {"rate_hz": rate, "torque_constant_nm_per_a": 0.5, "current_limit_a": 40.0,
         "torque_limit_nm": 20.0, "fault_torque_saturation_nm": 0.0,
         "fault_encoder_stuck": False, "fault_encoder_noise_rad": 0.0,
         "fault_encoder_nan": False, "fault_latency_s": 0.0, "fault_drop_rate": 0.0,
         "knee_torque_limit_nm": 300.0, "stale_periods": 15, "hold_kp_nm_per_rad": 400.0,
         "hold_kd_nm_s_per_rad": 20.0, "hold_ramp_s": 0.5, "reset_holdoff_s": 0.0}
    table = reference_table(BODY, GAIT, fb.load_mechanism("config/mechanism_paper.yaml"), rate)

    def wearer():
        return Wearer(BODY, GAIT, None, sensors=SensorConfig.ideal(), table=TABLE)
    plant = WearerPlant(wearer())
    ref = wearer()
    ref.start_plant()
    drive = Drive(p, table, DriverGuard(guard_config(p)), plant, SensorFaults(p, 0),
                  partial(winding_step, MotorConfig()), np.full(2, 25.0))
    s0 = 1_000_000_000
    # ticks every 10 ms; at 55 ms the driver's timer stepped on the clock's time, then the
    # reference of 50 ms came (late), then 60 ms
    stamps = [s0 + k * 10_000_000 for k in range(6)] + [s0 + 55_000_000, s0 + 50_000_000,
                                                        s0 + 60_000_000]
    readings, t_ref = [], []
    last = None
    for s_ns in stamps:
        t_cycle = plant.at_stamp(s_ns)
        (m,) = drive.step(t_cycle, 0.01, s_ns)  # no heartbeat: standby, no device torque
        if last is None or s_ns > last:
            if last is not None:
                ref.step(min((s_ns - last) * 1e-9, 0.1), np.zeros(2))
            last = s_ns
        t_tick = ref.t_s - (last - s_ns) * 1e-9  # the tick's own time on the wearer's clock
        readings.append(m.q_rad)
        t_ref.append(t_tick)
        assert_allclose(m.q_rad, ref.sense_knees(t_tick), rtol=0, atol=1e-12)
    assert t_ref[7] == pytest.approx(0.05, abs=1e-12)
    assert np.abs(readings[7] - readings[6]).max() > 1e-6  # the knee moved in those 5 ms
    assert plant.wearer.t_s == pytest.approx(0.06, abs=1e-12) and ref.t_s == plant.wearer.t_s
