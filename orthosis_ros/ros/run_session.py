"""The rclpy steps of one ``orthosis bringup`` run around its spin loop: the executor, the
wait until every node of the run's graph is connected (:func:`wait_connected`), the gait's
start, the drain of the last messages, the tear-down, and stopping the node processes.

rclpy is imported inside the functions (bringup imports this module before it has checked
the params file). Ctrl-C is a flag checked between spins (:func:`spin_once`).
"""

from __future__ import annotations

import os
import signal
import subprocess
import time

from . import topics
from .run_graph import NODE_MODULES, PIPELINE, loop_required, required_matches, unmatched, \
    with_namespace, without_namespace

__all__ = ["GRAPH_SETTLE_S", "EXECUTORS", "make_executor", "spin_once", "wait_connected",
           "exited", "start_gait", "drain", "tear_down", "stop_process_groups"]

EXECUTORS = ("events", "single")


def make_executor(kind: str):
    """``"events"``: rclpy.experimental.EventsExecutor (callbacks from the middleware's event
    queue, no wait set rebuilt per callback); ``"single"``: SingleThreadedExecutor."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    if kind == "single":
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor()
    raise ValueError(f"executor must be one of {EXECUTORS}, got {kind!r}")


def drain(executor, rec, quiet_s: float = 0.5, limit_s: float = 2.0) -> None:
    """Spin until the monitor's outputs of every reference tick have arrived (its DBM count
    reaches the reference count), or nothing came for ``quiet_s``: the last node of the chain
    runs behind the first, and stopping 50 ms after the last reference lost its last ~45 /zmp
    and DBM messages from a multi-mode bag. Multi mode only: in one process the executor has
    already delivered them, and the driver's ticks go on, so the count is no end mark there.
    ``rec``: the run's :class:`orthosis_ros.nodes.summary_recorder.SummaryRecorder`."""
    start = last_t = time.monotonic()
    last_n = rec.stats.n_dbm
    while rec.stats.n_dbm < rec.n_reference and time.monotonic() - start < limit_s:
        executor.spin_once(timeout_sec=0.01)
        if rec.stats.n_dbm != last_n:
            last_n, last_t = rec.stats.n_dbm, time.monotonic()
        elif time.monotonic() - last_t > quiet_s:
            return


def stop_process_groups(procs, timeout_s: float = 5.0) -> None:
    """SIGTERM each node process group still running, SIGKILL the ones not gone after
    timeout_s. A started node takes SIGTERM as SIGINT (a clean stop between spins,
    :func:`orthosis_ros.ros.spin.install_stop_handlers`); one still importing has no handler
    yet, and SIGTERM's default ends it quietly, where SIGINT printed a KeyboardInterrupt
    traceback into bringup's stderr."""
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def exited(procs) -> str | None:
    """``"<node> exited with status N"`` for the first node process that has ended."""
    for name, p in procs.items():
        if p.poll() is not None:
            return f"{name} exited with status {p.returncode} before the gait started"
    return None


#: How long after ``rclpy.init`` bringup watches the graph for a second writer on its control
#: topics before the gait may start (s): a participant already on the domain is usually seen in
#: well under a second on this machine, its endpoints after that; the driver catches a later
#: one (foreign_writer).
GRAPH_SETTLE_S = 2.0


def wait_connected(executor, node, local_subs, in_process=None, timeout_s=30.0,
                   procs=None, loop_mode=False, namespace="", settle_until=0.0) -> None:
    """Spin until every node's pipeline topics are matched (:func:`unmatched` is empty).

    ``in_process``: name -> node object for nodes in this executor (asked directly); the
    others are asked through their ``~/connections`` service. ``procs``: name -> node
    process: one that ends fails the wait at once, not after ``timeout_s``. A message a
    publisher sends before its writer has matched a reader is lost, and the graph shows an
    endpoint before the other processes have matched it, so counting the graph is not enough;
    nor are this process's own matches, since node-to-node pairs discover each other
    independently.

    Until ``settle_until`` (``time.monotonic()``) it goes on watching the graph: a control topic
    with a second publisher (:func:`orthosis_ros.ros.graph.extra_publishers`) ends the wait with
    a RuntimeError naming the topic and the writers.
    """
    import json

    from std_srvs.srv import Trigger

    from .graph import connection_counts, extra_publishers
    in_process = in_process or {}
    names = ("control_loop",) if loop_mode else NODE_MODULES
    clients = {name: node.create_client(Trigger, f"{name}/connections")  # in the namespace
               for name in names if name not in in_process}

    def root(counts):  # topic names as at the root namespace, as PIPELINE has them
        return {k: {without_namespace(t, namespace): n for t, n in v.items()}
                for k, v in counts.items()}
    deadline = time.monotonic() + timeout_s
    missing = ["not asked yet"]
    try:
        while time.monotonic() < deadline:
            if (gone := exited(procs or {})) is not None:
                raise RuntimeError(gone)
            reported = {name: root(connection_counts(n)) for name, n in in_process.items()}
            futures = {name: cli.call_async(Trigger.Request())
                       for name, cli in clients.items() if cli.service_is_ready()}
            end = min(deadline, time.monotonic() + 2.0)
            while time.monotonic() < end and not all(f.done() for f in futures.values()):
                spin_once(executor, 0.02)
            for name, fut in futures.items():
                if fut.done() and fut.result() is not None:
                    reported[name] = root(json.loads(fut.result().message))
            local = [without_namespace(sub.topic_name, namespace) for sub in local_subs]
            required = loop_required(local) if loop_mode else required_matches(local, reported)
            missing = unmatched(required, reported)
            missing += [f"this process sub {sub.topic_name} 0/1" for sub in local_subs
                        if sub.get_publisher_count() < 1]
            if extra := extra_publishers(node, [with_namespace(t, namespace) for t in PIPELINE]):
                # a second writer would trip the driver (foreign_writer) for the whole run
                raise RuntimeError(
                    "another writer on the control topics, so the run would trip at once: "
                    + "; ".join(f"{t} has {len(n)} publishers ({', '.join(n)})"
                                for t, n in extra.items())
                    + ". Another orthosis system on this ROS_DOMAIN_ID and namespace? Give it "
                    "another ROS_DOMAIN_ID or --namespace (a run killed in the last ~20 s "
                    "stays in the graph until its lease runs out)")
            if not missing and time.monotonic() >= settle_until:
                return
            end = time.monotonic() + 0.05
            while time.monotonic() < end:
                spin_once(executor, 0.01)
    finally:
        for cli in clients.values():
            node.destroy_client(cli)
    raise RuntimeError(f"nodes not connected after {timeout_s:g} s: {'; '.join(missing)}")


def spin_once(executor, timeout_s: float) -> None:
    """One ``spin_once``; Ctrl-C (SIGINT/SIGTERM, :func:`orthosis_ros.ros.spin.
    install_stop_handlers`) is raised here, between two spins, never inside a callback."""
    from .spin import STOP
    executor.spin_once(timeout_sec=timeout_s)
    if STOP.is_set():
        raise KeyboardInterrupt


def tear_down(executor, nodes) -> None:
    """The executor first (its callbacks on the nodes' entities are removed), then the nodes.

    Destroying a node still added to a spinning-capable EventsExecutor left its rmw
    listener callbacks pointing at entities being finalised."""
    executor.shutdown()
    for n in nodes:
        n.destroy_node()


def start_gait(node, timeout_s=10.0):
    """Call the gait's ``gait/start`` service from ``node`` once it is up (RuntimeError after
    ``timeout_s`` without it); returns the client and the call's future."""
    from std_srvs.srv import Trigger
    cli = node.create_client(Trigger, topics.GAIT_START)
    if not cli.wait_for_service(timeout_sec=timeout_s):
        raise RuntimeError("gait/start service did not appear")
    fut = cli.call_async(Trigger.Request())
    return cli, fut
