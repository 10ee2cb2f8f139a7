"""Parameter declaration with descriptors and validation, the connection report, the node main
loop."""

from __future__ import annotations

import gc
import json
import os
from pathlib import Path

import rclpy
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.executors import ExternalShutdownException

__all__ = ["ParamSpec", "declare_all", "config_path", "run_node", "connection_counts",
           "add_connections_service", "EXECUTORS", "EXECUTOR_ENV", "executor_kind",
           "node_executor", "freeze_startup_heap", "spin_node", "PolledInputs"]

#: executor choices of a node's own process: rclpy's experimental EventsExecutor or the
#: SingleThreadedExecutor
EXECUTORS = ("events", "single")
#: environment variable choosing the executor of each node process (``run_node``)
EXECUTOR_ENV = "ORTHOSIS_EXECUTOR"
DEFAULT_EXECUTOR = "events"


def config_path(name: str) -> str:
    """A file in config/: the source tree's when present, else the installed share dir."""
    here = Path(__file__).resolve().parents[2] / "config" / name
    if here.exists():
        return str(here)
    try:
        from ament_index_python.packages import get_package_share_directory
        return os.path.join(get_package_share_directory("orthosis_ros"), "config", name)
    except Exception:  # noqa: BLE001 - fall back to the relative path
        return os.path.join("config", name)


class ParamSpec:
    def __init__(self, default, description, lo=None, hi=None, read_only=False, choices=None):
        self.default, self.description = default, description
        self.lo, self.hi, self.read_only, self.choices = lo, hi, read_only, choices

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(description=self.description, read_only=self.read_only)
        if self.lo is not None and isinstance(self.default, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(self.lo),
                                                         to_value=float(self.hi), step=0.0)]
        elif self.lo is not None and isinstance(self.default, int) \
                and not isinstance(self.default, bool):
            d.integer_range = [IntegerRange(from_value=int(self.lo), to_value=int(self.hi),
                                            step=1)]
        return d

    def check(self, name, value) -> str | None:
        if isinstance(self.default, float) and isinstance(value, int) \
                and not isinstance(value, bool):
            value = float(value)
        if type(value) is not type(self.default):
            return f"{name} must be {type(self.default).__name__}, got {type(value).__name__}"
        if self.lo is not None and not (self.lo <= value <= self.hi):
            return f"{name}={value!r} outside [{self.lo}, {self.hi}]"
        if self.choices is not None and value not in self.choices:
            return f"{name}={value!r} not one of {self.choices}"
        return None


def declare_all(node, specs: dict, extra_check=None) -> dict:
    """Declare every parameter; refuse invalid values (also from the params file) with a reason.

    ``extra_check(name, value) -> str | None`` adds cross-field checks. Returns the values.
    """
    def on_set(params):
        for p in params:
            spec = specs.get(p.name)
            if spec is None:
                continue
            reason = spec.check(p.name, p.value)
            if reason is None and extra_check is not None:
                reason = extra_check(p.name, p.value)
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    values = {}
    for name, spec in specs.items():
        values[name] = node.declare_parameter(name, spec.default, spec.descriptor()).value
    return values


def connection_counts(node) -> dict[str, dict[str, int]]:
    """Matched endpoints of each of the node's publishers and subscriptions, by topic.

    ``{"pub": {topic: matched subscriptions}, "sub": {topic: matched publishers}}``: the DDS
    match counts, not the graph's. A topic in the graph is not yet a match: a message sent
    before the writer has matched the reader is lost.
    """
    out: dict[str, dict[str, int]] = {"pub": {}, "sub": {}}
    for pub in node.publishers:
        out["pub"][pub.topic_name] = pub.get_subscription_count()
    polled = getattr(node, "polled_inputs", None)  # its inputs read on demand count as its own
    for sub in list(node.subscriptions) + (polled.subscriptions if polled is not None else []):
        out["sub"][sub.topic_name] = sub.get_publisher_count()
    return out


class PolledInputs:
    """Subscriptions a node reads on demand (take), never woken for by its executor.

    An input that only matters when another one is evaluated (the safety monitor reads the
    phase and the command when a joint state comes) is taken from its queue then: the executor
    does not wake for it, and the evaluation sees exactly what has arrived. What it saves is the
    wake-up and dispatch, not the take: a typed message is still converted (raw ones are not,
    see :mod:`orthosis_ros.cdr_fields`). Measured here, the conversion was the larger cost: a
    subscription with a no-op callback took 0.12-0.18 ms of CPU per message at 1 kHz
    (EventsExecutor; 0.36-0.45 ms on the SingleThreadedExecutor), but polling the monitor's two
    typed inputs alone moved it only from 0.56 to 0.54 cores at 1 kHz; raw CDR did the rest.
    The subscriptions live on a companion node ``<owner>_inputs`` (same namespace, never added
    to an executor): rclpy has no subscription outside every executor of its node.
    ``take_all`` drains a queue, oldest first; a queue holds its subscription's ``depth``
    newest messages (KEEP_LAST), so between two reads at most that many are kept.
    """

    def __init__(self, owner) -> None:
        self.node = rclpy.create_node(f"{owner.get_name()}_inputs",
                                      namespace=owner.get_namespace(), context=owner.context,
                                      start_parameter_services=False)
        self.subscriptions = []

    def add(self, msg_type, topic: str, depth: int = 10, raw: bool = False):
        """A subscription whose messages :meth:`take_all` returns (CDR bytes if ``raw``)."""
        sub = self.node.create_subscription(msg_type, topic, _never_called, depth, raw=raw)
        self.subscriptions.append(sub)
        return sub

    @staticmethod
    def take_all(sub) -> list:
        """Every message waiting in ``sub``'s queue, oldest first (the executor's own take;
        serialized bytes for a raw subscription)."""
        out = []
        with sub.handle:
            while (taken := sub.handle.take_message(sub.msg_type, sub.raw)) is not None:
                out.append(taken[0])
        return out

    def destroy(self) -> None:
        self.node.destroy_node()
        self.subscriptions = []


def _never_called(_msg) -> None:
    raise AssertionError("a polled subscription's callback ran: its node was added to an "
                         "executor")


def add_connections_service(node):
    """``~/connections`` (std_srvs/Trigger): :func:`connection_counts` as JSON in ``message``.

    ``orthosis bringup --mode multi`` starts the gait once every node reports its pipeline
    topics matched (see :func:`orthosis_ros.bringup.unmatched`).
    """
    from std_srvs.srv import Trigger

    def on_call(_req, res):
        res.success, res.message = True, json.dumps(connection_counts(node))
        return res
    return node.create_service(Trigger, "~/connections", on_call)


def executor_kind(kind: str | None = None) -> str:
    """The executor choice: ``kind``, else ``$ORTHOSIS_EXECUTOR``, else ``"events"``."""
    kind = kind or os.environ.get(EXECUTOR_ENV) or DEFAULT_EXECUTOR
    if kind not in EXECUTORS:
        raise ValueError(f"{EXECUTOR_ENV} must be one of {EXECUTORS}, got {kind!r}")
    return kind


def node_executor(node, kind: str | None = None):
    """An executor for ``node``'s process, the node added.

    ``"events"`` (default, see :func:`executor_kind`): rclpy.experimental.EventsExecutor
    (callbacks from the middleware's event queue; the SingleThreadedExecutor rebuilds its wait
    set for every callback, most of a node process's CPU at 500 Hz-1 kHz). It falls back to the
    SingleThreadedExecutor when it is not available or the node holds a guard condition, which
    it does not support. Lifecycle nodes run in it (their state services are services).
    """
    from rclpy.executors import SingleThreadedExecutor
    executor = None
    if executor_kind(kind) == "events" and not list(node.guards):
        try:
            from rclpy.experimental import EventsExecutor
            executor = EventsExecutor(context=node.context)
        except (ImportError, AttributeError, RuntimeError):
            executor = None
    if executor is None:
        executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    return executor


def freeze_startup_heap() -> None:
    """Keep the objects alive after start-up out of the cyclic garbage collector's passes.

    A node process holds about 66 000 objects once its node is built (numpy, scipy, the message
    modules, the tables). A full (generation-2) collection over them took 17 ms here, 17
    periods at 1 kHz, and one comes whenever enough new objects have survived. After
    :func:`gc.freeze` the collector scans only what the run allocates (0.35 ms -> 0 for a
    generation-1 pass); the frozen objects are still freed by reference counting. Call it once
    the nodes are built, before the control loop starts.
    """
    gc.collect()
    gc.freeze()


def spin_node(node) -> None:
    """A node process's loop: :func:`node_executor`, :func:`freeze_startup_heap`, then
    ``spin_once`` until the context shuts down; the executor is shut down on the way out
    (exceptions, Ctrl-C included, pass through to the caller)."""
    executor = node_executor(node)
    try:
        freeze_startup_heap()
        # spin_once in a loop, not executor.spin(): the EventsExecutor's spin() was seen here
        # to stay in C++ at 100 % CPU, running no timer and never letting rclpy's Python SIGINT
        # handler run (the process ignored Ctrl-C); spin_once returns to Python in between
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    finally:
        executor.shutdown()


def run_node(node_factory, args=None) -> None:
    """demos talker.py pattern: spin in try, catch Ctrl-C and external shutdown; spun by
    :func:`spin_node` (``$ORTHOSIS_EXECUTOR``: ``events`` default, or ``single``)."""
    rclpy.init(args=args)
    node = None
    try:
        node = node_factory()
        spin_node(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
