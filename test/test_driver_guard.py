"""DriverGuard (orthosis_ros.control.driver_guard) against hand calculations: limits through the
ratio, the current trip at its limit, the watchdog with no input at all, the heartbeat deadman,
the latch and its reset hold-off, and the graded reaction."""

import math

import numpy as np
import pytest

from orthosis_ros.control.driver_guard import (DriverGuard, GuardConfig, GuardMode,
                                               stale_limit_s)

Q = (0.5, 0.2)
QD = (0.0, 0.0)
RATIO = (0.09, 0.09)


def armed(rate_hz=100.0, **kw):
    g = DriverGuard(GuardConfig(rate_hz=rate_hz, **kw))
    g.heartbeat(0.0, 1, 0)
    g.reference(0.0)
    return g


def test_knee_limit_through_the_present_ratio():
    g = armed()
    cap = g.config.pinion_cap_nm
    assert cap == pytest.approx(min(20.0, 0.95 * 40.0 * 0.5))  # 19 N m
    g.command(0.0, (250.0, -250.0))
    out = g.step(0.0, Q, QD, (0.09, 0.05), False)
    # 19 / 0.09 = 211.1 N m binds at the right knee; at 0.05 the pinion would allow 380 N m,
    # so the 300 N m knee limit binds, and the command (250) is applied
    assert out.knee_torque_nm == pytest.approx((19.0 / 0.09, -250.0))
    assert out.knee_cap_nm == pytest.approx((19.0 / 0.09, 300.0))
    assert out.pinion_torque_nm == pytest.approx((19.0, -12.5))
    assert out.current_a == pytest.approx((38.0, -25.0))
    assert out.mode == GuardMode.ASSIST


def test_no_applied_torque_exceeds_the_limits_for_any_command_and_ratio():
    rng = np.random.default_rng(5)
    g = armed()
    for k in range(2000):
        g.command(0.0, rng.normal(0, 200.0, 2).clip(-299, 299))
        ratio = rng.uniform(0.02, 0.2, 2)
        out = g.step(0.0, Q, QD, ratio, False)
        assert np.all(np.abs(out.knee_torque_nm) <= 300.0 + 1e-9)
        assert np.all(np.abs(out.pinion_torque_nm) <= 19.0 + 1e-9)
        assert np.all(np.abs(out.current_a) < 40.0)  # never reads as an over-current


def test_current_trips_at_the_limit_and_de_energises_at_once():
    g = armed()
    g.measured(0.0, (39.999, 0.0))
    assert not g.latched
    g.measured(0.0, (40.0, 0.0))  # at the limit: before issue 15, '> 40 A' never tripped
    assert g.latched == {"over_current": True}
    g.command(0.0, (100.0, 100.0))
    out = g.step(0.0, Q, QD, RATIO, False)
    assert out.mode == GuardMode.OFF and out.knee_torque_nm == (0.0, 0.0)


def test_stop_assist_holds_the_present_angle_and_no_longer_follows_the_command():
    g = armed(hold_kp_nm_per_rad=400.0, hold_kd_nm_s_per_rad=20.0)
    g.command(0.0, (50.0, 50.0))
    assert g.step(0.0, Q, QD, RATIO, False).knee_torque_nm == (50.0, 50.0)
    g.heartbeat(0.01, 2, 2, ("dbm_below_margin",))
    out = g.step(0.01, Q, QD, RATIO, False)  # the hold's angle: this one
    assert out.mode == GuardMode.HOLD and out.knee_torque_nm == (0.0, 0.0)
    for cmd in ((200.0, -200.0), (0.0, 0.0)):
        g.command(0.02, cmd)  # whatever comes: the hold's torque only
        out = g.step(0.02, (0.45, 0.25), (0.1, -0.2), RATIO, False)
        assert out.knee_torque_nm == pytest.approx(
            (400.0 * 0.05 - 20.0 * 0.1, 400.0 * -0.05 + 20.0 * 0.2))


def test_de_energise_is_graded_by_its_reason():
    g = armed()
    g.heartbeat(0.0, 2, 3, ("over_torque",))  # the command's torque: the control chain
    assert g.step(0.0, Q, QD, RATIO, False).mode == GuardMode.HOLD
    g = armed()
    g.heartbeat(0.0, 2, 3, ("over_current",))  # the actuator itself
    assert g.step(0.0, Q, QD, RATIO, False).mode == GuardMode.OFF


def test_standby_until_a_valid_heartbeat():
    g = DriverGuard()
    g.command(0.0, (100.0, 100.0))
    out = g.step(0.0, Q, QD, RATIO, False)
    assert out.mode == GuardMode.STANDBY and out.knee_torque_nm == (0.0, 0.0)


@pytest.mark.parametrize("rate_hz", [100.0, 500.0, 1000.0])
def test_watchdog_fires_with_no_input_at_all(rate_hz):
    """Only the driver's timer runs (no step, no message): the heartbeat, the command and the
    reference all stop at t=0; the trip comes after the limit, confirmed half a period later,
    within 20 periods up to 500 Hz, and never before 20 ms."""
    g = armed(rate_hz)
    g.command(0.0, (10.0, 10.0))
    period = 1.0 / rate_hz
    limit = stale_limit_s(rate_hz)
    assert limit == max(0.02, 15 * period)
    t, tripped = 0.0, None
    while tripped is None and t < 1.0:
        t += period
        g.watchdog(t)
        if g.latched:
            tripped = t
    assert set(g.latched) == {"heartbeat_lost", "stale_command", "stale_reference"}
    assert tripped >= 0.02 and tripped > limit
    # first seen stale one period past the limit, confirmed at the next look
    assert tripped <= limit + 2 * period + 1e-9
    if rate_hz <= 500:
        assert tripped / period <= 20 + 1e-9
    assert g.step(t, Q, QD, RATIO, False).mode == GuardMode.HOLD


def test_a_stall_seen_once_does_not_trip():
    """After a stall the timer may run before the queued inputs are taken: one stale look is
    a suspicion, cleared by the inputs that come before the next look."""
    g = armed()
    g.command(0.0, (1.0, 1.0))
    g.watchdog(0.2)  # 200 ms after everything: stale once
    g.heartbeat(0.2, 2, 0)
    g.command(0.2, (1.0, 1.0))
    g.reference(0.2)
    g.watchdog(0.21)
    assert not g.latched


def test_heartbeat_sequence_backwards_trips():
    g = armed()
    g.heartbeat(0.01, 5, 0)
    g.heartbeat(0.02, 5, 0)
    assert "heartbeat_sequence" in g.latched and "5 after 5" in g.detail["heartbeat_sequence"]


def test_latch_and_reset_hold_off():
    g = armed(reset_holdoff_s=1.0)
    g.trip(1.0, "foreign_writer", False, "knee/command: /intruder")
    g.step(1.0, Q, QD, RATIO, False)
    # the condition recurs every 100 ms: the reset is refused with its reason
    for t in np.arange(1.1, 3.0, 0.1):
        g.writer_fault(t, "knee/command", "/intruder")
        g.step(t, Q, QD, RATIO, False)
        ok, why = g.reset(t + 0.05)
        assert not ok and "hold-off" in why and "foreign_writer" in why
    # clear from 2.9 s: refused at 3.5, accepted at 4.0 (1.1 s clear)
    g.step(3.0, Q, QD, RATIO, False)
    assert not g.reset(3.5)[0]
    ok, why = g.reset(4.0)
    assert ok and "foreign_writer" in why and not g.latched


def test_reset_only_through_a_higher_reset_count_of_an_ok_heartbeat():
    g = armed(reset_holdoff_s=0.0)
    g.heartbeat(0.0, 2, 0, (), reset_count=0)
    g.trip(0.0, "stale_command")
    g.step(0.0, Q, QD, RATIO, False)
    g.heartbeat(0.1, 3, 0, (), reset_count=0)  # an OK heartbeat alone clears nothing
    assert g.latched
    g.heartbeat(0.2, 4, 0, (), reset_count=1)
    assert not g.latched


@pytest.mark.parametrize("rate_hz", [100.0, 500.0])
def test_hold_ramps_to_zero_only_in_double_support(rate_hz):
    g = armed(rate_hz, ramp_s=0.5)
    g.trip(0.0, "stale_command")
    g.step(0.0, Q, QD, RATIO, False)
    for _ in range(100):  # single support: no ramp
        out = g.step(0.0, (0.4, 0.3), QD, RATIO, False)
    assert g.scale == 1.0 and out.knee_torque_nm == pytest.approx((40.0, -40.0))
    n = int(round(0.5 * rate_hz))
    for _ in range(n - 1):
        out = g.step(0.0, (0.4, 0.3), QD, RATIO, True)
    assert out.mode == GuardMode.HOLD and g.scale == pytest.approx(1.0 / n)
    assert out.knee_torque_nm == pytest.approx((40.0 / n, -40.0 / n))
    out = g.step(0.0, (0.4, 0.3), QD, RATIO, True)
    assert out.mode == GuardMode.RELEASED and out.knee_torque_nm == (0.0, 0.0)


def test_end_of_the_gait_is_a_state_not_a_fault():
    g = armed()
    g.command(0.0, (30.0, 30.0))
    g.finish(0.0)
    for k in range(200):
        g.heartbeat(k * 0.01, k + 2, 0)  # the monitor goes on; the gait's inputs stop
        g.watchdog(k * 0.01)
        out = g.step(k * 0.01, Q, QD, RATIO, True)
    assert not g.latched and out.mode == GuardMode.RELEASED


def test_stuck_encoder_de_energises():
    g = armed()
    g.command(0.0, (30.0, 30.0))
    modes = [g.step(0.0, Q, QD, RATIO, False, reference_qd=(1.0, 0.0)).mode for _ in range(6)]
    assert modes[:4] == [GuardMode.ASSIST] * 4 and modes[4] == GuardMode.OFF
    assert g.latched == {"encoder_stuck": True}


def test_non_finite_encoder_or_command():
    g = armed()
    assert g.step(0.0, (math.nan, 0.1), QD, RATIO, False).mode == GuardMode.OFF
    g = armed()
    g.command(0.0, (math.inf, 0.0))
    assert g.step(0.0, Q, QD, RATIO, False).mode == GuardMode.HOLD
    assert "invalid_command" in g.latched


def test_a_passing_monitor_stop_holds_without_latching():
    # phase_unconfident (issue 11) stops assist only while it holds: the driver holds the knee
    # at its present angle (no longer following the command), latches nothing, and assists
    # again at the next OK heartbeat; any other stop reason beside it latches as before
    g = armed()
    g.command(0.0, (50.0, 50.0))
    assert g.step(0.0, Q, QD, RATIO, False).mode == GuardMode.ASSIST
    g.heartbeat(0.01, 2, 2, ("phase_unconfident",))
    out = g.step(0.01, Q, QD, RATIO, False)
    assert out.mode == GuardMode.HOLD and not g.latched
    # the hold at the present angle: no torque at that angle and rest, whatever is commanded
    assert out.knee_torque_nm == pytest.approx((0.0, 0.0))
    g.command(0.02, (50.0, 50.0))
    g.heartbeat(0.02, 3, 0)
    out = g.step(0.02, Q, QD, RATIO, False)
    assert out.mode == GuardMode.ASSIST and out.knee_torque_nm == pytest.approx((50.0, 50.0))
    g.heartbeat(0.03, 4, 2, ("phase_unconfident", "stale_input"))
    g.step(0.03, Q, QD, RATIO, False)
    assert "monitor_stop" in g.latched


def test_a_warning_beside_a_passing_stop_latches_nothing():
    """The monitor's warnings (its WARN-level conditions, control.safety.CONDITION_LEVEL: the
    DBM in its warning band) never stop by themselves: beside phase_unconfident the stop still
    passes (a hold, no latch, assist at the next OK heartbeat), and beside the driver's own
    latch it latches nothing new. On the upright gait the wearer's DBM, unassisted while the
    EKF waited for the first heel strike, was in the warning band (26 mm) and the driver
    latched monitor_stop for the rest of the run. A stop with warnings only is latched."""
    from orthosis_ros.control.driver_guard import MONITOR_WARN_REASONS
    from orthosis_ros.control.safety import CONDITION_LEVEL, SafetyLevel

    assert MONITOR_WARN_REASONS == {c for c, lv in CONDITION_LEVEL.items()
                                    if lv == SafetyLevel.WARN}
    g = armed()
    g.command(0.0, (50.0, 50.0))
    g.heartbeat(0.01, 2, 2, ("dbm_warn", "phase_unconfident"))
    assert g.step(0.01, Q, QD, RATIO, False).mode == GuardMode.HOLD and not g.latched
    g.command(0.02, (50.0, 50.0))
    g.heartbeat(0.02, 3, 1, ("dbm_warn",))  # the warning alone: assist
    out = g.step(0.02, Q, QD, RATIO, False)
    assert out.mode == GuardMode.ASSIST and out.knee_torque_nm == pytest.approx((50.0, 50.0))
    g.heartbeat(0.03, 4, 2, ("dbm_warn",))  # a stop with nothing but a warning: strict
    g.step(0.03, Q, QD, RATIO, False)
    assert "monitor_stop" in g.latched
    g = armed()
    g.heartbeat(0.01, 2, 2, ("dbm_warn", "dbm_below_margin", "phase_unconfident"))
    g.step(0.01, Q, QD, RATIO, False)
    assert "monitor_stop" in g.latched  # a real stop beside them latches as before
