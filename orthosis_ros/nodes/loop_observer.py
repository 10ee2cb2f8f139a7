"""The control loop's observer process: publishes the loop's per-tick topics from its shared
observation ring (issue 13, item 2), so no publishing shares the loop's interpreter lock.

Started by the control-loop node (``observer: process``, the default) at configure, stopped at
cleanup; not a node to start by hand. Usage (the node writes the file)::

    python -m orthosis_ros.nodes.loop_observer CONFIG.npz --ros-args -r __ns:=/ns -r __node:=NAME

Every ``publish_period_s`` it takes the rows the loop wrote since the last pass
(:class:`orthosis_ros.control.shared_ring.SharedObservationRing`) and sends them with the
same :class:`orthosis_ros.nodes.loop_observation.TickPublisher` the node's own timer uses
(``observer: thread``): ``gait/reference``, ``gait/phase``, ``knee/command``,
``motor/command``, ``dynamics/output``, ``joint_states``, ``motor_states``,
``driver/status``, ``zmp``, ``dynamic_balance_margin``. The safety state, the diagnostics and
``gait/finished`` stay the node's. Each pass writes the subscriber count of each topic back
into the ring's header (the node's ``~/connections`` reports them).

It is outside the safety path: it reads, never writes, what the loop uses, and runs time-shared
(a real-time priority inherited from the node is dropped at start). If it dies the loop goes on
and the node's diagnostics say so. It exits 0 when the node has closed the ring and every row
is sent, on SIGINT/SIGTERM (after sending what is there), or when the node's process is gone
(it then removes the ring's directory, which the node could not).
"""

from __future__ import annotations

import os
import shutil
import sys
import time

import numpy as np

__all__ = ["write_config", "read_config", "main"]


def write_config(path: str, ring_path: str, token: str, depth: int, period_s: float,
                 ref_cdr: list[bytes], parent_pid: int) -> None:
    """The observer's start-up file (npz): its ring, the run token, the publishers' depth,
    the publish period, every tick's ``gait/reference`` bytes and the node's pid."""
    lengths = np.array([len(b) for b in ref_cdr], dtype=np.int64)
    blob = np.frombuffer(b"".join(ref_cdr), dtype=np.uint8)
    np.savez(path, ring_path=np.array(ring_path), token=np.array(token),
             depth=np.array(int(depth)), period_s=np.array(float(period_s)),
             ref_len=lengths, ref_blob=blob, parent_pid=np.array(int(parent_pid)))


def read_config(path: str) -> dict:
    with np.load(path, allow_pickle=False) as z:
        lengths = z["ref_len"].tolist()
        blob = z["ref_blob"].tobytes()
        ends = np.cumsum(lengths).tolist()
        refs = [blob[e - n:e] for n, e in zip(lengths, ends)]
        return {"ring_path": str(z["ring_path"]), "token": str(z["token"]),
                "depth": int(z["depth"]), "period_s": float(z["period_s"]), "ref_cdr": refs,
                "parent_pid": int(z["parent_pid"])}


class EventReader:
    """The node's safety events from a non-blocking pipe, decoded in order: a line per send,
    the node's monotonic clock (ns) at the send, a space, a JSON list of events
    (:func:`orthosis_ros.nodes.loop_observation.encode_event`)."""

    def __init__(self, fd: int, decode, heartbeat) -> None:
        import collections
        self.fd, self.decode, self.heartbeat = fd, decode, heartbeat
        self.since_ns = 0  # lines sent before this (monotonic ns) are counted, not sent
        os.set_blocking(fd, False)
        self.buf = b""
        self.queue = collections.deque()
        self.ended = False

    def read(self):
        """The queue of events read so far (oldest first; the caller pops what it sends)."""
        import json
        while not self.ended:
            try:
                chunk = os.read(self.fd, 1 << 16)
            except BlockingIOError:
                break
            if not chunk:  # end of file: the node closed it or has gone
                self.ended = True
                break
            self.buf += chunk
        if b"\n" in self.buf:
            *lines, self.buf = self.buf.split(b"\n")
            for line in lines:
                sent_ns, _, body = line.partition(b" ")
                evs = json.loads(body)
                if int(sent_ns) < self.since_ns:  # from before this process was up
                    self.heartbeat.seq += len(evs)  # the sequence counts each evaluation
                    continue
                self.queue.extend(self.decode(v) for v in evs)
        return self.queue


def _time_shared() -> None:
    """Every thread of this process back to SCHED_OTHER (a lower priority is always allowed)."""
    try:
        for tid in (int(x) for x in os.listdir("/proc/self/task")):
            try:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            except (ProcessLookupError, PermissionError, OSError):
                pass
    except OSError:
        pass


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv if argv is None else argv)
    if len(argv) < 2 or argv[1].startswith("-"):
        print("loop_observer: error: started by the control_loop node (observer: process), "
              "with its start-up file as the first argument", file=sys.stderr)
        return 2
    cfg_path = argv[1]
    try:
        cfg = read_config(cfg_path)
    except (OSError, ValueError, KeyError) as exc:
        print(f"loop_observer: error: {cfg_path}: {exc}", file=sys.stderr)
        return 2
    _time_shared()
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from ..control.loop import INT_COLS
    from ..control.shared_ring import SharedObservationRing
    from ..ros.spin import install_stop_handlers
    from .loop_observation import TickPublisher, decode_event

    stop = install_stop_handlers()
    ring = SharedObservationRing(cfg["ring_path"], int_cols=INT_COLS)
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("control_loop_observer", start_parameter_services=False)
    ticks = TickPublisher(node, cfg["token"], cfg["depth"], cfg["ref_cdr"])
    _time_shared()  # the DDS threads rclpy has started since
    period, parent = cfg["period_s"], cfg["parent_pid"]
    events = EventReader(sys.stdin.fileno(), decode_event, ticks.heartbeat)
    orphaned, stop_by = False, None
    # what the loop produced before this process was up is not sent late: a heartbeat must
    # say the state now, and the node's own publisher would have sent those rows to nobody
    # (bringup starts the gait once every topic is matched); the heartbeat's sequence still
    # counts each evaluation
    ring.skip_backlog()
    events.since_ns = time.monotonic_ns()
    t_next = time.monotonic()
    try:
        while True:
            t_next += period
            wait = t_next - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            else:
                t_next = time.monotonic()  # behind: no burst of passes to catch up
            counts = ticks.counts()
            ring.set_counts(counts)
            live = ticks.live_safety(counts)
            pending = events.read()

            def after_row(k):
                while pending and pending[0].k <= k:
                    ticks.publish_event(pending.popleft(), *live)
            while pending and pending[0].k < 0:  # before the first tick
                ticks.publish_event(pending.popleft(), *live)
            rows = ring.take()
            ticks.publish(rows, after_row, counts=counts)
            # the events of ticks already sent (an idle heartbeat: the last tick's)
            while pending and pending[0].k < ring.tail:
                ticks.publish_event(pending.popleft(), *live)
            ring.reader_alive(os.getpid(), time.monotonic_ns())
            done = ring.closed and ring.tail >= ring.head and events.ended
            if stop.is_set() and stop_by is None:
                # stopped with the node (bringup signals the process group): what the node
                # still sends as it stops comes within a moment
                stop_by = time.monotonic() + 2.0
            if done or (stop_by is not None and time.monotonic() > stop_by):
                while pending:  # nothing more comes: the rest in order
                    ticks.publish_event(pending.popleft(), *live)
                break
            if os.getppid() != parent:  # the node's process is gone (killed)
                orphaned = True
                break
    finally:
        ticks.destroy()
        node.destroy_node()
        rclpy.try_shutdown()
        if orphaned:
            shutil.rmtree(os.path.dirname(cfg["ring_path"]), ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
