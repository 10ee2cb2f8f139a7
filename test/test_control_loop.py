"""The control loop (issue 13): its ROS-free parts against hand calculations and the core, and
``orthosis bringup --mode loop`` against ``--mode single`` tick by tick.

Timing is not measured here (benchmarks/bench_nodes.py does); the deadline timer is driven by
a fake clock.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from orthosis_ros.control.assist import AssistController, ControllerConfig
from orthosis_ros.control.drive import Drive, guard_config
from orthosis_ros.control.driver_guard import DriverGuard, GuardMode
from orthosis_ros.control.gait_clock import GaitClock
from orthosis_ros.control.loop import COL, ControlLoop, DeadlineTimer, ObservationRing
from orthosis_ros.control.safety import MeasuredBalance, SafetyLevel, SafetyLimits, SafetyLogic
from orthosis_ros.core import fourbar as fb
from orthosis_ros.core.body import load_body
from orthosis_ros.core.gait import CONTACT_PHASES, evaluate_gait, load_gait
from orthosis_ros.core.reference import reference_table
from orthosis_ros.ros.paths import RUN_GAIT_FILE
from orthosis_ros.sim.plant import KneePlant, MotorConfig, winding_step
from orthosis_ros.sim.sensors import SensorFaults

REPO_ROOT = Path(__file__).resolve().parents[1]
DRIVER_P = {"rate_hz": 100.0, "torque_constant_nm_per_a": 0.5, "current_limit_a": 40.0,
            "torque_limit_nm": 20.0, "watchdog_timeout_s": 0.05,
            "fault_torque_saturation_nm": 0.0, "fault_encoder_stuck": False,
            "fault_encoder_noise_rad": 0.0, "fault_encoder_nan": False, "fault_latency_s": 0.0,
            "fault_drop_rate": 0.0, "knee_torque_limit_nm": 300.0, "stale_periods": 15,
            "hold_kp_nm_per_rad": 400.0, "hold_kd_nm_s_per_rad": 20.0, "hold_ramp_s": 0.5,
            "reset_holdoff_s": 0.0, "fault_current_offset_a": 0.0}


# --- deadline timer ---------------------------------------------------------------------------

class FakeClock:
    """now() and sleep(): each sleep overshoots by the next of ``overshoot_s``."""

    def __init__(self, overshoot_s):
        self.t = 100.0
        self.overshoot = list(overshoot_s)
        self.slept = []

    def now(self):
        return self.t

    def sleep(self, s):
        self.slept.append(s)
        self.t += s + (self.overshoot.pop(0) if self.overshoot else 0.0)


def test_deadline_timer_sleeps_to_absolute_deadlines_and_counts_missed():
    period = 0.001
    rng = np.random.default_rng(3)
    over = rng.uniform(0.0, 0.4 * period, 200)
    over[50] = 3.5 * period  # a stall: 3 deadlines passed before the loop woke
    clock = FakeClock(over)
    timer = DeadlineTimer(period, now=clock.now, sleep=clock.sleep)
    timer.start()
    deadlines, lates, skips = [], [], []
    for _ in range(150):
        d, late, skipped = timer.wait()
        deadlines.append(d)
        lates.append(late)
        skips.append(skipped)
    deadlines = np.array(deadlines)
    n = np.rint((deadlines - 100.0) / period).astype(int)
    # every deadline is t0 + n * period from the start (not accumulated): no drift although
    # each wake-up is up to 0.4 periods late
    assert_allclose(deadlines, 100.0 + n * period, rtol=0, atol=1e-12)
    # deadline 0 is the start (no sleep); the 51st sleep, to deadline 51, stalls 3.5 periods:
    # the next three deadlines are skipped and counted
    assert skips[51] == 3 and timer.missed == 3 and sum(skips) == 3
    assert n[52] == 55 and np.all(np.diff(n[:52]) == 1) and np.all(np.diff(n[52:]) == 1)
    assert_allclose(lates[51], 3.5 * period, rtol=1e-9)
    assert max(lates[:51]) < 0.4 * period


def test_deadline_timer_refuses_a_bad_period():
    with pytest.raises(ValueError, match="period_s"):
        DeadlineTimer(0.0)


# --- observation ring ---------------------------------------------------------------------------

def test_observation_ring_keeps_order_counts_overwritten_and_decimated():
    ring = ObservationRing(8, decimate_above=4)
    for k in range(3):
        ring.put((k,))
    assert [r[0] for r in ring.take()] == [0, 1, 2] and ring.dropped == 0
    for k in range(3, 9):  # 6 behind: more than 4, every other one
        ring.put((k,))
    assert [r[0] for r in ring.take()] == [3, 5, 7] and ring.decimated == 3
    for k in range(9, 21):  # 12 behind a ring of 8: the oldest 4 are gone
        ring.put((k,))
    got = [r[0] for r in ring.take()]
    assert ring.overwritten == 4 and got == [13, 15, 17, 19]
    assert ring.dropped == 3 + 4 + 4 and ring.take() == []
    assert ring.head == 21 and ring.tail == 21


def test_heartbeat_bytes_are_rclpys_serialisation_of_the_message_in_every_state():
    """The observation publisher's safety/state bytes (laid out once per state, the sequence
    joined in) against rclpy's serialisation of the same DiagnosticStatus: every level, with
    and without reasons and latch, reset counts and sequences of 1 to 4 digits."""
    from orthosis_ros.ros.cdr import serialize_cdr
    from orthosis_ros.ros.heartbeat import HeartbeatWriter, parse_heartbeat
    fast, ref = HeartbeatWriter("run-7"), HeartbeatWriter("run-7")
    states = [(level, reasons, latched, resets) for level in range(4)
              for reasons in ((), ("dbm_warn",), ("loop_overrun", "stale_input"))
              for latched in (False, True) for resets in (0, 3, 12345)]
    n = 0
    for state in states * 15:
        assert fast.write_cdr(*state) == serialize_cdr(ref.write(*state)), (state, fast.seq)
        n += 1
    assert fast.seq == ref.seq == n > 1000  # sequences of four digits were joined in
    hb = parse_heartbeat(ref.msg)
    assert (hb.seq, hb.level, hb.token) == (n, states[-1][0], "run-7")


def test_a_latched_stop_escalates_only_after_escalate_after_evaluations_running():
    """The safety logic's persistence count: clean evaluations between stops (the no-condition
    evaluation's short path) restart it; ``escalate_after`` stops in a row de-energise."""
    logic = SafetyLogic(SafetyLimits(escalate_after=50))
    assert logic.update(set(), 0.0) == SafetyLevel.OK
    for _ in range(3):  # the short path from the second clean evaluation on
        assert logic.update(set(), 0.0) == SafetyLevel.OK and logic._stop_count == 0
    assert logic.update({"stale_input"}, 1.0) == SafetyLevel.STOP_ASSIST  # latched, count 1
    for _ in range(48):
        logic.update({"stale_input"}, 1.0)
    assert logic._stop_count == 49 and logic.latched == SafetyLevel.STOP_ASSIST
    for _ in range(2):  # clean: the latch holds, the count restarts
        assert logic.update(set(), 2.0) == SafetyLevel.STOP_ASSIST and logic._stop_count == 0
    for _ in range(49):
        assert logic.update({"stale_input"}, 3.0) == SafetyLevel.STOP_ASSIST
    assert logic.update({"stale_input"}, 3.0) == SafetyLevel.DE_ENERGISE  # the 50th running
    assert logic.latched_reasons == ("stale_input", "persistent_stop")
    assert logic.update(set(), 4.0) == SafetyLevel.DE_ENERGISE  # latched: no clean path out


# --- gait clock ------------------------------------------------------------------------------

def test_gait_clock_ticks_are_the_core_gait_on_the_grid_and_obey_start_stop_pause():
    gait = load_gait(REPO_ROOT / "config" / "gait_reduced.yaml", cycle_time_s=1.0)
    clock = GaitClock(gait, 100.0, cycles=2, running=False)
    assert clock.tick() is None  # not started
    clock.start()
    ticks = [clock.tick() for _ in range(150)]
    k = np.arange(150)
    assert [t.k for t in ticks] == k.tolist() and [t.kc for t in ticks] == (k % 100).tolist()
    t_cycle = np.array([t.t_cycle_s for t in ticks])
    assert_allclose(t_cycle, (k % 100) / 100.0, rtol=0, atol=0)
    g = evaluate_gait(gait, t_cycle)
    assert_allclose([t.stance_right for t in ticks], g.stance_right.astype(float), atol=0)
    assert [t.contact_index for t in ticks] == [float(CONTACT_PHASES.index(str(c)))
                                              for c in g.contact]
    assert [t.cycle for t in ticks] == (k // 100).astype(float).tolist()
    clock.pause(True)
    assert clock.tick() is None and clock.k == 150
    clock.pause(False)
    assert clock.tick().k == 150  # resumes where it paused
    for _ in range(49):
        clock.tick()
    assert clock.tick() is None and clock.finished  # two cycles: 200 ticks
    clock.stop()
    clock.start()
    assert clock.tick().k == 0  # stop resets the phase
    with pytest.raises(ValueError, match="whole number"):
        GaitClock(gait, 33.3)


# --- driver limits ---------------------------------------------------------------------------

def test_drive_applies_the_guards_torque_through_the_ratio_and_its_reaction():
    """The loop's drive owns no limit of its own: the driver guard's clamp through the tick's
    ratio (by hand), STANDBY before a heartbeat, the monitor's DE_ENERGISE for an actuator
    reason at once, the current trip at the limit."""
    body = load_body(REPO_ROOT / "config" / "body.yaml")
    gait = load_gait(REPO_ROOT / "config" / "gait_reduced.yaml", cycle_time_s=8.0)
    mech = fb.load_mechanism(REPO_ROOT / "config" / "mechanism_paper.yaml")
    p = dict(DRIVER_P)
    table = reference_table(body, gait, mech, 100.0)
    drive = Drive(p, table, DriverGuard(guard_config(p)), KneePlant(body, gait, table),
                  SensorFaults(p, 0), partial(winding_step, MotorConfig()), np.full(2, 25.0))
    g = drive.guard
    k = 200
    ratio = table.dknee_dpinion[k]
    drive.command((250.0, -50.0), 10.0)
    drive.step(k / 100.0, 10.0, 0)
    assert drive.out.mode == GuardMode.STANDBY and np.all(drive.device_nm == 0)  # no heartbeat
    g.heartbeat(10.01, 1, 0)
    g.reference(10.01)
    drive.command((250.0, -50.0), 10.01)
    drive.step((k + 1) / 100.0, 10.01, 1)
    ratio = table.dknee_dpinion[k + 1]
    cap = min(20.0, 0.95 * 40.0 * 0.5)  # pinion torque limit; current limit with its margin
    want = [np.clip(t, -min(300.0, cap / abs(r)), min(300.0, cap / abs(r)))
            for t, r in zip((250.0, -50.0), ratio)]
    assert drive.out.mode == GuardMode.ASSIST
    assert_allclose(drive.device_nm, want, rtol=0, atol=1e-12)
    assert_allclose(drive.pinion_nm, np.array(want) * ratio, rtol=0, atol=1e-12)
    assert np.all(np.abs(drive.current_a) < 40.0)
    # the monitor's DE_ENERGISE for an actuator reason: off at once
    g.heartbeat(10.02, 2, 3, ("over_speed",))
    drive.step((k + 2) / 100.0, 10.02, 2)
    assert drive.out.mode == GuardMode.OFF and np.all(drive.device_nm == 0)
    # a current sensor reading at the limit trips over_current (de-energising at once)
    p2 = dict(DRIVER_P, fault_current_offset_a=40.0)
    d2 = Drive(p2, table, DriverGuard(guard_config(p2)), KneePlant(body, gait, table),
               SensorFaults(p2, 0), partial(winding_step, MotorConfig()), np.full(2, 25.0))
    d2.guard.heartbeat(0.0, 1, 0)
    d2.guard.reference(0.0)
    d2.command((0.0, 0.0), 0.0)
    d2.step(k / 100.0, 0.0, 0)
    assert d2.guard.latched == {"over_current": True}
    d2.step((k + 1) / 100.0, 0.01, 1)
    assert d2.out.mode == GuardMode.OFF


# --- the loop ---------------------------------------------------------------------------------

def _loop(rate_hz=100.0, cycle_time_s=8.0, stale_periods=10, overrun=10, driver=None,
          gait_file="gait_reduced.yaml"):
    body = load_body(REPO_ROOT / "config" / "body.yaml")
    gait = load_gait(REPO_ROOT / "config" / gait_file, cycle_time_s=cycle_time_s)
    mech = fb.load_mechanism(REPO_ROOT / "config" / "mechanism_paper.yaml")
    vp = dict(DRIVER_P, rate_hz=rate_hz, **(driver or {}))
    table = reference_table(body, gait, mech, rate_hz)
    motor = MotorConfig()
    drive = Drive(vp, table, DriverGuard(guard_config(vp)), KneePlant(body, gait, table),
                  SensorFaults(vp, 0), partial(winding_step, motor), np.full(2, 25.0))
    sp = {"stale_periods": stale_periods, "heartbeat_period_s": 0.01,
          "diagnostics_period_s": 1.0, "overrun_fault_periods": overrun}
    # a rollover gait's clock places its feet with the body (the paper's needs none)
    clock_body = body if gait.contact_model == "rollover" else None
    loop = ControlLoop(GaitClock(gait, rate_hz, body=clock_body),
                       AssistController(body, gait, mech, rate_hz,
                                                                   ControllerConfig()),
                       drive, SafetyLogic(SafetyLimits(escalate_after=100)),
                       MeasuredBalance(body, gait, rate_hz), sp, ObservationRing(4096))
    return loop


def _rows(loop):
    return np.array([r for r in loop.ring.take()], dtype=float)


def _past_the_gait(loop, extra_ticks: int):
    """One 8 s gait cycle of ``loop`` (at its rate, on a hand-stepped clock) and
    ``extra_ticks`` more: (the gait's ticks, the rows, which rows are after the gait)."""
    rate = loop.clock.rate_hz
    loop.clock.cycles = 1
    n_gait = int(8.0 * rate)
    t = [0.0]
    loop._now = lambda: t[0]
    for i in range(n_gait + extra_ticks):
        t[0] = i / rate
        assert loop.step(i * round(1e9 / rate))
    r = _rows(loop)
    return n_gait, r, r[:, COL["finished"]] > 0


def test_the_balance_is_not_judged_after_the_gait():
    """The upright gait's cycle ends in single support, just before heel strike: after the
    last tick the guard holds the knees at full strength (its ramp waits for double support)
    while the plant goes on at that tick, and the stance knee drifts; the DBM of the reference
    posture at the last tick with those knees (what the monitor would judge) falls through the
    margin. It is recorded but not judged once the gait has finished: no event; during the gait
    the measured DBM holds the design's margin (41.8 mm at the ticks, config/gait_upright.yaml)."""
    loop = _loop(rate_hz=100.0, gait_file="gait_upright.yaml")
    n_gait, r, fin = _past_the_gait(loop, 60)
    c = COL
    assert fin[n_gait:].all() and not fin[:n_gait].any()
    assert loop.log == [] and np.all(r[:, c["level"]] == float(SafetyLevel.OK))
    during = r[~fin & (r[:, c["evaluated"]] > 0), c["dbm_m"]]
    assert during.size > 0.9 * n_gait and np.nanmin(during) >= 0.035
    # recorded after the gait (the last tick's posture with the drifting knees), not judged
    after = r[fin, c["dbm_m"]]
    assert np.all(np.isfinite(after)) and after.min() < 0.020


def test_loop_overrun_beyond_the_limit_is_a_latched_stale_fault_reset_as_the_monitor():
    loop = _loop()
    period = 0.01
    for _ in range(5):
        loop.step(time.time_ns())
    assert loop.level == SafetyLevel.OK
    loop.step(time.time_ns(), lateness_s=9.5 * period, skipped=9)  # within 10 periods
    assert loop.level == SafetyLevel.OK and loop.overrun_faults == 0
    loop.step(time.time_ns(), lateness_s=10.5 * period, skipped=10)  # more than 10
    assert loop.level == SafetyLevel.STOP_ASSIST and loop.overrun_faults == 1
    assert loop.safety.latched_reasons == ("stale_input",)
    # refused while the condition holds (the evaluation just made had it), as the monitor's
    ok, msg = loop.reset_safety()
    assert not ok and "stale_input" in msg
    loop.step(time.time_ns())  # on time again; the trip stays latched
    assert loop.level == SafetyLevel.STOP_ASSIST
    ok, msg = loop.reset_safety()
    assert ok and "STOP_ASSIST" in msg
    loop.step(time.time_ns())
    loop.step(time.time_ns())
    r = _rows(loop)
    c = COL
    # assist obeys the level of the evaluation before: zero torque on the two ticks after the
    # trip, then back to the controller's (assist 1: the feed-forward)
    assert np.all(r[7:9, [c["cmd_tau_r"], c["cmd_tau_l"]]] == 0)
    assert np.all(r[7:9, c["assist_enabled"]] == 0) and np.all(r[:7, c["assist_enabled"]] == 1)
    assert_allclose(r[9, [c["cmd_tau_r"], c["cmd_tau_l"]]], r[9, [c["ff_r"], c["ff_l"]]],
                    rtol=0, atol=0)
    states = [e.state for e in loop.events if e.state]  # one each evaluation (the heartbeat)
    assert [s for i, s in enumerate(states) if i == 0 or s != states[i - 1]][:2] == [
        "OK:", "STOP_ASSIST:stale_input"]
    # the guard held on the monitor's STOP_ASSIST and took the accepted reset with the
    # heartbeat's higher reset count
    assert loop.drive.guard.mode == GuardMode.ASSIST and not loop.drive.guard.latched
    assert [e.reset_count for e in loop.events][-1] == 1
    assert loop.log == ["STOP_ASSIST:stale_input", "RESET"]


def test_loop_de_energises_the_drives_on_a_non_finite_reading():
    loop = _loop(driver={"fault_encoder_nan": True})
    for _ in range(3):
        loop.step(time.time_ns())
    r = _rows(loop)
    c = COL
    assert loop.level == SafetyLevel.DE_ENERGISE and "non_finite" in loop.safety.latched_reasons
    # the drives own the limit: the driver guard reads the NaN encoder itself and
    # de-energises from the first tick, whatever the controller says (before the driver
    # guard the loop's limits drove the first tick and waited for the safety evaluation)
    assert np.all(r[:, [c["device_r_nm"], c["device_l_nm"]]] == 0)
    assert np.all(r[:, c["de_energised"]] == 1)
    assert loop.drive.guard.latched.get("encoder_non_finite") is True
    assert np.all(r[:, c["mode"]] == float(GuardMode.OFF))


def test_loop_stale_readings_trip_after_stale_periods():
    loop = _loop(driver={"fault_drop_rate": 1.0}, stale_periods=3)
    loop.ticks_since_reading = 0  # armed, as by a first reading
    for _ in range(5):
        loop.step(time.time_ns())
    r = _rows(loop)
    assert np.all(r[:, COL["n_delivered"]] == 0)
    assert np.all(r[:3, COL["evaluated"]] == 0) and r[3, COL["evaluated"]] == 1
    assert loop.level == SafetyLevel.STOP_ASSIST
    assert [e.stale for e in loop.events][-1] == ("joint_states",)


def test_after_the_gait_the_loop_holds_ramps_and_releases_without_a_fault():
    """The end of the gait is a state: the ticks go on without a command, the guard holds
    and ramps to zero over hold_ramp_s (in double support), the plant, the readings and the
    safety evaluation go on; no safety event."""
    rate, ramp = 100.0, DRIVER_P["hold_ramp_s"]
    loop = _loop(rate_hz=rate)
    n_gait, r, fin = _past_the_gait(loop, 120)
    c = COL
    assert not fin[:n_gait].any() and fin[n_gait:].all()
    assert loop.clock.finished and loop.drive.guard.finished
    assert loop.log == [] and np.all(r[:, c["level"]] == float(SafetyLevel.OK))
    after = r[fin]
    # no command after the gait; the guard, told at the first tick, holds and ramps
    assert np.all(after[:, [c["cmd_tau_r"], c["cmd_tau_l"], c["assist_enabled"]]] == 0)
    assert after[0, c["mode"]] == float(GuardMode.HOLD)
    double = loop.drive.table.double_support[loop.clock.n_per_cycle - 1]
    assert double  # the cycle ends in double support: the ramp runs from the first tick
    n_ramp = int(round(rate * ramp))
    assert_allclose(after[:n_ramp, c["hold_scale"]], 1.0 - np.arange(1, n_ramp + 1) / n_ramp,
                    atol=1e-9)
    assert np.all(after[n_ramp:, c["mode"]] == float(GuardMode.RELEASED))
    assert np.all(after[n_ramp:, [c["device_r_nm"], c["device_l_nm"]]] == 0)
    # the plant, the readings and the evaluation go on every tick, at the last tick's phase
    assert np.all(after[:, c["n_delivered"]] == 1) and np.all(after[:, c["evaluated"]] == 1)
    assert np.all(np.diff(r[:, c["meas_stamp_ns"]]) > 0)
    assert np.all(after[:, c["t_cycle_s"]] == r[n_gait - 1, c["t_cycle_s"]])
    assert_allclose(np.diff(r[:, c["k"]]), 1.0)


# --- bringup --mode loop against --mode single ------------------------------------------------

@pytest.fixture
def env(monkeypatch, leased_domain):
    monkeypatch.setenv("PYTHONPATH", str(REPO_ROOT) + os.pathsep + os.environ.get("PYTHONPATH",
                                                                                  ""))
    return dict(os.environ)


#: the bringup runs' gait cycle (s) and its ticks at bringup's 100 Hz
CYCLE_S = 8.0
TICKS = int(CYCLE_S * 100)


def _bringup_bag(env, bag, mode):
    pytest.importorskip("rclpy")
    proc = subprocess.run([sys.executable, "-m", "orthosis_ros.commands.cli", "bringup",
                           # the paper's 8 s cycle: assist all through the gait (a 1 s cycle
                           # stopped it after tick 0 on the DBM, so the commands compared
                           # were zeros, and the node graph's monitor, a tick late under
                           # load, let one more through than the loop)
                           "--mode", mode, "--cycles", "1", "--cycle-time-s", str(CYCLE_S),
                           # both on the clock: the loop runs no estimator (bringup's default)
                           "--paper-clock", "--record", str(bag)],
                          env=env, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def _read(bag):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    out, types = {}, {}
    with Reader(bag) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, _, raw in reader.messages():
            out.setdefault(conn.topic, []).append(ts.deserialize_cdr(raw, conn.msgtype))
    return out, types


def _per_tick(msgs, topic):
    """topic's arrays by tick: the reference's k-th stamp is tick k (every message of a tick
    carries it). The driver node's own clock steps its plant after the gait's end (issue 15:
    the hold and ramp at the last tick): those readings, at stamps of no tick, are left out."""
    ns = lambda h: h.stamp.sec * 1_000_000_000 + h.stamp.nanosec  # noqa: E731
    tick = {ns(m.header): k for k, m in enumerate(msgs["/gait/reference"])}
    return {tick[ns(m.header)]: np.concatenate([m.position, m.velocity, m.effort])
            for m in msgs[topic] if ns(m.header) in tick}


def _clean_ticks(msgs) -> int:
    """The ticks before the first joint_states within the gait at a stamp of no tick (a step
    of the driver node's own clock); all of them when there is none."""
    ns = lambda h: h.stamp.sec * 1_000_000_000 + h.stamp.nanosec  # noqa: E731
    ticks = [ns(m.header) for m in msgs["/gait/reference"]]
    index = {t: k for k, t in enumerate(ticks)}
    n = 0
    for m in msgs["/joint_states"]:
        t = ns(m.header)
        if t in index:
            n = index[t] + 1
        elif t < ticks[-1]:
            return n
    return len(ticks)


def test_bringup_loop_equals_single_tick_by_tick_and_records_the_same_topics(env, tmp_path):
    from orthosis_ros.ros.run_graph import RECORD_TOPICS, RECORDED_INPUTS
    # the single mode's driver (issue 15) steps its plant on its own clock when a reference
    # is more than 1.5 periods late (a joint_states at a stamp of no tick): the wearer's time
    # goes on, which the loop, the clock itself, never needs. From such a step on the run is
    # not tick by tick the loop's; under load one is run again (up to three runs) for a clean
    # one, else the ticks before the first such step are compared (to the same 1e-9) and the
    # whole-bag comparisons are skipped
    for attempt in range(3):
        single_bag = tmp_path / f"single{attempt}"
        out_single = _bringup_bag(env, single_bag, "single")
        single, types_single = _read(single_bag)
        if _clean_ticks(single) == TICKS:
            break
    clean = _clean_ticks(single)
    assert clean >= 10, f"the single mode's driver stepped on its own clock at tick {clean}"
    (tmp_path / "single").symlink_to(single_bag)
    out_loop = _bringup_bag(env, tmp_path / "loop", "loop")
    loop, types_loop = _read(tmp_path / "loop")
    assert types_loop == types_single == RECORD_TOPICS
    assert set(loop) == set(single)
    ticks = TICKS
    # after the gait the loop goes on (a state, not a fault: the guard holds and ramps, the
    # readings and the evaluation go on): joint_states, ZMP, DBM and driver/status stamped after
    # the gait's last tick; the tick-by-tick comparison below is of the gait's ticks
    stamp = lambda m: m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec  # noqa: E731
    last = stamp(loop["/gait/reference"][-1])
    n_after = sum(1 for m in loop["/joint_states"] if stamp(m) > last)
    assert n_after > 0, "the loop stopped stepping after the gait"
    # (the last reading's ZMP may be cut by the shutdown: one per reading at most)
    assert 0 < sum(1 for m in loop["/zmp"] if stamp(m) > last) <= n_after
    for t in ("/joint_states", "/motor_states", "/zmp"):
        loop[t] = [m for m in loop[t] if stamp(m) <= last]
    loop["/dynamic_balance_margin"] = loop["/dynamic_balance_margin"][:len(loop["/zmp"])]
    assert len(loop["/driver/status"]) >= ticks + n_after
    loop["/driver/status"] = loop["/driver/status"][:ticks]
    assert len(loop["/gait/reference"]) == len(single["/gait/reference"]) == ticks
    per_tick = set(RECORD_TOPICS) - set(RECORDED_INPUTS) - {"/safety/state", "/diagnostics",
                                                            "/gait/finished"}
    assert all(len(loop[t]) == ticks for t in per_tick), {t: len(loop[t]) for t in per_tick}
    for topic in ("/knee/command", "/joint_states", "/motor_states", "/motor/command"):
        a, b = _per_tick(single, topic), _per_tick(loop, topic)
        missing = (sorted(set(range(ticks)) - set(a)), sorted(set(range(ticks)) - set(b)))
        assert sorted(a) == sorted(b) == list(range(ticks)), (topic, "missing single, loop",
                                                              missing)
        for k in range(clean):
            assert_allclose(b[k], a[k], rtol=0, atol=1e-9, equal_nan=True,
                            err_msg=f"{topic} tick {k}")
    for name in ("dynamics/output", "driver/status"):
        a = np.array([m.data for m in single["/" + name]])
        b = np.array([m.data for m in loop["/" + name]])
        cols = [i for i in range(a.shape[1]) if i != 11]  # 11: dynamics compute_us (timing)
        if name == "driver/status":
            # the driver node's own timer sends its status before the gait (no step yet: knee
            # caps 0) and after it (its hold at the last tick): the 100 steps of the ticks
            # are compared, all but heartbeat_seq (the node graph's monitor counts its
            # start-up heartbeats too)
            from orthosis_ros.ros.msg_conv import DRIVER_STATUS_LABELS
            labels = list(DRIVER_STATUS_LABELS)
            cap = labels.index("knee_cap_right_nm")
            first = int(np.argmax(a[:, cap] > 0))
            a = a[first:first + ticks]
            cols = [i for i in range(a.shape[1]) if labels[i] != "heartbeat_seq"]
        assert_allclose(b[:clean, cols], a[:clean, cols], rtol=0, atol=1e-9, err_msg=name)
    # the loop's measured ZMP and DBM of each tick: the core's (measured_balance: the reference
    # gait at the tick's time with the recorded knees). Not compared with the single mode's:
    # its monitor takes the phase from its queue when it evaluates, which under load can
    # already hold the next tick's
    from orthosis_ros.control.safety import measured_balance
    from orthosis_ros.core.device import dressed_body, load_device
    # the monitor's ZMP is the worn leg's (the orthosis's own mass, the nodes' default)
    body = dressed_body(load_body(REPO_ROOT / "config" / "body.yaml"),
                        load_device(REPO_ROOT / "config" / "device.yaml"),
                        fb.load_mechanism(REPO_ROOT / "config" / "mechanism_paper.yaml"))
    gait = load_gait(REPO_ROOT / "config" / RUN_GAIT_FILE, cycle_time_s=CYCLE_S)  # bringup's
    ns = lambda h: h.stamp.sec * 1_000_000_000 + h.stamp.nanosec  # noqa: E731
    tick = {ns(m.header): k for k, m in enumerate(loop["/gait/reference"])}
    zmp = {tick[ns(m.header)]: m.point.x for m in loop["/zmp"]}
    assert sorted(zmp) == list(range(ticks))
    js = _per_tick(loop, "/joint_states")
    # joint_states: the two knees' positions, then rates (the currents are in motor_states)
    want = [measured_balance(body, gait, k / 100.0, js[k][:2], js[k][2:4]) for k in range(ticks)]
    assert_allclose([zmp[k] for k in range(ticks)], [w[0] for w in want], rtol=0, atol=1e-9)
    assert_allclose([m.data for m in loop["/dynamic_balance_margin"]], [w[1] for w in want],
                    rtol=0, atol=1e-9)
    # safety/state is the monitor's heartbeat (issue 15): its level, reasons and latch
    state = lambda msgs: [tuple((kv.key, kv.value) for kv in m.values  # noqa: E731
                                if kv.key in ("level", "reasons", "latched"))
                          for m in msgs["/safety/state"]]
    changes = lambda s: [x for i, x in enumerate(s) if i == 0 or x != s[i - 1]]  # noqa: E731
    # before the gait, the node graph's monitor says awaiting_driver until the driver's first
    # status (bringup starts the gait after it); the loop's driver is known at once
    start_up = (("level", "2"), ("reasons", "awaiting_driver"), ("latched", "0"))
    # the single run's states are the loop's first ones; after the gait the loop goes on
    # evaluating the held knees at the last tick (a violent 1 s cycle's hold there can trip
    # DE_ENERGISE, the safe side; the 8 s gait's does not, see
    # test_after_the_gait_the_loop_holds_ramps_and_releases_without_a_fault)
    want = [x for x in changes(state(single)) if x != start_up]
    assert changes(state(loop))[:len(want)] == want
    if clean < ticks:  # the single run was not tick by tick the loop's past this tick
        import warnings
        warnings.warn(f"single mode: driver own-clock step at tick {clean} in three runs; "
                      "the whole-bag comparisons were not made (re-run this test alone)")
        return
    # the recording tools read the loop's bag as the single mode's: reprocess (the offline
    # recomputation from the recorded states and the bag's run config) and the rerun export
    from orthosis_ros.recording.reprocess import reprocess_bag
    res_single, _ = reprocess_bag(tmp_path / "single", tmp_path / "re_single")
    res_loop, _ = reprocess_bag(tmp_path / "loop", tmp_path / "re_loop")
    assert res_loop.table.shape == res_single.table.shape and res_loop.table.shape[0] == ticks
    assert_allclose(res_loop.table, res_single.table, rtol=0, atol=1e-9)
    rerun_export = pytest.importorskip("orthosis_ros.recording.rerun_export")
    rows_single = rerun_export.bag_to_rrd(tmp_path / "single", tmp_path / "single.rrd")
    rows_loop = rerun_export.bag_to_rrd(tmp_path / "loop", tmp_path / "loop.rrd")
    # every entity alike but the safety events: the loop's may go on after the gait (above)
    events = "safety/events"
    assert rows_loop.get(events, 0) >= rows_single.get(events, 0)
    assert {k: v for k, v in rows_loop.items() if k != events} == {
        k: v for k, v in rows_single.items() if k != events}
    # the printed tracking and torques are the same figures (not the minimum DBM: bringup's
    # summary subscription may miss a sample in single mode, the bags above have them all)
    pick = lambda out: [line for line in out.splitlines()  # noqa: E731
                        if "RMS" in line or "peak" in line]
    assert pick(out_loop) == pick(out_single)


# --- the node's ROS interface -----------------------------------------------------------------

def test_loop_parameters_map_the_four_nodes_and_refuse_disagreement():
    from orthosis_ros.nodes.control_loop import SPECS, loop_parameters
    from orthosis_ros.nodes.dynamics_node import SPECS as DYN
    from orthosis_ros.nodes.sim_driver import SPECS as DRV
    p = loop_parameters({"dynamics": {"rate_hz": 500.0, "assist_level": 0.5},
                         "sim_driver": {"rate_hz": 500.0, "torque_limit_nm": 12.0,
                                        "autostart": True},
                         "gait_phase": {"cycles": 3, "autostart": False}})
    assert p == {"rate_hz": 500.0, "dynamics.assist_level": 0.5,
                 "sim_driver.torque_limit_nm": 12.0, "autostart": True, "gait_phase.cycles": 3,
                 "gait_phase.autostart": False}
    assert SPECS["dynamics.assist_level"] is DYN["assist_level"]  # the node's own table
    assert SPECS["sim_driver.current_limit_a"] is DRV["current_limit_a"]
    with pytest.raises(ValueError, match="rate_hz"):
        loop_parameters({"dynamics": {"rate_hz": 500.0}, "sim_driver": {"rate_hz": 100.0}})
    with pytest.raises(ValueError, match="no parameter 'bogus'"):
        loop_parameters({"dynamics": {"bogus": 1.0}})


@pytest.mark.parametrize("part, name, value", [
    ("gait_phase", "estimator", "ekf"), ("sim_driver", "wearer", True),
    ("dynamics", "phase_source", "estimate"),
    ("safety_monitor", "min_phase_confidence", 0.5)])
def test_the_loop_refuses_the_estimator_and_wearer_modes(tmp_path, part, name, value):
    """The loop plays the clock on the plant (issue 11's modes are the node graph's): each of
    their parameters is refused by name, in one line, by loop_parameters, by the node process
    before it starts (status 2) and by bringup --mode loop (status 2); their defaults pass."""
    import yaml

    from orthosis_ros.nodes.control_loop import SPECS, UNSUPPORTED, loop_parameters
    key = f"{part}.{name}"
    assert SPECS[key].default == UNSUPPORTED[key]
    assert loop_parameters({part: {name: SPECS[key].default}}) == {key: SPECS[key].default}
    with pytest.raises(ValueError, match=f"{key}: .*no phase estimator or wearer"):
        loop_parameters({part: {name: value}})
    loop_file = tmp_path / "loop.yaml"
    loop_file.write_text(yaml.safe_dump({"control_loop": {"ros__parameters": {
        part: {name: value}}}}))
    res = subprocess.run([sys.executable, "-m", "orthosis_ros.nodes.control_loop", "--ros-args",
                          "--params-file", str(loop_file)], capture_output=True, text=True,
                         timeout=120, stdin=subprocess.DEVNULL)
    lines = [x for x in (res.stdout + res.stderr).splitlines() if x.strip()]
    assert res.returncode == 2 and len(lines) == 1, lines
    assert lines[0].startswith(f"control_loop: error: {key}: "), lines
    params = yaml.safe_load((REPO_ROOT / "config" / "controller.yaml").read_text())
    params[part]["ros__parameters"][name] = value
    bad = tmp_path / "controller.yaml"
    bad.write_text(yaml.safe_dump(params))
    res = subprocess.run([sys.executable, "-m", "orthosis_ros.commands.cli", "bringup",
                          "--mode", "loop", "--cycles", "1", "--params-file", str(bad)],
                         capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    lines = [x for x in (res.stdout + res.stderr).splitlines() if x.strip()]
    assert res.returncode == 2 and len(lines) == 1, lines
    assert key in lines[0] and str(bad) in lines[0], lines


def test_bringup_loop_refuses_the_estimator_options():
    for argv in (["--estimator", "ekf"], ["--cadence-schedule", "constant:1.0"]):
        res = subprocess.run([sys.executable, "-m", "orthosis_ros.commands.cli", "bringup",
                              "--mode", "loop", "--cycles", "1", *argv], capture_output=True,
                             text=True, timeout=120, stdin=subprocess.DEVNULL)
        lines = [x for x in (res.stdout + res.stderr).splitlines() if x.strip()]
        assert res.returncode == 2 and len(lines) == 1, lines
        assert "--mode loop runs no phase estimator or wearer" in lines[0], lines


def test_a_control_loop_section_is_checked_against_the_loops_table(tmp_path):
    """bringup's params file may carry the loop's own parameters (config/controller.yaml says
    so): they are checked against the loop's SPECS, in any mode, as the nodes' are."""
    import yaml

    from orthosis_ros.commands import bringup, bringup_config
    from orthosis_ros.ros.param_file import ConfigError
    params = yaml.safe_load((REPO_ROOT / "config" / "controller.yaml").read_text())
    params["control_loop"] = {"ros__parameters": {"overrun_fault_periods": 20,
                                                  "gait_phase": {"cycles": 3}}}
    good = tmp_path / "good.yaml"
    good.write_text(yaml.safe_dump(params))
    ov = bringup_config.overrides(bringup.build_parser().parse_args(["--mode", "loop"]))
    values = bringup_config.check_configuration(str(good), ov)
    assert values["control_loop"]["overrun_fault_periods"] == 20
    assert values["control_loop"]["gait_phase.cycles"] == 3
    assert "control_loop" not in bringup_config.check_configuration(  # no section: not imported
        str(REPO_ROOT / "config" / "controller.yaml"), ov)
    out = bringup_config.loop_params_file(str(good), ov, str(tmp_path / "loop.yaml"))
    loop = yaml.safe_load(Path(out).read_text())["control_loop"]["ros__parameters"]
    assert loop["overrun_fault_periods"] == 20
    assert loop["gait_phase"]["cycles"] == 3 and loop["gait_phase"]["autostart"] is False
    params["control_loop"]["ros__parameters"]["overrun_fault_periods"] = 5000
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(params))
    with pytest.raises(ConfigError, match="control_loop.overrun_fault_periods: 5000 is "
                                          "outside the range"):
        bringup_config.check_configuration(str(bad), ov)


def _spin_until(executor, pred, timeout_s):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)
        if pred():
            return True
    return pred()


def test_loop_node_skips_topics_nobody_subscribes_to_and_sends_every_row_once_one_does(
        leased_domain):
    """The observation publisher serialises and publishes only topics with a subscription
    matched: with a foreign node subscribed to joint_states only, no gait/phase message is
    written; once it also subscribes to gait/phase, every later tick's phase arrives, and
    joint_states never missed a tick. The heartbeat's sequence still counts every evaluation.
    The loop is stepped by hand (the node configured, its thread not started)."""
    rclpy = pytest.importorskip("rclpy")
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from orthosis_ros.nodes.control_loop import ControlLoopNode
    rclpy.init()
    executor = SingleThreadedExecutor()
    node = probe = None
    try:
        # the node's own publisher (observer: thread), driven call by call here; the observer
        # process publishes with the same TickPublisher
        node = ControlLoopNode(parameter_overrides=[Parameter("autostart", value=False),
                                                    Parameter("observer", value="thread")])
        node.trigger_configure()
        probe = rclpy.create_node("loop_skip_probe")
        executor.add_node(probe)
        js, phase = [], []
        probe.create_subscription(JointState, "joint_states", lambda m: js.append(m), 10000)
        p_phase, p_js = node.pubs[1], node.pubs[5]
        assert _spin_until(executor, lambda: p_js.get_subscription_count() >= 1, 20.0)
        writes = []
        inner = node.phase_writer.write
        node.phase_writer.write = lambda *a: writes.append(1) or inner(*a)
        loop, ring = node.loop, node.ring
        loop.clock.start()

        def run(n):
            for _ in range(n):
                assert loop.step(time.time_ns())
            while ring.head > ring.tail:
                node.publish()
        seq0 = node.heartbeat.seq
        run(30)
        assert _spin_until(executor, lambda: len(js) >= 30, 10.0) and len(js) == 30
        assert p_phase.get_subscription_count() == 0 and writes == []  # nobody: not written
        assert node.heartbeat.seq - seq0 >= 30  # one per evaluation, published or not
        probe.create_subscription(Float64MultiArray, "gait/phase",
                                  lambda m: phase.append(m.data[0]), 10000)
        assert _spin_until(executor, lambda: p_phase.get_subscription_count() >= 1, 20.0)
        run(20)
        assert _spin_until(executor, lambda: len(phase) >= 20 and len(js) >= 50, 10.0)
        assert len(writes) == len(phase) == 20 and len(js) == 50
        # the phase of ticks 30-49: k / rate_hz of an 8 s cycle at 100 Hz (gait/phase's first
        # field is the time since the start)
        assert_allclose(phase, np.arange(30, 50) / 100.0, rtol=0, atol=1e-12)
    finally:
        for n in (probe, node):
            if n is not None:
                n.destroy_node()
        rclpy.try_shutdown()


def test_loop_node_parameters_services_and_lifecycle(leased_domain):
    rclpy = pytest.importorskip("rclpy")
    from lifecycle_msgs.srv import GetState
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from std_msgs.msg import Float64MultiArray
    from std_srvs.srv import SetBool, Trigger

    from orthosis_ros.nodes.control_loop import PARTS, SHARED, ControlLoopNode
    rclpy.init()
    executor = SingleThreadedExecutor()
    node = probe = None
    try:
        node = ControlLoopNode(parameter_overrides=[
            Parameter("autostart", value=True), Parameter("gait_phase.autostart", value=False)])
        probe = rclpy.create_node("loop_probe")
        executor.add_node(node)
        executor.add_node(probe)
        # every part's parameter, with the part's own range
        for part, table in PARTS.items():
            for name, spec in table.items():
                if name in SHARED or name == "autostart":
                    continue
                d = node.describe_parameter(f"{part}.{name}")
                assert d.read_only == spec.read_only, name
                if spec.lo is not None and isinstance(spec.default, float):
                    r = d.floating_point_range[0]
                    assert (r.from_value, r.to_value) == (spec.lo, spec.hi), name

        def refused(name, value):
            r = node.set_parameters([Parameter(name, value=value)])[0]
            return (not r.successful), r.reason
        ok, reason = refused("dynamics.assist_level", 1.5)
        assert ok and "range" in reason
        ok, reason = refused("safety_monitor.dbm_warn_m", 0.001)  # below the stop margin
        assert ok and "dbm_warn_m" in reason
        ok, reason = refused("rate_hz", 200.0)
        assert ok and "fixed" in reason
        assert node.set_parameters([Parameter("dynamics.assist_level", value=0.5)])[0].successful
        assert node.loop.controller.config.assist_level == 0.5  # taken up by the loop

        phase = []
        sub = probe.create_subscription(Float64MultiArray, "gait/phase",
                                        lambda m: phase.append(m.data[0]), 1000)
        # the per-tick topics come from the loop's observer process: matched before the gait
        # starts, or its first rows go to nobody (as bringup waits for every topic)
        assert _spin_until(executor, lambda: sub.get_publisher_count() >= 1, 30.0)

        def call(srv, name, req):
            cli = probe.create_client(srv, name)
            assert cli.wait_for_service(timeout_sec=10.0), name
            fut = cli.call_async(req)
            assert _spin_until(executor, fut.done, 10.0), name
            return fut.result()
        assert call(GetState, "/control_loop/get_state", GetState.Request()).current_state \
            .label == "active"
        _spin_until(executor, lambda: False, 0.3)
        assert not phase  # gait_phase.autostart false: no tick until started
        assert call(Trigger, "gait/start", Trigger.Request()).success
        assert _spin_until(executor, lambda: len(phase) >= 20, 10.0)
        assert call(SetBool, "gait/pause", SetBool.Request(data=True)).success
        _spin_until(executor, lambda: False, 0.2)
        n = len(phase)
        _spin_until(executor, lambda: False, 0.3)
        assert len(phase) == n  # paused
        assert call(Trigger, "gait/stop", Trigger.Request()).success
        assert call(Trigger, "gait/start", Trigger.Request()).success
        assert _spin_until(executor, lambda: len(phase) >= n + 5, 10.0)
        t = np.array(phase) * 100.0
        assert_allclose(t[:n], np.arange(n), atol=1e-6)  # ticks 0, 1, ... to the pause
        assert t[n] == 0.0  # stop reset the phase
        r = call(Trigger, "safety/reset", Trigger.Request())
        assert r.success and r.message.startswith("reset from")
        stats = call(Trigger, "/control_loop/loop_stats", Trigger.Request())
        assert '"ticks_run"' in stats.message
    finally:
        for n_ in (node, probe):
            if n_ is not None:
                n_.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()


# --- the loop process under outside injectors -------------------------------------------------

def _loop_process(tmp_path, env, rate_hz=100.0, **extra):
    """The control_loop node in its own process (100 Hz unless given; the gait started by the
    caller)."""
    from argparse import Namespace

    from orthosis_ros.commands import bringup_config
    ov = bringup_config.overrides(Namespace(rate_hz=rate_hz, cycle_time_s=8.0, cycles=0,
                                            assist_level=1.0, mode="loop"))
    path = bringup_config.loop_params_file(str(REPO_ROOT / "config" / "controller.yaml"), ov,
                                           str(tmp_path / "control_loop.yaml"))
    args = [a for k, v in extra.items() for a in ("-p", f"{k}:={v}")]
    return subprocess.Popen([sys.executable, "-m", "orthosis_ros.nodes.control_loop",
                             "--ros-args", "--params-file", path, *args], env=env,
                            start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)


class _Probe:
    """This process's view of the loop: its heartbeats and driver status, its services."""

    def __init__(self, rclpy):
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import Float64MultiArray

        from orthosis_ros.ros.heartbeat import parse_heartbeat
        from orthosis_ros.ros.msg_conv import DRIVER_STATUS_LABELS
        rclpy.init()
        self.rclpy = rclpy
        self.node = rclpy.create_node("loop_injector")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.beats, self.status = [], []
        self.node.create_subscription(DiagnosticStatus, "safety/state",
                                      lambda m: self.beats.append(parse_heartbeat(m)), 1000)
        self.node.create_subscription(Float64MultiArray, "driver/status",
                                      lambda m: self.status.append(tuple(m.data)), 1000)
        self.col = {n: i for i, n in enumerate(DRIVER_STATUS_LABELS)}

    def spin(self, pred, timeout_s):
        return _spin_until(self.executor, pred, timeout_s)

    def call(self, name, timeout_s=60.0):
        from std_srvs.srv import Trigger
        cli = self.node.create_client(Trigger, name)
        assert cli.wait_for_service(timeout_sec=timeout_s), name
        fut = cli.call_async(Trigger.Request())
        assert self.spin(fut.done, timeout_s), name  # answered once configure is done
        return fut.result()

    def close(self):
        self.node.destroy_node()
        self.executor.shutdown()
        self.rclpy.try_shutdown()


def _stop(proc):
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


# a real-time run against a SIGSTOP: on the upright run gait (session 10) the check after the
# reset failed once in a fresh-clone CI run and once in 10 runs beside two busy loops (never in
# 13 alone); its cause is not identified yet (the assertion now lists the beats after the
# reset): rerun, as this file's other real-time runs, not loosened
@pytest.mark.flaky(reruns=2)
def test_sigstop_of_the_loop_process_is_an_overrun_fault_latched_and_reset(tmp_path, env):
    """SIGSTOP the loop's process for 30 periods (the limit is 10): after SIGCONT the first
    tick is an overrun fault, STOP_ASSIST stale_input latched, the guard holds; the reset is
    refused while the condition holds, accepted after, and the guard clears its latch."""
    rclpy = pytest.importorskip("rclpy")
    proc = _loop_process(tmp_path, env, autostart="true")
    probe = _Probe(rclpy)
    try:
        assert probe.call("gait/start").success
        assert probe.spin(lambda: len(probe.beats) >= 50, 30.0), proc.stderr
        assert all(b.level == 0 for b in probe.beats[-20:])
        assert json.loads(probe.call("/control_loop/loop_stats").message)[
            "overrun_faults"] == 0
        os.kill(proc.pid, signal.SIGSTOP)
        time.sleep(0.3)
        os.kill(proc.pid, signal.SIGCONT)
        assert probe.spin(lambda: any(b.level >= 2 for b in probe.beats), 10.0)
        tripped = next(b for b in probe.beats if b.level >= 2)
        assert tripped.latched and "stale_input" in tripped.reasons
        stats = json.loads(probe.call("/control_loop/loop_stats").message)
        assert stats["overrun_faults"] >= 1
        assert "STOP_ASSIST:stale_input" in stats["safety_events"]
        # the driver part holds on the monitor's stop and latches it
        c = probe.col
        n = len(probe.status)
        assert probe.spin(lambda: len(probe.status) >= n + 5, 10.0)
        assert probe.status[-1][c["mode"]] == float(GuardMode.HOLD)
        assert probe.status[-1][c["latched"]] == 1.0
        # the reset, as the monitor's: accepted once the hold-off has passed on time
        ok = False
        deadline = time.monotonic() + 15.0
        while not ok and time.monotonic() < deadline:
            ok = probe.call("safety/reset").success
            if not ok:
                probe.spin(lambda: False, 0.3)
        assert ok
        n = len(probe.beats)
        assert probe.spin(lambda: len(probe.beats) >= n + 20, 10.0)
        assert all(b.level == 0 and not b.latched for b in probe.beats[-10:]), [
            (b.level, b.latched, b.reasons) for b in probe.beats[n:]]
        n = len(probe.status)
        probe.spin(lambda: False, 1.5)  # the guard's own reset hold-off (1 s)
        assert probe.status[-1][c["latched"]] == 0.0
        assert probe.status[-1][c["mode"]] == float(GuardMode.ASSIST)
    finally:
        probe.close()
        _stop(proc)


def _stop_for(pid: int, seconds: float) -> None:
    """SIGSTOP ``pid``, SIGCONT it ``seconds`` later (busy-waited: a sleep may overshoot)."""
    os.kill(pid, signal.SIGSTOP)
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass
    os.kill(pid, signal.SIGCONT)


@pytest.mark.flaky(reruns=2)
def test_sigstop_at_1_khz_trips_past_20_ms_not_at_15(tmp_path, env):
    """The overrun fault's 20 ms floor, from outside, at 1 kHz (overrun_fault_periods 10: 10
    periods are 10 ms). A SIGSTOP of the loop's process for 15 ms: the tick after SIGCONT
    starts 14-20 ms late and is no fault (the loop runs on, OK). For 40 ms: a latched
    STOP_ASSIST stale_input. (A loaded machine can stall the process past 20 ms on its own:
    then the first check fails, and the test reruns.)"""
    rclpy = pytest.importorskip("rclpy")
    # the loop thread under SCHED_FIFO as bringup runs it (time-shared if refused): resumed,
    # it runs at once, so the lateness is the stop's, not the run queue's
    proc = _loop_process(tmp_path, env, rate_hz=1000.0, autostart="true",
                         realtime_priority=10)
    probe = _Probe(rclpy)

    def stats():
        return json.loads(probe.call("/control_loop/loop_stats").message)
    try:
        assert probe.call("gait/start", timeout_s=120.0).success
        assert probe.spin(lambda: len(probe.beats) >= 500, 60.0), proc.stderr
        before = stats()
        assert before["overrun_faults"] == 0 and before["max_lateness_s"] < 0.013, before
        _stop_for(proc.pid, 0.015)
        n = len(probe.beats)
        assert probe.spin(lambda: len(probe.beats) >= n + 300, 20.0)
        after = stats()
        # the stop was seen (the tick after it started late by about the stop's length) ...
        assert 0.013 <= after["max_lateness_s"] < 0.020, after
        # ... and is no fault: the loop assists on
        assert after["overrun_faults"] == 0 and after["safety_events"] == [], after
        assert all(b.level == 0 for b in probe.beats[n:])
        _stop_for(proc.pid, 0.040)
        assert probe.spin(lambda: any(b.level >= 2 for b in probe.beats[n:]), 20.0)
        tripped = next(b for b in probe.beats[n:] if b.level >= 2)
        assert tripped.latched and "stale_input" in tripped.reasons
        last = stats()
        assert last["max_lateness_s"] >= 0.035 and last["overrun_faults"] >= 1, last
        assert "STOP_ASSIST:stale_input" in last["safety_events"]
        assert last["observer_events_dropped"] == 0
    finally:
        probe.close()
        _stop(proc)


def test_a_foreign_command_publisher_cannot_reach_the_loops_drives(tmp_path, env):
    """A foreign node floods knee/command and motor/command with 500 N m: the loop's command
    path has no topic, so the device torque stays the loop's own (within the guard's cap),
    the loop subscribes to neither topic, and the level stays OK."""
    rclpy = pytest.importorskip("rclpy")
    from sensor_msgs.msg import JointState
    proc = _loop_process(tmp_path, env, autostart="true")
    probe = _Probe(rclpy)
    try:
        subs = json.loads(probe.call("/control_loop/connections").message)["sub"]
        assert "/knee/command" not in subs and "/motor/command" not in subs
        assert probe.call("gait/start").success
        assert probe.spin(lambda: len(probe.status) >= 50, 30.0), proc.stderr
        pubs = [probe.node.create_publisher(JointState, t, 10)
                for t in ("knee/command", "motor/command")]
        msg = JointState(name=["right_knee", "left_knee"], position=[0.0, 0.0],
                         velocity=[0.0, 0.0], effort=[500.0, -500.0])
        n0 = len(probe.status)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            for p in pubs:
                p.publish(msg)
            probe.spin(lambda: False, 0.01)
        assert len(probe.status) > n0 + 20
        c = probe.col
        during = np.array(probe.status[n0:])
        dev = during[:, [c["device_right_nm"], c["device_left_nm"]]]
        cap = during[:, [c["knee_cap_right_nm"], c["knee_cap_left_nm"]]]
        assert np.all(np.abs(dev) <= cap + 1e-9)
        # the flood's +500/-500 would be both knees at their caps with opposite signs
        live = (cap > 0).all(axis=1)
        assert not np.any(live & (dev[:, 0] >= cap[:, 0] - 1e-9)
                          & (dev[:, 1] <= -cap[:, 1] + 1e-9))
        stats = json.loads(probe.call("/control_loop/loop_stats").message)
        if stats["overrun_faults"] == 0:  # a loaded machine may stall the loop on its own
            assert np.all(during[:, c["mode"]] == float(GuardMode.ASSIST))
            assert all(b.level == 0 for b in probe.beats[-50:])
            assert stats["safety_events"] == []
    finally:
        probe.close()
        _stop(proc)


def test_bringup_takes_2_khz_in_loop_mode_and_refuses_it_with_the_reason_elsewhere():
    from argparse import Namespace

    from orthosis_ros.commands import bringup_config
    from orthosis_ros.ros.param_file import ConfigError
    ov = bringup_config.overrides(Namespace(rate_hz=2000.0, cycle_time_s=8.0, cycles=1,
                                            assist_level=1.0))
    params = bringup_config.default_params_file()
    values = bringup_config.check_configuration(params, ov, "loop")
    assert values["gait_phase"]["rate_hz"] == 2000.0
    for mode in ("single", "multi"):
        with pytest.raises(ConfigError) as err:
            bringup_config.check_configuration(params, ov, mode)
        text = str(err.value)
        assert "\n" not in text and "1000.0]" in text and "--mode loop" in text, text
    ov = bringup_config.overrides(Namespace(rate_hz=2500.0, cycle_time_s=8.0, cycles=1,
                                            assist_level=1.0))
    with pytest.raises(ConfigError, match="2000"):  # the loop's own range
        bringup_config.check_configuration(params, ov, "loop")


def _observer_breaker(tmp_path, env):
    """An outside injector, a file: a ``sitecustomize`` on the loop's PYTHONPATH that ends the
    loop's observer process at its start (status 3), as a loaded machine's too-slow start or a
    broken install would; every other process runs as usual."""
    d = tmp_path / "breaker"
    d.mkdir()
    (d / "sitecustomize.py").write_text(
        "import os, sys\n"
        "if 'orthosis_ros.nodes.loop_observer' in getattr(sys, 'orig_argv', []):\n"
        "    os._exit(3)\n")
    return dict(env, PYTHONPATH=str(d) + os.pathsep + env["PYTHONPATH"])


def test_a_loop_whose_observer_fails_to_start_exits_with_one_line_not_a_traceback(tmp_path, env):
    """Issue 15's one-line rule at start-up: the observer process exits at its start, the
    loop's configure fails (``exited with status 3``) and the node is not activated (before,
    ``trigger_activate`` from ``unconfigured`` ended in a traceback). The node process exits
    with status 1 and one error line; bringup --mode loop says so and exits 1."""
    pytest.importorskip("rclpy")
    broken = _observer_breaker(tmp_path, env)
    proc = _loop_process(tmp_path, broken, autostart="true")
    try:
        _, err = proc.communicate(timeout=120)
    finally:
        _stop(proc)
    assert proc.returncode == 1, err
    assert "Traceback" not in err, err
    assert "exited with status 3" in err, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("control_loop: error: configure failed"), err
    run = subprocess.run([sys.executable, "-m", "orthosis_ros.commands.cli", "bringup",
                          "--mode", "loop", "--cycles", "1", "--cycle-time-s", "1",
                          "--paper-clock"], env=broken, capture_output=True, text=True,
                         timeout=180)
    assert run.returncode == 1, run.stderr
    assert "Traceback" not in run.stderr, run.stderr
    assert "control_loop: error: configure failed" in run.stderr, run.stderr
