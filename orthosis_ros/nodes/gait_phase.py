"""Gait-phase publisher: phase and reference joint trajectory point at a fixed rate.

Publishes ``gait/reference`` (trajectory_msgs/JointTrajectory, one point, all 8 joints, angles,
rates, accelerations; ``time_from_start`` is the in-cycle phase time, header stamp the publish
time) and ``gait/phase`` (std_msgs/Float64MultiArray: total time, in-cycle time, cycle fraction,
stance side, contact phase index, cycle count). Services ``gait/start``, ``gait/stop``
(std_srvs/Trigger) and ``gait/pause`` (std_srvs/SetBool).

Estimator mode (``estimator`` other than ``clock``, :mod:`orthosis_ros.control.phase`): the
phase is estimated from the wearer's thigh IMU (``thigh/imu``, sensor_msgs/Imu, angle as a
rotation about -y, rate as ``-angular_velocity.y``) and foot switches (``foot/contact``), each
IMU sample updating the estimator at its header stamp (time from the clock, never the tick
count). With ``known_start`` the walk starts at the gait's phase 0 with the gait (the first
IMU sample comes with the first reference) and the estimate starts there, calibrated
(:meth:`orthosis_ros.control.phase.PhaseEstimator.set_known_start`; before the first sample,
for at most the estimator's ``max_gap_s``, the estimate is the start's). Each tick then
publishes the estimate, carried forward to the tick's time at the estimated cadence for at most
:data:`ESTIMATE_MAX_AGE_S` past its newest sample (after that: the held phase, confidence 0),
on ``gait/estimate`` (Float64MultiArray, :data:`ESTIMATE_LABELS`) and the
time-scaled reference at it on ``gait/reference`` (``time_from_start`` = phase x
``cycle_time_s``; rates and accelerations at the estimated cadence), both with the tick's stamp.
(std_srvs/Trigger) and ``gait/pause`` (std_srvs/SetBool). Every reference carries the run
token (``run_token``) as ``header.frame_id``.

The end of a finite gait (``cycles``) is a state, not a fault: ``gait/finished``
(std_msgs/Bool, transient local) goes True, the driver holds and ramps its torque to zero and
the monitor stops judging the gait's inputs as stale. With ``exit_when_finished`` the node then
exits 0 after ``finish_linger_s`` (the launch file ends the whole launch on that exit).
"""

from __future__ import annotations

import struct
import time

import numpy as np
from rclpy.node import Node
import rclpy
from sensor_msgs.msg import Imu
from std_msgs.msg import Bool, Float64MultiArray
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory

from ..ros.cdr import serialize_cdr
from ..ros.cdr_fields import Float64ArrayWriter
from ..control.phase import (ESTIMATORS, EstimatorConfig, PhaseInput, ThighReference,
                             make_estimator)
from ..core.body import load_body
from ..core.analysis import gait_samples
from ..core.gait import CONTACT_PHASES, load_gait
from ..core.time_scaling import phase_table
from ..core.kinematics import JOINTS
from ..ros.msg_conv import reference_msg
from ..ros.params import ParamSpec, config_path, declare_all
from ..ros.paths import RUN_GAIT_FILE
from ..ros.graph import add_connections_service
from ..ros.node_help import exit_for_help
from ..ros.spin import run_node
from ..ros import topics

ESTIMATE_LABELS = ("t_s", "phase", "cadence_hz", "confidence", "t_cycle_s", "stamp_sec",
                   "stamp_nanosec", "cadence_sigma_hz", "phase_sigma")
PHASE_LABELS = ("t_s", "t_cycle_s", "cycle_fraction", "stance_right", "contact_index", "cycle")
#: a gap between two IMU samples longer than this (s) is a sensor fault of the estimate: the
#: safety monitor's stale limit at the default 100 Hz (15 periods), not the estimators' own
#: 0.1 s, as the monitor judges a stalled chain; measured at load 10-30 on 2 cores, the
#: default run's samples had gaps of 0.10-0.13 s a few times a run, each a stop with 0.1 s
SAMPLE_GAP_S = 0.15
#: the estimate is carried forward from its newest sample (at the estimated cadence) for at
#: most this long (s); past it the tick publishes the held phase with confidence 0: the IMU has
#: stopped, or its samples stopped coming, and the estimator alone would judge that only at a
#: next sample (PhaseEstimator.predict). Above SAMPLE_GAP_S, so that a gap the estimator
#: forgives is forgiven here too; a stall of this node that long is a stale reference at the
#: driver already (its limit at 100 Hz is 150 ms)
ESTIMATE_MAX_AGE_S = 0.2
_STAMP = struct.Struct("<iI")  # header.stamp right after the 4-byte CDR encapsulation

SPECS = {
    "rate_hz": ParamSpec(100.0, "publish rate (Hz); cycle_time_s * rate_hz must be whole",
                         25.0, 1000.0, read_only=True),
    "cycle_time_s": ParamSpec(8.0, "gait cycle time (s), rescales the gait", 0.5, 60.0,
                              read_only=True),
    "gait_file": ParamSpec("", "gait YAML; empty: config/" + RUN_GAIT_FILE),
    "cycles": ParamSpec(0, "stop after this many cycles; 0 runs until stopped (applied live)",
                        0, 1000000),
    "autostart": ParamSpec(True, "start publishing at once; set true live, it starts an idle "
                                 "gait"),
    "estimator": ParamSpec("clock", "phase source: clock (fixed playback) or an estimator "
                           "from the thigh IMU and foot switches: " + ", ".join(ESTIMATORS[1:])),
    "body_file": ParamSpec("", "body YAML (estimator mode; a rollover gait's contact "
                                "phases); empty: config/body.yaml"),
    "known_start": ParamSpec(False, "estimator mode: the wearer starts walking at the gait's "
                             "phase 0 with the gait (the agreed start posture), so the estimate "
                             "starts there, calibrated, instead of waiting for a heel strike"),
    "run_token": ParamSpec("", "per-run token: the frame_id of every reference",
                           read_only=True),
    "exit_when_finished": ParamSpec(False, "exit (status 0) once a finite gait has ended"),
    "finish_linger_s": ParamSpec(1.0, "after the end, before exiting: the driver's ramp",
                                 0.0, 60.0),
}


class GaitPhasePublisher(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("gait_phase", **kwargs)
        self.p = declare_all(self, SPECS, self._cross_check)
        add_connections_service(self)
        self.gait = load_gait(self.p["gait_file"] or config_path(RUN_GAIT_FILE),
                              cycle_time_s=self.p["cycle_time_s"])
        ticks = self.p["cycle_time_s"] * self.p["rate_hz"]
        self.n_per_cycle = int(round(ticks))
        if abs(ticks - self.n_per_cycle) > 1e-6:
            self.get_logger().warning(
                f"cycle_time_s {self.p['cycle_time_s']:g} * rate_hz {self.p['rate_hz']:g} = "
                f"{ticks:g} ticks per cycle is not whole: the cycle runs {self.n_per_cycle} "
                f"ticks = {self.n_per_cycle / self.p['rate_hz']:.4f} s")
        # The gait is periodic and the ticks lie on one grid: evaluate it once, vectorised
        # (evaluating one sample costs ~0.5 ms, half of a 1 kHz period).
        t = np.arange(self.n_per_cycle) / self.p["rate_hz"]
        # a rollover gait's contact phases come from where the body puts its feet
        self.body = load_body(self.p["body_file"] or config_path("body.yaml"))
        g = gait_samples(self.body, self.gait, t, close=False)
        contact = [float(CONTACT_PHASES.index(str(c))) for c in g.contact]
        self.rows = [(float(g.stance_right[k]), contact[k]) for k in range(self.n_per_cycle)]
        # Every tick's reference serialized once (exact CDR, bag.serialize_cdr; ~0.4 kB a
        # tick, 3 MB at 1 kHz): a tick copies its bytes and writes the stamp, so building the
        # message and converting it to C (inside the measured latency) is gone from the tick.
        self.ref_cdr = []
        for k in range(self.n_per_cycle):
            m = reference_msg(JOINTS, float(t[k]), g.q[k], g.qd[k], g.qdd[k])
            m.header.frame_id = self.p["run_token"]
            self.ref_cdr.append(serialize_cdr(m))
        self.phase_writer = Float64ArrayWriter(PHASE_LABELS, "gait_phase")
        self.pub_ref = self.create_publisher(JointTrajectory, topics.GAIT_REFERENCE, 10)
        self.pub_phase = self.create_publisher(Float64MultiArray, topics.GAIT_PHASE, 10)
        self.pub_finished = self.create_publisher(Bool, topics.GAIT_FINISHED,
                                                  topics.latched_qos())
        self.finished_at = None
        self.pub_finished.publish(Bool(data=False))  # a late joiner learns this run is on
        self.create_service(Trigger, topics.GAIT_START, self._start)
        self.create_service(Trigger, topics.GAIT_STOP, self._stop)
        self.create_service(SetBool, topics.GAIT_PAUSE, self._pause)
        self.k = 0
        self.running = bool(self.p["autostart"])
        self.finished = False
        self.estimator = None
        if self.p["estimator"] != "clock":
            self._setup_estimator()
        self.timer = self.create_timer(1.0 / self.p["rate_hz"], self._tick)
        self.add_post_set_parameters_callback(self._apply)

    def _setup_estimator(self) -> None:
        name = self.p["estimator"]
        if name not in ESTIMATORS:
            raise ValueError(f"gait_phase: estimator {name!r} unknown; allowed: "
                             f"{', '.join(ESTIMATORS)}")
        body = self.body
        self.ptable = phase_table(body, self.gait)
        self.estimator = make_estimator(name, ThighReference.from_table(self.ptable, self.gait),
                                        EstimatorConfig(max_gap_s=SAMPLE_GAP_S))
        if self.p["known_start"]:
            self.estimator.set_known_start(0.0)
        unit = gait_samples(body, self.gait.with_cycle_time(1.0), self.ptable.phase, close=False)
        self.phase_rows = [(float(sr), float(CONTACT_PHASES.index(str(c))))
                           for sr, c in zip(unit.stance_right, unit.contact)]
        self.contacts = (False, False, False, False)
        self.est_writer = Float64ArrayWriter(ESTIMATE_LABELS, "gait_estimate")
        self.pub_est = self.create_publisher(Float64MultiArray, topics.GAIT_ESTIMATE, 10)
        self.create_subscription(Imu, topics.THIGH_IMU, self._on_imu, 10)
        self.create_subscription(Float64MultiArray, topics.FOOT_CONTACT, self._on_contact, 10)
        self.est_cycles, self.est_prev_phase = 0, 0.0
        self.est_start_ns = None  # the first estimate tick (the gait's start)

    def _on_contact(self, msg: Float64MultiArray) -> None:
        d = msg.data
        if len(d) >= 5:
            self.contacts = tuple(bool(x > 0.5) for x in d[1:5])

    def _on_imu(self, msg: Imu) -> None:
        o = msg.orientation
        angle = -2.0 * float(np.arctan2(o.y, o.w))  # flexion: a rotation about -y
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self.estimator.update(PhaseInput(t, angle, -float(msg.angular_velocity.y),
                                         *self.contacts))

    def _cross_check(self, name, value):
        if name in ("rate_hz", "cycle_time_s") and hasattr(self, "p"):
            return f"{name} is read-only: the tick grid is built from it at start-up"
        if name == "gait_file" and hasattr(self, "p"):
            return "gait_file is fixed after start-up: the references are built from it once"
        if name in ("estimator", "body_file", "known_start") and hasattr(self, "p"):
            return f"{name} is fixed after start-up"
        return None

    def _apply(self, params) -> None:
        """cycles and autostart take effect at once (the node used to report success and
        keep the old values)."""
        for prm in params:
            if prm.name in ("cycles", "autostart"):
                self.p[prm.name] = prm.value
            if prm.name == "autostart" and prm.value and not self.running:
                self._begin()

    def _begin(self) -> str:
        """Start (or resume) the gait; after it finished its cycles, from tick 0 again."""
        if self.finished:
            self.k = 0
            self.finished = False
            self.running = True
            return "restarted at tick 0 (the previous run had finished its cycles)"
        self.running = True
        return f"started at tick {self.k}"

    def _start(self, _req, res):
        res.success, res.message = True, self._begin()
        self.finished_at = None  # a restarted gait does not exit at the old run's end
        self.pub_finished.publish(Bool(data=False))
        return res

    def _stop(self, _req, res):
        self.running, self.k = False, 0
        res.success, res.message = True, "stopped; phase reset to 0"
        return res

    def _pause(self, req, res):
        self.running = not req.data
        res.success, res.message = True, "paused" if req.data else "resumed"
        return res

    def _tick(self) -> None:
        if self.finished_at is not None and self.p["exit_when_finished"] \
                and time.monotonic() - self.finished_at >= self.p["finish_linger_s"]:
            self.finished_at = None
            rclpy.try_shutdown(context=self.context)  # run_node returns: exit status 0
            return
        if not self.running:
            return
        cycles = self.p["cycles"]
        if cycles and self.k >= cycles * self.n_per_cycle:
            self.running, self.finished = False, True
            self.finished_at = time.monotonic()
            self.pub_finished.publish(Bool(data=True))
            return
        if self.estimator is not None:
            self._tick_estimate()
            return
        rate = self.p["rate_hz"]
        kc = self.k % self.n_per_cycle
        t_cycle = kc / rate  # the same grid the dynamics node's table uses
        stance_right, contact = self.rows[kc]
        buf = bytearray(self.ref_cdr[kc])
        _STAMP.pack_into(buf, 4, *divmod(self.get_clock().now().nanoseconds, 1_000_000_000))
        self.pub_ref.publish(bytes(buf))  # bytes go out as they are
        self.pub_phase.publish(self.phase_writer.write((
            self.k / rate, t_cycle, kc / self.n_per_cycle, stance_right, contact,
            float(self.k // self.n_per_cycle))))
        self.k += 1

    def _tick_estimate(self) -> None:
        """Publish the estimate and the time-scaled reference at it, at this tick's time."""
        now_ns = self.get_clock().now().nanoseconds
        now = now_ns * 1e-9
        est = self.estimator.predict(now, ESTIMATE_MAX_AGE_S)
        rate, phase, confidence = est.phase_rate_hz, est.phase, est.confidence
        if self.estimator.t_prev is None:
            # no sample yet (the driver's first IMU sample answers the first reference): with
            # a known start the walk is at its start, for at most the estimator's sample gap;
            # otherwise, and after that, not confident
            if self.est_start_ns is None:
                self.est_start_ns = now_ns
            since = (now_ns - self.est_start_ns) * 1e-9
            known = self.estimator.known_start_phase
            ok = known is not None and since <= self.estimator.cfg.max_gap_s
            phase = (known + rate * since) % 1.0 if ok else phase
            confidence = 1.0 if ok else 0.0
        if phase < self.est_prev_phase - 0.5:
            self.est_cycles += 1
        self.est_prev_phase = phase
        T = self.p["cycle_time_s"]
        tb = self.ptable
        i = int(round(phase * tb.n)) % tb.n
        t_cycle = phase * T
        sec, nsec = divmod(now_ns, 1_000_000_000)
        self.pub_est.publish(self.est_writer.write(
            (now, phase, rate, confidence, t_cycle, float(sec), float(nsec),
             self.estimator.rate_sigma_hz, self.estimator.phase_sigma)))
        m = reference_msg(JOINTS, t_cycle, tb.q[i], tb.dq_dphase[i] * rate,
                          tb.d2q_dphase2[i] * rate * rate)
        m.header.frame_id = self.p["run_token"]  # the driver takes references of this run only
        buf = bytearray(serialize_cdr(m))
        _STAMP.pack_into(buf, 4, sec, nsec)
        self.pub_ref.publish(bytes(buf))
        stance_right, contact = self.phase_rows[i]
        self.pub_phase.publish(self.phase_writer.write((
            self.k / self.p["rate_hz"], t_cycle, phase, stance_right, contact,
            float(self.est_cycles))))
        self.k += 1


def main(args=None) -> None:
    if exit_for_help("gait_phase", __doc__, SPECS, args):
        return
    run_node(GaitPhasePublisher, args, "gait_phase", SPECS)


if __name__ == "__main__":
    main()
