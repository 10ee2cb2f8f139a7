"""The node that collects what ``orthosis bringup``'s summary needs: a plain rclpy node in
bringup's own process (no executable of its own), a thin shell over the ROS-free
:class:`orthosis_ros.control.run_summary.RunSummary`. Commands, joint states, dynamics
outputs, DBM, safety and driver states go into the summary; the gait estimates and the
wearer's truth into :class:`orthosis_ros.control.run_summary.PhaseErrorStats`, each message
as it comes: nothing is kept per message, so this process stays flat however long the run
(issue 15 item 11); with a rerun stream, it forwards them to it.

rclpy and the message types are imported when the node is made (bringup imports this module
only once the params file has been checked).
"""

from __future__ import annotations

import time

from ..control.run_summary import PhaseErrorStats, RunSummary
from ..ros import topics

__all__ = ["SummaryRecorder"]


class SummaryRecorder:
    """Collects the topics the summary needs (a plain rclpy node) into a :class:`RunSummary`.

    ``capacity``: compute-time samples kept for the percentiles (the run's expected ticks).
    """

    def __init__(self, live=None, capacity: int = 1 << 16):
        from geometry_msgs.msg import PointStamped
        from rclpy.node import Node
        from sensor_msgs.msg import JointState
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from std_msgs.msg import Float64, Float64MultiArray
        from trajectory_msgs.msg import JointTrajectory

        from ..ros.cdr_fields import float64_array_values, float64_value, joint_state_fields
        from ..ros.heartbeat import state_text
        from ..ros.msg_conv import joint_state_arrays
        self.node = Node("bringup_recorder")
        self.stats = RunSummary(capacity)
        self.last_reference = time.monotonic()
        stats = self.stats
        #: gait/estimate against wearer/truth, paired by stamp as they come
        self.phase = PhaseErrorStats()
        phase = self.phase

        def ns(stamp):
            return stamp.sec * 1_000_000_000 + stamp.nanosec

        # raw (serialized) subscriptions for what comes every tick: the fields are read from
        # the CDR bytes (ros/cdr_fields.py), no message object is built per tick, in the
        # control thread itself in --mode single, beside real-time work in the others. A
        # message that does not decode (or has no knees) is not counted: judging it is the
        # monitor's and the driver's, and an exception here would end the run
        def on_cmd(data):
            try:
                f = joint_state_fields(data)
                q, qd, tau = joint_state_arrays(f)
            except ValueError:
                return
            stamp_ns = f.stamp_sec * 1_000_000_000 + f.stamp_nanosec
            stats.command(stamp_ns, q)
            if live is not None:  # device torque; power on the reference knee rate
                live.output(stamp_ns, tau, tau * qd)

        def on_js(data):
            try:
                f = joint_state_fields(data)
                q = joint_state_arrays(f)[0]
            except ValueError:
                return
            stamp_ns = f.stamp_sec * 1_000_000_000 + f.stamp_nanosec
            stats.joint_state(stamp_ns, q)
            if live is not None:
                self.last_stamp_ns = stamp_ns
                live.joint_state(self.last_stamp_ns, q)

        def on_output(data):
            try:
                row = float64_array_values(data)
            except ValueError:
                return
            if len(row) >= 12:  # the dynamics node's OUTPUT_LABELS
                stats.output(row)

        def on_dbm(data):
            try:
                stats.dbm(float64_value(data))
            except ValueError:
                pass

        def on_estimate(data):  # (time, phase, cadence, confidence, t_cycle, sec, nanosec)
            try:
                v = float64_array_values(data)
                if len(v) >= 7:
                    phase.estimate(int(v[5]) * 1_000_000_000 + int(v[6]), v[1], v[3], v[2])
            except (ValueError, OverflowError):  # not decodable, a non-finite stamp
                pass

        def on_truth(data):  # (sec, nanosec, t, phase, cadence, phase accel)
            try:
                v = float64_array_values(data)
                if len(v) >= 5:
                    phase.truth(int(v[0]) * 1_000_000_000 + int(v[1]), v[2], v[3], v[4])
            except (ValueError, OverflowError):
                pass

        def on_ref(_data):  # raw: counted, never converted
            stats.n_reference += 1
            self.last_reference = time.monotonic()

        self.last_state_text = None

        def on_state(m):
            text = state_text(m)
            self.last_state_text = text
            if stats.state(text) and live is not None and self.last_stamp_ns is not None:
                live.safety(self.last_stamp_ns, text)

        self.driver_events: list[str] = []
        self.foreign_writer: str | None = None  # the driver's detail, once it latched one

        def on_diag(m):  # the driver's own status: its mode and latch (issue 15)
            for st in m.status:
                if st.name != topics.DRIVER_DIAGNOSTICS_NAME:
                    continue
                kv = {v.key: v.value for v in st.values}
                text = f"{st.message}:{kv.get('latched', '')}"
                if self.foreign_writer is None and "foreign_writer" in kv.get("latched", ""):
                    self.foreign_writer = kv.get("foreign_writer") or "(no detail)"
                if not self.driver_events or self.driver_events[-1] != text:
                    if len(self.driver_events) < RunSummary.MAX_STATES:  # bounded
                        self.driver_events.append(text)

        self.last_stamp_ns = None
        n = self.node
        if live is not None:
            n.create_subscription(PointStamped, topics.ZMP,
                                  lambda m: live.zmp(ns(m.header.stamp), m.point.x), 100)
        self.subscriptions = [
            n.create_subscription(JointState, topics.KNEE_COMMAND, on_cmd, 100, raw=True),
            n.create_subscription(JointState, topics.JOINT_STATES, on_js, 100, raw=True),
            n.create_subscription(JointTrajectory, topics.GAIT_REFERENCE, on_ref, 100,
                                  raw=True),
            n.create_subscription(Float64MultiArray, topics.DYNAMICS_OUTPUT, on_output, 100,
                                  raw=True),
            n.create_subscription(Float64, topics.DBM, on_dbm, 100, raw=True),
            n.create_subscription(DiagnosticStatus, topics.SAFETY_STATE, on_state, 100),
            n.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag, 100),
        ]
        # only in the estimator / wearer modes: not waited for before the gait starts
        self.optional_subscriptions = [
            n.create_subscription(Float64MultiArray, topics.GAIT_ESTIMATE, on_estimate, 100,
                                  raw=True),
            n.create_subscription(Float64MultiArray, topics.WEARER_TRUTH, on_truth, 100,
                                  raw=True),
        ]

    @property
    def cadence_change_t_s(self) -> float | None:
        """The wearer's time (s) of the schedule's first change of cadence, if any (set
        before the gait starts)."""
        return self.phase.cadence_change_t_s

    @cadence_change_t_s.setter
    def cadence_change_t_s(self, value: float | None) -> None:
        self.phase.cadence_change_t_s = value

    @property
    def n_reference(self) -> int:
        return self.stats.n_reference

    def summary(self, expected_ticks: int) -> dict:
        out = self.stats.summary(expected_ticks)
        out.update(self.phase_errors())
        out["driver_states"] = list(self.driver_events)
        return out

    def phase_errors(self) -> dict:
        """The phase figures (:func:`orthosis_ros.control.run_summary.phase_errors`' keys) of
        what came so far, with the schedule's change of cadence at
        :attr:`cadence_change_t_s`."""
        return self.phase.result()
