"""The control-loop node's side of its observer process (:class:`ObserverLink`, a part of
:class:`orthosis_ros.nodes.control_loop.ControlLoopNode`): starting it on the shared ring at
configure, the safety events sent to it in order over its standard input, its publishers'
subscriber counts for ``~/connections``, its state for the diagnostics, and stopping it.
The observer itself is :mod:`orthosis_ros.nodes.loop_observer`.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

from ..control.loop import INT_COLS, ROW_FIELDS
from ..control.shared_ring import SharedObservationRing
from .loop_observation import TICK_TOPICS, encode_event
from .loop_observer import write_config

__all__ = ["ObserverLink", "MAX_PENDING_EVENTS", "OBSERVER_START_TIMEOUT_S"]

#: events waiting for the observer process at most (a dead or stuck one: the oldest dropped)
MAX_PENDING_EVENTS = 8192
#: how long configure waits for the observer process to be up (s): its start-up, importing
#: rclpy, takes 1-3 s here, longer on a loaded machine
OBSERVER_START_TIMEOUT_S = 30.0


class ObserverLink:
    """The observer-process methods of the control loop node (a mixin: they use the node's
    ring, parameters and ``observer`` attributes, set up in its configure)."""

    def _shared_ring(self, ticks: int) -> SharedObservationRing:
        """The ring the observer process maps, in a private directory (tmpfs if any)."""
        base = "/dev/shm" if os.path.isdir("/dev/shm") else None
        self.observer_dir = tempfile.mkdtemp(prefix="orthosis_loop_", dir=base)
        return SharedObservationRing(os.path.join(self.observer_dir, "ring"), ticks,
                                     len(ROW_FIELDS), INT_COLS, create=True)

    def _start_observer(self, token: str, depth: int) -> None:
        """Start the observer process on the ring (same namespace, ``<name>_observer``, the
        topic remaps this process was given), time-shared whatever this process runs at."""
        cfg = os.path.join(self.observer_dir, "observer.npz")
        write_config(cfg, self.ring.path, token, depth, self.p["loop"]["publish_period_s"],
                     self.ref_cdr, os.getpid())
        ros_args = ["--ros-args", "-r", f"__ns:={self.get_namespace()}",
                    "-r", f"__node:={self.get_name()}_observer", *_topic_remaps(sys.argv)]
        env = dict(os.environ)
        env.pop("ORTHOSIS_RT_PRIORITY", None)  # observation is not on the control path
        # its standard input carries the safety events (LoopObservation._send_events)
        self.observer = subprocess.Popen(
            [sys.executable, "-m", "orthosis_ros.nodes.loop_observer", cfg, *ros_args],
            env=env, stdin=subprocess.PIPE)
        os.set_blocking(self.observer.stdin.fileno(), False)
        self.observer_note = ""
        # configured once it is up: a row the loop writes from then on is published (as the
        # node's own publisher would); its start-up (importing rclpy) takes a second or two
        end = time.monotonic() + OBSERVER_START_TIMEOUT_S
        while self.ring.reader_beat_ns == 0:
            if self.observer.poll() is not None:
                raise RuntimeError(f"the loop's observer process exited with status "
                                   f"{self.observer.returncode} at its start")
            if time.monotonic() > end:
                raise RuntimeError(f"the loop's observer process did not start in "
                                   f"{OBSERVER_START_TIMEOUT_S:g} s")
            time.sleep(0.01)

    def _observer_counts(self) -> dict:
        """The observer's publishers' matched subscriptions (``~/connections``)."""
        ring = self.ring
        if self.observer is None or not isinstance(ring, SharedObservationRing):
            return {}
        counts = ring.counts(len(TICK_TOPICS))
        return {"pub": {self.resolve_topic_name(name): n
                        for (_, name), n in zip(TICK_TOPICS, counts)}}

    def observer_state(self) -> str:
        """``running``, ``exited <status>`` or ``none`` (observer: thread)."""
        if self.observer is None:
            return self.observer_note or "none"
        rc = self.observer.poll()
        return "running" if rc is None else f"exited {rc}"

    def _stop_observer(self, drain_s: float = 3.0) -> None:
        """Close the ring, let the observer send what is left and exit; then remove the
        ring. SIGTERM, then SIGKILL, for one that does not."""
        if self.observer is not None:
            if self.loop is not None:
                self.publish()  # the last events
            self.ring.close()
            proc = self.observer
            try:
                proc.stdin.close()  # end of the events: the observer sends the rest, exits
            except OSError:
                pass
            try:
                proc.wait(timeout=drain_s)
            except subprocess.TimeoutExpired:
                proc.terminate()
                try:
                    proc.wait(timeout=2.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            self.observer_note = f"exited {proc.returncode}"
            self.observer = None
        if self.observer_dir is not None:
            if isinstance(self.ring, SharedObservationRing):
                self.ring.unlink()
            shutil.rmtree(self.observer_dir, ignore_errors=True)
            self.observer_dir = None

    def _send_events(self, events) -> None:
        """The events to the observer process, one JSON line (a full pipe: kept for the next
        call, the oldest dropped past :data:`MAX_PENDING_EVENTS` and counted)."""
        pending = self.pending_events
        pending.extend(encode_event(ev) for ev in events)
        over = len(pending) - MAX_PENDING_EVENTS
        if over > 0:
            del pending[:over]
            self.events_dropped += over
        proc = self.observer
        if proc is None or proc.poll() is not None or not pending:
            return
        line = self.partial_line or \
            f"{time.monotonic_ns()} {json.dumps(pending)}\n".encode()
        if not self.partial_line:
            pending.clear()
        try:
            n = os.write(proc.stdin.fileno(), line)
        except BlockingIOError:  # the pipe is full: the whole line next time
            n = 0
        except OSError:  # the observer has gone
            self.partial_line = b""
            return
        # what a full pipe did not take goes first next time (a line is never split up)
        self.partial_line = line[n:]



def _topic_remaps(argv) -> list[str]:
    """The ``-r``/``--remap`` rules of ``argv``'s ``--ros-args`` that rename topics (not the
    node's name or namespace), for the observer process to publish where this node would."""
    out, ros, i = [], False, 0
    argv = list(argv)
    while i < len(argv):
        a = argv[i]
        if a == "--ros-args":
            ros = True
        elif a == "--":
            ros = False
        elif ros and a in ("-r", "--remap") and i + 1 < len(argv):
            rule = argv[i + 1]
            if not rule.split(":=", 1)[0].rsplit(":", 1)[-1].startswith("__"):
                out += ["-r", rule]
            i += 1
        i += 1
    return out
