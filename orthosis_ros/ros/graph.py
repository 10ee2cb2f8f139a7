"""What a node is connected to: DDS match counts, the ``~/connections`` service, and inputs
read on demand (:class:`PolledInputs`)."""

from __future__ import annotations

import json

import rclpy

from .topics import CONNECTIONS_SERVICE

__all__ = ["connection_counts", "extra_publishers", "add_connections_service", "PolledInputs"]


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
    see :mod:`orthosis_ros.ros.cdr_fields`). Measured here, the conversion was the larger cost: a
    subscription with a no-op callback took 0.12-0.18 ms of CPU per message at 1 kHz
    (EventsExecutor; 0.36-0.45 ms on the SingleThreadedExecutor), but polling the monitor's two
    typed inputs alone moved it only from 0.56 to 0.54 cores at 1 kHz; raw CDR did the rest.
    The subscriptions live on a companion node ``<owner>_inputs`` (same namespace, its own name
    whatever ``__node:=`` the process got, never added to an executor): rclpy has no subscription outside every executor of its node.
    ``take_all`` drains a queue, oldest first; a queue holds its subscription's ``depth``
    newest messages (KEEP_LAST), so between two reads at most that many are kept.
    """

    def __init__(self, owner) -> None:
        # use_global_arguments=False: the process's ``__node:=`` (launch always passes one)
        # renamed this node to its owner's name, so the graph listed the owner twice; the
        # owner's topic remaps still apply, through its resolved names (``add``)
        self.owner = owner
        self.node = rclpy.create_node(f"{owner.get_name()}_inputs",
                                      namespace=owner.get_namespace(), context=owner.context,
                                      start_parameter_services=False,
                                      use_global_arguments=False, enable_rosout=False)
        self.subscriptions = []

    def add(self, msg_type, topic: str, depth: int = 10, raw: bool = False):
        """A subscription whose messages :meth:`take_all` returns (CDR bytes if ``raw``), on
        ``topic`` as the owner resolves it (its namespace and remaps)."""
        sub = self.node.create_subscription(msg_type, self.owner.resolve_topic_name(topic),
                                            _never_called, depth, raw=raw)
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


def extra_publishers(node, topic_names, expected: int = 1) -> dict[str, list[str]]:
    """Topics of ``topic_names`` (absolute) with more than ``expected`` publishers in the ROS
    graph as ``node`` sees it: topic -> the publishing nodes' full names.

    For a system in which each control topic has one writer, a second one is another system on
    the same domain and namespace, a foreign process, or the endpoint of a killed process whose
    lease has not yet run out (about 20 s with Fast DDS)."""
    out = {}
    for topic in topic_names:
        infos = node.get_publishers_info_by_topic(topic)
        if len(infos) > expected:
            out[topic] = sorted(_node_label(i) for i in infos)
    return out


def _node_label(info) -> str:
    """``/ns/name`` of an endpoint's node; the graph knows an endpoint before its node's name."""
    if not info.node_name or info.node_name.startswith("_NODE_NAME_UNKNOWN"):
        return "a node the graph has not named yet"
    return f"{info.node_namespace.rstrip('/')}/{info.node_name}"


def _never_called(_msg) -> None:
    raise AssertionError("a polled subscription's callback ran: its node was added to an "
                         "executor")


def add_connections_service(node, extra=None):
    """``~/connections`` (std_srvs/Trigger): :func:`connection_counts` as JSON in ``message``.

    ``orthosis bringup --mode multi`` starts the gait once every node reports its pipeline
    topics matched (see :func:`orthosis_ros.ros.run_graph.unmatched`). ``extra()``, if given,
    returns more ``{"pub": {topic: n}}`` counts, merged in: the publishers of a helper process
    that publishes for the node (the control loop's observer).
    """
    from std_srvs.srv import Trigger

    def on_call(_req, res):
        counts = connection_counts(node)
        if extra is not None:
            for kind, more in extra().items():
                counts.setdefault(kind, {}).update(more)
        res.success, res.message = True, json.dumps(counts)
        return res
    return node.create_service(Trigger, CONNECTIONS_SERVICE, on_call)
