"""Simulated motor driver (lifecycle node): the stand-in for the real knee drives.

A thin shell over :class:`orthosis_ros.control.driver_guard.DriverGuard` (the limits, the
watchdog, the heartbeat deadman, the latch, the graded reaction; see its notes) and
:class:`orthosis_ros.sim.plant.KneePlant` (knees from their rows of the equations of motion,
other joints on the reference, the patient supplying ``patient_share`` of the required torque
plus a stiffness).

Stepping: one plant step per ``gait/reference`` tick, under that tick's ``knee/command``
(matched by the header stamp it copies from the reference), or at the next reference, the
next tick's command or the driver's own timer if none came, so the command never waits behind
a plant step. A reference whose stamp does not advance is refused: one reference stream steps
the plant at most once per tick. The driver's own timer (one per period) runs the guard's
watchdog, the writer check and, when no reference has stepped the plant for 1.5 periods (a
stopped, hung or finished gait), steps the plant itself at the last tick under the guard's
output: the wearer's time goes on, so the hold and its ramp act, and ``joint_states`` keep
coming. The plant takes its reference from its table by the tick.

Writer identity: a per-run token given at configure (``run_token``; ``orthosis bringup`` and
the launch file draw a random one per run) must be the ``header.frame_id`` of every command and
reference and the ``token`` of every heartbeat; a message without it is refused and trips
``foreign_writer``. Every few periods the graph is checked as well: each control topic must
have exactly one publisher, the node named by ``command_writer``, ``reference_writer`` or
``monitor_writer`` (empty: any one node); a second writer trips whether it sends or not, and
copies of the token do not help it. GIDs from the message info were the other choice: this
rclpy's message info carries no publisher GID, and the EventsExecutor cannot call a callback
that takes the info.

Latch: the guard's latch is reported on ``driver/status`` (``latched``) and ``/diagnostics``
(status ``orthosis/sim_driver``: the reasons and what was seen, a foreign writer by node and
GID); a restarted monitor reads it and starts tripped. The latch clears only when the monitor's
heartbeat (right token, rising sequence, level OK) carries a higher ``reset_count`` and every
own condition has been clear for ``reset_holdoff_s``.

Mechanism: the four-bar of ``mechanism_file``, replaced by a design published on
``mechanism_design`` (std_msgs/String YAML, transient local, as ``orthosis optimize
--publish`` sends it and the dynamics node takes it up): the pinion torque limit then acts
through the new design's ratio. A design that does not assemble over the gait, or that the
motor cannot drive on it (``driver_takeup``), is refused.
Wearer mode (``wearer: true``): the knees belong to a simulated wearer
(:class:`orthosis_ros.sim.wearer.Wearer`) who walks the gait on a cadence schedule of their own
(``cadence_schedule``, e.g. ``step:1.0,1.25@8s``; ``stride_cv``; seeded by ``wearer_seed``),
stepped by the time between the references' stamps (the clock), not by the tick count. The
knee angles in ``joint_states`` are then the wearer's encoders (noise, quantisation, delay;
``sensor_noise: false`` makes every sensor ideal), and the driver also publishes the thigh IMU
(``thigh/imu``, sensor_msgs/Imu: the right thigh's sagittal angle as a rotation about -y, flexion
positive, and its rate as ``-angular_velocity.y``; ROS body axes x forward, y left, z up), the
foot switches (``foot/contact``, Float64MultiArray ``stamp_s, heel_right, toe_right,
heel_left, toe_left``) and, for evaluation only, the wearer's true phase and cadence
(``wearer/truth``). The four-bar ratio is taken at the wearer's phase.

Publishes ``joint_states`` (knee angle, rate, applied device torque as effort),
``motor_states`` (JointState of :data:`orthosis_ros.ros.msg_conv.MOTOR_NAMES`: the measured
winding current in A as the effort, sent just before the joint states of the same tick) and
``driver/status``
(:data:`STATUS_LABELS`). Fault injection: latency, dropped messages, encoder noise, stuck
encoder, NaN encoder, an encoder offset or slip, torque saturation, a transmission that
delivers only a fraction of the torque it reports, a current-sensor offset (seeded by
``fault_seed``). The guard's motion-against-torque check gets the knees' rows of the model
(:func:`orthosis_ros.control.drive.knee_model`, the plant's folded rows) and each step's
measured rates after it (``DriverGuard.observe``), at the estimate's cadence (driver_cadence).
"""

from __future__ import annotations

import collections
import time

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.lifecycle import LifecycleNode, State, TransitionCallbackReturn
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool, Float64MultiArray, String
from trajectory_msgs.msg import JointTrajectory

from ..control.driver_guard import DriverGuard
from ..control.drive import knee_model
from ..core.reference import KNEE_INDEX, reference_table
from ..core import fourbar as fb
from ..core.body import load_body
from ..core.device import dressed_body, load_device_option
from ..core.gait import load_gait
from ..ros.cdr_fields import (Float64ArrayWriter, JointStateWriter, frame_id_of,
                              joint_state_fields, reference_fields)
from ..ros.heartbeat import parse_heartbeat
from ..ros.msg_conv import (DRIVER_STATE_NAMES, DRIVER_STATUS_LABELS, MOTOR_NAMES,
                            joint_state_arrays)
from ..ros import topics
from ..ros.topics import DESIGN_TOPIC, design_qos, latched_qos
from ..sim.plant import KneePlant, MotorConfig
from ..sim.wearer import SensorConfig, StampClock, Wearer, parse_cadence_schedule
from ..ros.params import ParamSpec, config_path, declare_all
from ..ros.paths import RUN_GAIT_FILE
from ..ros.graph import add_connections_service
from ..ros.node_help import exit_for_help
from ..ros.spin import autostart, run_node
from .driver_cadence import DriverCadence
from .driver_reports import DriverReports
from .driver_takeup import DriverDesignTakeUp, driver_guard_config

CONTACT_LABELS = ("stamp_s", "heel_right", "toe_right", "heel_left", "toe_left")
TRUTH_LABELS = ("stamp_sec", "stamp_nanosec", "t_s", "phase", "cadence_hz", "phase_accel_hz_s")
STATUS_LABELS = DRIVER_STATUS_LABELS

SPECS = {
    "rate_hz": ParamSpec(100.0, "phase rate (Hz): one plant step per reference; the plant's "
                         "table, the guard's stale limit and the timer are built from it",
                         25.0, 1000.0, read_only=True),
    "cycle_time_s": ParamSpec(8.0, "gait cycle time (s); the plant's table is built from it",
                              0.5, 60.0, read_only=True),
    "patient_share": ParamSpec(0.0, "share of the required torque the patient gives (1-assist)",
                               0.0, 1.0),
    "patient_kp_nm_per_rad": ParamSpec(1500.0, "patient's own knee stiffness", 0.0, 10000.0),
    "patient_kd_nm_s_per_rad": ParamSpec(60.0, "patient's own knee damping", 0.0, 1000.0),
    "stale_periods": ParamSpec(15, "command, reference or heartbeat older than this many "
                               "periods (and 20 ms) trips the guard", 1, 1000, True),
    "torque_constant_nm_per_a": ParamSpec(0.5, "motor torque constant", 0.01, 10.0, True),
    "current_limit_a": ParamSpec(40.0, "motor current limit; trips at it", 0.1, 200.0, True),
    "torque_limit_nm": ParamSpec(20.0, "pinion torque limit", 0.1, 200.0, True),
    "knee_torque_limit_nm": ParamSpec(300.0, "knee torque limit, through the present ratio",
                                      1.0, 300.0, True),
    "hold_kp_nm_per_rad": ParamSpec(400.0, "stiffness of the hold after a fault", 0.0, 2000.0,
                                    True),
    "hold_kd_nm_s_per_rad": ParamSpec(20.0, "damping of the hold", 0.0, 200.0, True),
    "hold_ramp_s": ParamSpec(0.5, "the hold ramps to zero torque over this much double "
                             "support", 0.05, 10.0, True),
    "reset_holdoff_s": ParamSpec(1.0, "a reset needs every condition clear this long", 0.0,
                                 60.0, True),
    "residual_bound_nm": ParamSpec(80.0, "measured knee motion against the applied torque: "
                                   "a momentum residual over this (N m) trips", 5.0, 300.0,
                                   True),
    "residual_steps": ParamSpec(3, "... for this many steps running", 1, 50, True),
    "residual_cutoff_hz": ParamSpec(40.0, "cut-off of the momentum observer", 1.0, 200.0,
                                    True),
    "residual_settle_s": ParamSpec(3.0, "... judged once assist has run this long (after a "
                                   "start, hold or stop the wearer's torque settles)", 0.0,
                                   30.0, True),
    "run_token": ParamSpec("", "per-run token every command, reference and heartbeat carries",
                           read_only=True),
    "command_writer": ParamSpec("dynamics", "the one node allowed to publish knee/command "
                                "and motor/command; empty: any single node", read_only=True),
    "reference_writer": ParamSpec("gait_phase", "the one node allowed to publish "
                                  "gait/reference; empty: any single node", read_only=True),
    "monitor_writer": ParamSpec("safety_monitor", "the one node allowed to publish "
                                "safety/state; empty: any single node", read_only=True),
    "fault_latency_s": ParamSpec(0.0, "added latency of joint_states", 0.0, 1.0),
    "fault_drop_rate": ParamSpec(0.0, "fraction of joint_states dropped", 0.0, 1.0),
    "fault_encoder_noise_rad": ParamSpec(0.0, "encoder noise standard deviation", 0.0, 0.5),
    "fault_encoder_stuck": ParamSpec(False, "encoder holds its last reading"),
    "fault_encoder_nan": ParamSpec(False, "encoder reads NaN"),
    "fault_encoder_offset_rad": ParamSpec(0.0, "encoder reads this much more", -1.0, 1.0),
    "fault_encoder_slip_rad_s": ParamSpec(0.0, "encoder slips: its reading drifts at this "
                                          "rate (and keeps what it slipped)", -2.0, 2.0),
    "fault_torque_delivery": ParamSpec(1.0, "fraction of the applied torque the transmission "
                                       "delivers to the knee (it reports all of it)", 0.0, 1.0),
    "fault_torque_saturation_nm": ParamSpec(0.0, "extra pinion torque cap; 0 = off", 0.0, 200.0),
    "fault_current_offset_a": ParamSpec(0.0, "current sensor reads this much more", -100.0,
                                        100.0),
    "fault_seed": ParamSpec(0, "seed of the fault injection", 0, 2**31 - 1),
    "wearer": ParamSpec(False, "simulate a wearer walking at their own cadence, with sensors"),
    "cadence_schedule": ParamSpec("constant:1.0", "wearer's cadence factor over time, e.g. "
                                  "'step:1.0,1.25@8s' (sim/wearer.py: parse_cadence_schedule)"),
    "stride_cv": ParamSpec(0.0, "wearer's stride-to-stride cadence variability", 0.0, 0.2),
    "wearer_seed": ParamSpec(0, "seed of the wearer's variability and sensor noise", 0,
                             2**31 - 1),
    "sensor_noise": ParamSpec(True, "wearer's sensors with noise, quantisation and delay"),
    "autostart": ParamSpec(False, "configure and activate at start-up", read_only=True),
    "body_file": ParamSpec("", "body YAML; empty: config/body.yaml"),
    "gait_file": ParamSpec("", "gait YAML; empty: config/" + RUN_GAIT_FILE),
    "mechanism_file": ParamSpec("", "four-bar YAML; empty: config/mechanism_paper.yaml"),
    "device_file": ParamSpec("", "the orthosis's parts, worn by the simulated leg; empty: "
                             "config/device.yaml; 'none': the leg without it"),
}

#: Parameters the driver builds from at configure: refused while it is configured (they apply
#: at the next configure, after a cleanup). The others that are not read-only apply at once:
#: the patient's share, stiffness and damping at the next plant step, the faults at the next
#: step or encoder reading.
FIXED_WHEN_CONFIGURED = ("body_file", "gait_file", "mechanism_file", "wearer",
                         "cadence_schedule", "stride_cv", "wearer_seed", "sensor_noise",
                         "fault_seed")
#: the plant's attribute of each live patient parameter
_PATIENT = {"patient_share": "patient_share", "patient_kp_nm_per_rad": "patient_kp",
            "patient_kd_nm_s_per_rad": "patient_kd"}


class SimDriver(DriverCadence, DriverDesignTakeUp, DriverReports, LifecycleNode):
    def __init__(self, **kwargs) -> None:
        super().__init__("sim_driver", **kwargs)
        self.plant = None
        self.p = declare_all(self, SPECS, self._cross_check)
        add_connections_service(self)
        self.add_post_set_parameters_callback(self._apply)
        self.active = False
        self.takeup = None  # DesignTakeUp while configured
        if self.p["autostart"]:
            autostart(self)

    def _cross_check(self, name, value):
        """A parameter built from at configure is refused while configured, with the reason."""
        if name in FIXED_WHEN_CONFIGURED and getattr(self, "plant", None) is not None \
                and value != self.p.get(name):
            return (f"{name} is fixed while sim_driver is configured: the plant, wearer and "
                    "fault generator are built from it at configure; clean up, set it, "
                    "configure again")
        return None

    def _apply(self, params) -> None:
        """Store the new values; the patient's go into the plant at once (its next step)."""
        for prm in params:
            self.p[prm.name] = prm.value
            if prm.name in _PATIENT and self.plant is not None:
                setattr(self.plant, _PATIENT[prm.name], float(prm.value))

    # lifecycle -----------------------------------------------------------------------------
    def on_configure(self, state: State) -> TransitionCallbackReturn:
        p = self.p
        body = load_body(p["body_file"] or config_path("body.yaml"))
        gait = load_gait(p["gait_file"] or config_path(RUN_GAIT_FILE),
                         cycle_time_s=p["cycle_time_s"])
        mech = fb.load_mechanism(p["mechanism_file"] or config_path("mechanism_paper.yaml"))
        # the simulated leg wears the brace of the start-up design (a design taken up later
        # changes the transmission, not the brace the plant carries: its four-bar links weigh
        # grams, the braces, belt, motor and gearhead the rest of ~4.75 kg)
        body = dressed_body(body, load_device_option(
            p["device_file"] or config_path("device.yaml")), mech)
        self.body, self.gait, self.mechanism = body, gait, mech
        self.table = reference_table(body, gait, mech, p["rate_hz"])
        self.motor = MotorConfig(p["torque_constant_nm_per_a"], p["current_limit_a"],
                                 p["torque_limit_nm"])
        self.plant = KneePlant(body, gait, self.table, patient_share=p["patient_share"],
                               patient_kp_nm_per_rad=p["patient_kp_nm_per_rad"],
                               patient_kd_nm_s_per_rad=p["patient_kd_nm_s_per_rad"])
        folded = self.plant.knee_dynamics  # the driver's model of the knees reuses them
        self.wearer = None
        if p["wearer"]:
            try:
                schedule = parse_cadence_schedule(p["cadence_schedule"])
            except ValueError as exc:
                self.get_logger().error(f"cadence_schedule: {exc}")
                return TransitionCallbackReturn.FAILURE
            try:
                self.wearer = Wearer(
                    body, gait, schedule, stride_cv=p["stride_cv"],
                    rng=np.random.default_rng(p["wearer_seed"]),
                    sensors=SensorConfig() if p["sensor_noise"] else SensorConfig.ideal(),
                    plant_kwargs=dict(patient_share=p["patient_share"],
                                      patient_kp_nm_per_rad=p["patient_kp_nm_per_rad"],
                                      patient_kd_nm_s_per_rad=p["patient_kd_nm_s_per_rad"]))
            except ValueError as exc:  # a gait the wearer model cannot walk (rollover)
                self.get_logger().error(f"wearer: {exc}")
                return TransitionCallbackReturn.FAILURE
            self.plant = self.wearer.start_plant()
            self.wearer_clock = StampClock(0.1)
            self.contact_writer = Float64ArrayWriter(CONTACT_LABELS, "foot_contact")
            self.truth_writer = Float64ArrayWriter(TRUTH_LABELS, "wearer_truth")
            self.msg_imu = Imu()
            self.msg_imu.header.frame_id = "right_thigh"
            c = self.wearer.sensors
            self.msg_imu.orientation_covariance[4] = c.imu_angle_noise_rad ** 2
            self.msg_imu.angular_velocity_covariance[4] = c.imu_rate_noise_rad_s ** 2
            self.msg_imu.linear_acceleration_covariance[0] = -1.0  # not provided
        self.guard = DriverGuard(driver_guard_config(p), knee_model(  # the wearer's phase: estimated
            body, gait, self.table, folded, phase_sensitivity=self.wearer is not None))
        self.rng = np.random.default_rng(p["fault_seed"])
        self.winding_c = np.full(2, self.motor.ambient_c)
        self.stuck_q = None
        self.slip_rad = 0.0  # what a slipping encoder has slipped so far (rad)
        self.enc = None  # the encoder's last reading (q, qd)
        self.outbox = collections.deque()
        self.token = p["run_token"]
        self.js_writer = JointStateWriter(DRIVER_STATE_NAMES, frame_id=self.token)
        self.motor_writer = JointStateWriter(MOTOR_NAMES, ("effort",), frame_id=self.token)
        self.pending = None  # (phase time s, stamp, stamp ns, wall s) of a tick not yet stepped
        # built in a worker process from the table's knee columns (ros/takeup.py)
        self.takeup = self.start_takeup()  # checked against this guard's limits too
        # callbacks of this node never overlap, so this is between ticks too; it takes a
        # design up when no reference comes (one attribute read otherwise)
        self.subs_timer = self.create_timer(0.1, self._swap_design)
        self.cmd_stamp_ns = None  # stamp of the last command (that of the tick it answers)
        self.last_ref_ns = None  # stamp of the last reference accepted
        self.last_t_cycle = None
        self.last_step_s = None
        self.n_timer = 0
        self.last_diag = (None, 0.0)
        self.status_writer = Float64ArrayWriter(STATUS_LABELS, "driver_status")
        self.last_status = (0.0,) * len(STATUS_LABELS)
        self.pub_js = self.create_lifecycle_publisher(JointState, topics.JOINT_STATES, 10)
        self.pub_motor = self.create_lifecycle_publisher(JointState, topics.MOTOR_STATES, 10)
        self.pub_status = self.create_lifecycle_publisher(Float64MultiArray,
                                                          topics.DRIVER_STATUS, 10)
        self.pub_diag = self.create_lifecycle_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        self.msg_diag = DiagnosticArray(status=[DiagnosticStatus(
            name=topics.DRIVER_DIAGNOSTICS_NAME, hardware_id="orthosis")])
        self.wearer_pubs = []
        if self.wearer is not None:
            self.wearer_pubs = [
                self.create_lifecycle_publisher(Imu, topics.THIGH_IMU, 10),
                self.create_lifecycle_publisher(Float64MultiArray, topics.FOOT_CONTACT, 10),
                self.create_lifecycle_publisher(Float64MultiArray, topics.WEARER_TRUTH, 10)]
        self.subs = [
            # raw: the callbacks read the stamp, time and efforts from the CDR bytes
            # (orthosis_ros.ros.cdr_fields), not from a whole message object built per tick
            self.create_subscription(JointState, topics.KNEE_COMMAND, self._on_command_msg,
                                     10, raw=True),
            self.create_subscription(JointTrajectory, topics.GAIT_REFERENCE,
                                     self._on_reference_msg, 10, raw=True),
            self.create_subscription(DiagnosticStatus, topics.SAFETY_STATE, self._on_heartbeat,
                                     10),
            self.create_subscription(Bool, topics.GAIT_FINISHED, self._on_finished,
                                     latched_qos()),
            self.estimate_subscription(),  # the cadence the reference carries (the guard's)
            # transient local: a design published before this node started is still delivered
            self.create_subscription(
                String, DESIGN_TOPIC, self._on_design_yaml,
                design_qos()),
        ]
        # the full names in this node's namespace (a namespaced orthosis checks its own topics)
        self.writers = {self.resolve_topic_name(topics.KNEE_COMMAND): p["command_writer"],
                        self.resolve_topic_name(topics.MOTOR_COMMAND): p["command_writer"],
                        self.resolve_topic_name(topics.GAIT_REFERENCE): p["reference_writer"],
                        self.resolve_topic_name(topics.GAIT_ESTIMATE): p["reference_writer"],
                        self.resolve_topic_name(topics.SAFETY_STATE): p["monitor_writer"]}
        self.timer = None  # the driver's own clock, made at activation
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: State) -> TransitionCallbackReturn:
        self.active = True
        self.pending = self.cmd_stamp_ns = None
        # the driver's own clock: the watchdog, the writer check, the plant when no reference
        # steps it (made here, not reset after a cancel: the EventsExecutor was seen to leave
        # such a timer still)
        if self.timer is None:
            self.timer = self.create_timer(1.0 / self.p["rate_hz"], self._on_timer)
        return super().on_activate(state)

    def on_deactivate(self, state: State) -> TransitionCallbackReturn:
        self.active = False
        if self.timer is not None:
            self.destroy_timer(self.timer)
            self.timer = None
        return super().on_deactivate(state)

    def on_cleanup(self, state: State) -> TransitionCallbackReturn:
        for s in self.subs:
            self.destroy_subscription(s)
        if self.timer is not None:
            self.destroy_timer(self.timer)
            self.timer = None
        for pub in (self.pub_js, self.pub_motor, self.pub_status, self.pub_diag,
                    *self.wearer_pubs):
            self.destroy_lifecycle_publisher(pub)
        self.wearer_pubs, self.wearer = [], None
        self.subs, self.plant = [], None
        self.destroy_timer(self.subs_timer)
        self._stop_takeup()
        self.takeup = None
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: State) -> TransitionCallbackReturn:
        self.active = False
        self._stop_takeup()
        return TransitionCallbackReturn.SUCCESS

    # writer identity -----------------------------------------------------------------------
    def _token_ok(self, topic: str, token: str) -> bool:
        if token == self.token:
            return True
        self.guard.writer_fault(time.monotonic(), topic, f"a message without this run's "
                                f"token (frame_id {token[:16]!r})")
        return False

    def check_writers(self) -> None:
        """Each control topic: exactly one publisher, the expected node (graph, not DDS
        matches: a writer counts from its discovery, before it sends)."""
        now = time.monotonic()
        for topic, expected in self.writers.items():
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            names = [f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos]
            # a writer whose participant's node names are not discovered yet shows as
            # _NODE_NAME_UNKNOWN_: judged by the count alone until its name is known
            bad = [(n, i) for n, i in zip(names, infos)
                   if expected and i.node_name != "_NODE_NAME_UNKNOWN_"
                   and n.rsplit("/", 1)[-1] != expected]
            if len(infos) > 1 or bad:
                who = bad or list(zip(names, infos))
                detail = "; ".join(f"{n} gid {bytes(i.endpoint_gid[:16]).hex()}"
                                   for n, i in who) \
                    + f" ({len(infos)} writers, expected one: {expected or 'any'})"
                if "foreign_writer" not in self.guard.latched:
                    self.get_logger().error(f"foreign writer on {topic}: {detail}")
                self.guard.writer_fault(now, topic, detail)

    # callbacks -----------------------------------------------------------------------------
    def _on_command_msg(self, data: bytes) -> None:
        try:
            ok = self._token_ok(topics.KNEE_COMMAND, frame_id_of(data))
        except ValueError:
            ok = False
        # a second writer that copies the token and stamps: counted on every command (a
        # graph count, ~10 us), named by the full check
        if ok and self.count_publishers(topics.KNEE_COMMAND) > 1:
            self.check_writers()
            ok = False
        if ok:
            self._on_command(data)

    def _on_reference_msg(self, data: bytes) -> None:
        try:
            ok = self._token_ok(topics.GAIT_REFERENCE, frame_id_of(data))
        except ValueError:
            ok = False
        if ok:
            self._on_reference(data)

    def _on_command(self, data: bytes) -> None:
        """``knee/command``, serialized, from the expected writer."""
        try:
            f = joint_state_fields(data)
            _, _, effort = joint_state_arrays(f)
        except ValueError as exc:
            self.guard.trip(time.monotonic(), "invalid_command", False, str(exc))
            return
        s_ns = f.stamp_sec * 1_000_000_000 + f.stamp_nanosec
        if self.pending is not None and self.active and self.plant is not None \
                and s_ns > self.pending[2]:
            # the command of a later tick overtook its reference: the pending tick got none
            pending, self.pending = self.pending, None
            self._advance(*pending[:2])
        self.guard.command(time.monotonic(), effort)
        self.cmd_stamp_ns = s_ns
        if self.pending is not None and self.active and self.plant is not None \
                and s_ns == self.pending[2]:
            pending, self.pending = self.pending, None
            self._advance(*pending[:2])

    def _on_reference(self, data: bytes) -> None:
        """``gait/reference``, serialized, from the expected writer."""
        if not self.active or self.plant is None:
            return
        try:
            f = reference_fields(data)
        except ValueError as exc:
            self.get_logger().error(f"gait/reference refused: {exc}", throttle_duration_sec=1.0)
            return
        t_in = time.perf_counter()
        s_ns = f.stamp_sec * 1_000_000_000 + f.stamp_nanosec
        if self.last_ref_ns is not None and s_ns <= self.last_ref_ns:
            # not a new tick (a repeat or an older stamp): never a second plant step
            self.guard.trip(time.monotonic(), "invalid_reference", False,
                            f"stamp {s_ns} does not advance past {self.last_ref_ns}")
            return
        self.last_ref_ns = s_ns
        self.guard.reference(time.monotonic())
        self._swap_design()  # a tick boundary: take up a design built meanwhile
        if self.pending is not None:  # the previous tick got no command: step it now
            self._advance(*self.pending[:2])
            self.pending = None
        stamp = Time(sec=f.stamp_sec, nanosec=f.stamp_nanosec)
        if s_ns == self.cmd_stamp_ns:  # its command came first (another writer, another path)
            self._advance(f.t_cycle_s, stamp)
        else:
            self.pending = (f.t_cycle_s, stamp, s_ns, time.monotonic())
        self.takeup.cost.tick(t_in, time.perf_counter())  # the take-up's share of the ticks

    def _on_heartbeat(self, msg: DiagnosticStatus) -> None:
        now = time.monotonic()
        try:
            hb = parse_heartbeat(msg)
        except ValueError as exc:
            self.guard.trip(now, "heartbeat_invalid", False, str(exc))
            return
        if self._token_ok(topics.SAFETY_STATE, hb.token):
            self.guard.heartbeat(now, hb.seq, hb.level, hb.reasons, hb.reset_count)

    def _on_finished(self, msg: Bool) -> None:
        if self.plant is not None:
            if bool(msg.data) != self.guard.finished:
                self.get_logger().info("gait finished" if msg.data else "gait (re)started")
            self.guard.finish(time.monotonic(), bool(msg.data))

    def _on_timer(self) -> None:
        """The driver's own clock, once a period."""
        if not self.active or self.plant is None:
            return
        now = time.monotonic()
        period = 1.0 / self.p["rate_hz"]
        self.n_timer += 1
        if self.n_timer % max(1, int(round(0.02 * self.p["rate_hz"]))) == 0:
            self.check_writers()  # every 20 ms (a graph query is ~0.1 ms)
        self.guard.watchdog(now)
        if self.pending is not None and now - self.pending[3] > period:
            pending, self.pending = self.pending, None  # its command never came
            self._advance(*pending[:2])
        elif self.last_t_cycle is not None and now - self.last_step_s > 1.5 * period:
            # no reference steps the plant: the wearer's time goes on at the last tick
            stamp = self.get_clock().now().to_msg()
            self._advance(self.last_t_cycle, stamp)
        elif self.last_t_cycle is None:  # before the gait: the status (latch) all the same
            self.pub_status.publish(self.status_writer.write(self._status(None, np.zeros(2),
                                                                          np.zeros(2), now)))
        self._publish_diagnostics(now)

    def _advance(self, t_cycle: float, stamp) -> None:
        """One plant step at ``t_cycle`` under the guard's output."""
        p = self.p
        now = time.monotonic()
        dt = 1.0 / p["rate_hz"]
        self.last_t_cycle, self.last_step_s = t_cycle, now
        n = self.table.t_s.size
        # the residual's model row is the reference's tick, the phase the driver knows (a real
        # one has no other); the four-bar works at the wearer's knee, at their true phase
        k_ref = k = int(round(t_cycle * p["rate_hz"])) % n
        if self.wearer is not None:
            k = int(round(float(self.wearer.phase(self.wearer.t_s)) % 1.0 * n)) % n
        ratio = self.table.dknee_dpinion[k]
        q, qd = self.enc if self.enc is not None else self._encoder()
        out = self.guard.step(now, q, qd, ratio, bool(self.table.double_support[k]),
                              self.table.qd[k, KNEE_INDEX], k_ref, self.time_scale(now),
                              self.time_scale_uncertainty(now),
                              self.phase_uncertainty_ticks(now, n))
        device = np.array(out.knee_torque_nm)
        pinion = np.array(out.pinion_torque_nm)
        if p["fault_torque_saturation_nm"] > 0:  # a weak drive: less, never more
            pinion = np.clip(pinion, -p["fault_torque_saturation_nm"],
                             p["fault_torque_saturation_nm"])
            device = np.where(out.knee_cap_nm > np.zeros(2), pinion / ratio, 0.0)
        delivered = device * p["fault_torque_delivery"]  # it reports all of ``device``
        if self.wearer is not None:
            dt_step = self._step_wearer(stamp, dt, delivered)
        else:
            self.plant.step_tick(k, dt, delivered)
            dt_step = dt
        current = pinion / self.motor.torque_constant_nm_per_a + p["fault_current_offset_a"]
        loss = self.motor.copper_loss_k_w_per_nm2 * pinion**2
        self.winding_c += dt * (loss - (self.winding_c - self.motor.ambient_c)
                                / self.motor.thermal_resistance_k_per_w) \
            / self.motor.thermal_capacitance_j_per_k
        self.guard.measured(now, current, self.winding_c)
        q, qd = self.enc = self._encoder()  # what the drive reads for the next period
        self.guard.observe(now, qd, dt_step)  # the motion against the torque applied
        patient = self.plant.applied_torque_nm - delivered
        # CDR bytes laid out once for these names (cdr_fields.JointStateWriter), no message
        # object per tick; held back fault_latency_s when that fault is injected. The motor
        # states go first, so the monitor (woken by the joint states) has this tick's current
        self.outbox.append((now, self.motor_writer.write(
            stamp.sec, stamp.nanosec, effort=(current[0], current[1])), self.js_writer.write(
            stamp.sec, stamp.nanosec, (q[0], q[1]), (qd[0], qd[1]), (device[0], device[1]))))
        self.last_status = self._status(out, device, patient, now, pinion, current)
        self.pub_status.publish(self.status_writer.write(self.last_status))
        while self.outbox and now - self.outbox[0][0] >= p["fault_latency_s"]:
            _, motor, js = self.outbox.popleft()
            if p["fault_drop_rate"] > 0 and self.rng.random() < p["fault_drop_rate"]:
                continue
            self.pub_motor.publish(motor)
            self.pub_js.publish(js)

    def _step_wearer(self, stamp, dt: float, device) -> float:
        """Advance the wearer to ``stamp`` (the wearer's time: since the first reference's
        stamp, a gap over 0.1 s counted as 0.1 s; a tick stamped before the wearer's present is
        read at its stamp's time, :class:`orthosis_ros.sim.wearer.StampClock`) and publish their
        sensors at it if it is the latest stamp (README, "phase_unconfident under load").
        Returns the time the wearer advanced (s)."""
        w = self.wearer
        s_ns = stamp.sec * 1_000_000_000 + stamp.nanosec
        dt_step = self.wearer_clock.advance(s_ns)
        if dt_step > 0:
            w.step(dt_step, device)
        if not self.wearer_clock.advanced:  # a late or repeated tick: no sensor sample
            return dt_step
        t = w.t_s
        ang, rate = w.sense_thigh(t)
        contacts = w.sense_contacts(t)[0]
        stamp_s = s_ns * 1e-9
        imu = self.msg_imu
        imu.header.stamp = stamp
        half = -0.5 * float(ang)  # flexion: a rotation about -y
        imu.orientation.x, imu.orientation.z = 0.0, 0.0
        imu.orientation.y, imu.orientation.w = float(np.sin(half)), float(np.cos(half))
        imu.angular_velocity.y = -float(rate)
        pub_imu, pub_contact, pub_truth = self.wearer_pubs
        pub_contact.publish(self.contact_writer.write((stamp_s, *map(float, contacts))))
        pub_imu.publish(imu)
        pub_truth.publish(self.truth_writer.write((
            float(stamp.sec), float(stamp.nanosec), *map(float, (t, *w.truth(t))))))
        return dt_step


def main(args=None) -> None:
    if exit_for_help("sim_driver", __doc__, SPECS, args):
        return
    run_node(SimDriver, args, "sim_driver", SPECS)


if __name__ == "__main__":
    main()
