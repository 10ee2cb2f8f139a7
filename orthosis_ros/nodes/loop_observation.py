"""The control loop node's observation side (:class:`LoopObservation`, a part of
:class:`orthosis_ros.nodes.control_loop.ControlLoopNode`): what the publisher thread sends
from the loop's ring, off the loop's critical path (gait reference and phase, commands,
readings, the heartbeat, diagnostics, the loop's own timing status), and the byte writers it
uses. A topic nobody subscribes to is neither serialised nor published.
"""

from __future__ import annotations

import math
import struct
import time

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped

from ..control.driver_guard import GuardMode
from ..control.gait_clock import GaitClock
from ..core.kinematics import JOINTS
from ..ros.cdr import serialize_cdr
from ..ros.msg_conv import reference_msg
from . import safety_monitor

__all__ = ["LoopObservation", "PointXWriter", "Float64Writer", "reference_cdr",
           "stamp_reference"]


class LoopObservation:
    """The publishing methods of the control loop node (a mixin: they read the node's ring,
    publishers and parts, set up by ``ControlLoopNode._make_interface``)."""

    def publish(self) -> None:
        """Publish the rows the loop has written since the last call (the executor's timer;
        never in the loop's thread)."""
        if self.loop is None:
            return
        self._swap_design()  # one attribute read unless a design has been built
        self._check_finished()
        ring = self.ring
        events = self.loop.events
        p_state, p_diag = self.pubs[10:12]
        # a topic nobody subscribes to is neither serialised nor published (matched
        # subscriptions counted once per call: a subscriber that matches now gets the rows
        # from the next call on, as if it had matched a publish period later)
        sinks = self._sinks()
        live_state, live_diag = sinks[-2:]
        while events and events[0].k < 0:  # the heartbeat before the first tick
            self._publish_event(events.popleft(), p_state, p_diag, live_state, live_diag)
        ((r_ref, ref_w), (r_phase, phase_w), (r_cmd, cmd_w), (r_motor, motor_w),
         (r_out, out_w), (r_js, js_w), (r_ms, ms_w), (r_status, status_w), (r_zmp, zmp_w),
         (r_dbm, dbm_w)) = sinks[:10]
        # at most four publish periods' rows per call, so services are answered in between
        # while the publisher catches up (behind by half the ring, the ring decimates)
        for r in ring.take(self.rows_per_publish):
            if r[68] > 0:  # after the gait: no phase or command, the driver's and monitor's
                self._publish_readings(r, sinks)
                k = r[0]
                while events and events[0].k <= k:
                    self._publish_event(events.popleft(), p_state, p_diag, live_state,
                                        live_diag)
                continue
            stamp = r[54]
            sec, nsec = divmod(stamp, 1_000_000_000)
            r_ref(ref_w(int(r[1]), stamp))
            r_phase(phase_w(r[2:8]))
            r_cmd(cmd_w(sec, nsec, (r[8], r[9]), (r[10], r[11]), (r[25], r[26])))
            r_motor(motor_w(sec, nsec, None, (r[18], r[19]), (r[27], r[28])))
            r_out(out_w((r[3], r[12], r[13], r[25], r[26], r[27], r[28], r[20], r[21], r[22],
                         r[23], r[29], r[30])))
            r_status(status_w(r[31:39] + r[56:68]))
            if r[39] > 0:
                ms, mn = divmod(r[55], 1_000_000_000)
                # the motors' currents before the tick's joint states, as the driver node sends
                r_ms(ms_w(ms, mn, effort=(r[46], r[47])))
                r_js(js_w(ms, mn, (r[40], r[41]), (r[42], r[43]), (r[44], r[45])))
                if r[48] > 0 and not math.isnan(r[50]):
                    r_zmp(zmp_w(ms, mn, r[49]))
                    r_dbm(dbm_w(r[50]))
            k = r[0]
            while events and events[0].k <= k:
                self._publish_event(events.popleft(), p_state, p_diag, live_state, live_diag)
        while events and not self.active:  # the loop has stopped: send what is left
            self._publish_event(events.popleft(), p_state, p_diag, live_state, live_diag)
        now = time.monotonic()
        if now - self.last_hb_pub >= self.p["safety_monitor"]["heartbeat_period_s"]:
            # no evaluation sent one (before the gait, paused, stopped): the heartbeat of the
            # last state, as the monitor's timer sends it
            loop = self.loop
            with self.lock:
                hb = (int(loop.hb_level), loop.hb_reasons, bool(loop.safety.latched),
                      loop.reset_count)
            p_state.publish(self.heartbeat.write_cdr(*hb))
            self.last_hb_pub = now
        self._publish_driver_diag(p_diag, now)
        if now - self.last_loop_diag >= max(self.p["safety_monitor"]["diagnostics_period_s"],
                                            0.1):
            self.last_loop_diag = now
            self._publish_loop_diag(p_diag)

    def _sinks(self) -> tuple:
        """This call's (publish_raw, writer) of each per-tick topic, in :attr:`pubs` order, a
        no-op pair for a topic with no subscription matched; then whether ``safety/state``
        and ``/diagnostics`` have one."""
        ref_cdr = self.ref_cdr
        # the C publishers' publish_raw, bound once (Publisher.publish checks the type and
        # takes the handle's guard on every call; the publishers live until on_cleanup, which
        # runs in this executor's thread)
        writers = (lambda kc, stamp: stamp_reference(ref_cdr[kc], stamp),
                   self.phase_writer.write, self.cmd_writer.write, self.motor_writer.write,
                   self.out_writer.write, self.js_writer.write, self.motor_writer_states.write,
                   self.status_writer.write, self.zmp_writer.write, self.dbm_writer.write)
        live = [p.get_subscription_count() > 0 for p in self.pubs]
        return tuple((raw, w) if on else (_skip, _skip)
                     for raw, w, on in zip(self.raw_pubs, writers, live)) + tuple(live[10:])

    def _publish_readings(self, r, sinks) -> None:
        """A row after the gait: ``driver/status``, ``joint_states`` and the ZMP/DBM of the
        reading (the driver node's own timer and the monitor go on in the node graph)."""
        ((r_js, js_w), (r_ms, ms_w), (r_status, status_w), (r_zmp, zmp_w),
         (r_dbm, dbm_w)) = sinks[5:10]
        r_status(status_w(r[31:39] + r[56:68]))
        if r[39] > 0:
            ms, mn = divmod(r[55], 1_000_000_000)
            r_ms(ms_w(ms, mn, effort=(r[46], r[47])))
            r_js(js_w(ms, mn, (r[40], r[41]), (r[42], r[43]), (r[44], r[45])))
            if r[48] > 0 and not math.isnan(r[50]):
                r_zmp(zmp_w(ms, mn, r[49]))
                r_dbm(dbm_w(r[50]))

    def _publish_event(self, ev, p_state, p_diag, live_state: bool = True,
                       live_diag: bool = True) -> None:
        """``safety/state`` (and ``/diagnostics`` when due) of a loop evaluation; with no
        subscriber on one, its sequence still counts (``live_state`` False) or nothing is
        filled (``live_diag`` False)."""
        if not live_state:
            self.heartbeat.seq += 1  # the evaluation happened: the sequence counts it
        else:
            # safety/state: the monitor's heartbeat (seq, level, reasons, latch, resets, token)
            p_state.publish(self.heartbeat.write_cdr(ev.hb_level, ev.hb_reasons, ev.latched,
                                                     ev.reset_count))
        self.last_hb_pub = time.monotonic()
        if ev.diagnostics and live_diag:
            d = self.msg_diag
            d.header.stamp = self.get_clock().now().to_msg()
            st = d.status[0]
            st.level = safety_monitor._DIAG_LEVEL[ev.level]
            st.message = ev.level.name
            kv = st.values
            kv[0].value = ",".join(ev.reasons)
            kv[1].value = "" if math.isnan(ev.dbm_m) else f"{ev.dbm_m:.6f}"
            kv[2].value = ",".join(ev.stale)
            kv[3].value = "" if math.isnan(ev.stale_age_s) else f"{ev.stale_age_s:.6f}"
            kv[4].value = "" if ev.stamp_ns < 0 else \
                "{}.{:09d}".format(*divmod(ev.stamp_ns, 1_000_000_000))
            p_diag.publish(d)

    def _publish_driver_diag(self, p_diag, now: float) -> None:
        """The guard's mode, latch and what it saw, as the driver node sends them: on change,
        and once a second."""
        g = self.loop.drive.guard
        with self.lock:
            key = (g.mode, g.reasons(), g.reset_message)
            detail = sorted(g.detail.items())
            latched = bool(g.latched)
            residual = g.residual_summary()
        if key == self.last_driver_diag[0] and now - self.last_driver_diag[1] < 1.0:
            return
        self.last_driver_diag = (key, now)
        d = self.msg_driver_diag
        st = d.status[0]
        mode, reasons, reset_message = key
        st.level = (DiagnosticStatus.OK if mode == GuardMode.ASSIST and not latched
                    else DiagnosticStatus.ERROR if latched else DiagnosticStatus.WARN)
        st.message = mode.name
        st.values = [KeyValue(key="latched", value=",".join(reasons)),
                     KeyValue(key="reset", value=reset_message),
                     KeyValue(key="residual_nm", value=residual)] + [
            KeyValue(key=r, value=v) for r, v in detail]
        d.header.stamp = self.get_clock().now().to_msg()
        p_diag.publish(d)

    def _publish_loop_diag(self, p_diag) -> None:
        s = self.stats()
        d = self.msg_loop_diag
        d.header.stamp = self.get_clock().now().to_msg()
        st = d.status[0]
        bad = s["overrun_faults"] > 0
        st.level = DiagnosticStatus.WARN if bad else DiagnosticStatus.OK
        st.message = "overrun faults" if bad else "OK"
        st.values = [KeyValue(key=k, value=str(v)) for k, v in s.items()
                     if k != "safety_events"]
        p_diag.publish(d)


def _skip(*_args, **_kwargs) -> None:
    """The writer and publisher of a topic nobody subscribes to."""


def reference_cdr(clock: GaitClock, token: str) -> list[bytes]:
    """``gait/reference`` of every tick of one cycle, serialized (exact CDR), stamp zero, the
    run token as ``header.frame_id`` (as the gait-phase node's)."""
    g = clock.reference
    out = []
    for k in range(clock.n_per_cycle):
        m = reference_msg(JOINTS, float(clock.t_grid_s[k]), g.q[k], g.qd[k], g.qdd[k])
        m.header.frame_id = token
        out.append(serialize_cdr(m))
    return out


_STAMP = struct.Struct("<iI")  # header.stamp right after the 4-byte CDR encapsulation


class PointXWriter:
    """``geometry_msgs/PointStamped`` bytes (exact CDR) with a stamp and ``point.x`` (y, z
    zero), the ZMP as the monitor sends it: a template laid out once by
    :func:`serialize_cdr`, the stamp and x packed into a copy."""

    def __init__(self, frame_id: str) -> None:
        m = PointStamped()
        m.header.frame_id = frame_id
        self._template = serialize_cdr(m)
        self._x_offset = len(self._template) - 24  # x, y, z: the last three doubles
        self._x = struct.Struct("<d")

    def write(self, sec: int, nanosec: int, x_m: float) -> bytes:
        buf = bytearray(self._template)
        _STAMP.pack_into(buf, 4, sec, nanosec)
        self._x.pack_into(buf, self._x_offset, x_m)
        return bytes(buf)


class Float64Writer:
    """``std_msgs/Float64`` bytes (exact CDR): the encapsulation and one double."""

    _HEAD = b"\x00\x01\x00\x00"
    _D = struct.Struct("<d")

    def write(self, value: float) -> bytes:
        return self._HEAD + self._D.pack(value)


def stamp_reference(cdr: bytes, stamp_ns: int) -> bytes:
    """``cdr`` (from :func:`reference_cdr`) with its header stamp set to ``stamp_ns``."""
    buf = bytearray(cdr)
    _STAMP.pack_into(buf, 4, *divmod(stamp_ns, 1_000_000_000))
    return bytes(buf)


#: the loop thread's name in the OS (``/proc/<pid>/task/<tid>/comm``)
