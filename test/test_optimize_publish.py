"""``orthosis optimize --publish`` for real: a subprocess publishes the design, a late-joining
transient-local subscriber in this process receives it.

Own ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, as in test_nodes.py: the
domain is leased with the same lock files (so the two files' tests never share one) from the
same ids as every other test that starts nodes.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile  # noqa: E402
from rclpy.qos import ReliabilityPolicy  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from orthosis_ros.core import fourbar as fb  # noqa: E402
from orthosis_ros.ros.topics import DESIGN_TOPIC  # noqa: E402
from orthosis_ros.ros.domain_leases import lease_domain  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def _wait_for_line(proc: subprocess.Popen, needle: str, timeout_s: float) -> list[str]:
    """Read proc's stdout until a line contains needle (returns the lines read)."""
    lines: list[str] = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            if proc.poll() is not None:
                break
            continue
        lines.append(line)
        if needle in line:
            return lines
    raise AssertionError(f"no line with {needle!r} within {timeout_s} s; got {lines!r}, "
                         f"stderr {proc.stderr.read() if proc.poll() is not None else ''!r}")


def test_publish_reaches_a_late_transient_local_subscriber(tmp_path: Path) -> None:
    domain, lock = lease_domain()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    out = tmp_path / "opt"
    proc = subprocess.Popen(
        [sys.executable, "-m", "orthosis_ros.commands.cli", "optimize", "--population", "16",
         "--generations", "4", "--out", str(out), "--no-progress", "--publish",
         "--publish-failing",  # this small budget's design fails its 1 ms check
         "--publish-hold", "60"],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)
    received: list[str] = []
    received_volatile: list[str] = []
    os.environ["ROS_DOMAIN_ID"], saved = env["ROS_DOMAIN_ID"], os.environ.get("ROS_DOMAIN_ID")
    saved_range = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    try:
        # late joiner: subscribe only once the message has been published
        _wait_for_line(proc, "published the design", timeout_s=120)
        rclpy.init()
        node = rclpy.create_node("test_design_listener")
        try:
            qos = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
            node.create_subscription(String, DESIGN_TOPIC, lambda m: received.append(m.data),
                                     qos)
            # a volatile late joiner gets nothing: the durability is what delivers it
            volatile = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                  durability=DurabilityPolicy.VOLATILE)
            node.create_subscription(String, DESIGN_TOPIC,
                                     lambda m: received_volatile.append(m.data), volatile)
            end = time.monotonic() + 30
            while not received and time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.05)
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.05)
        finally:
            node.destroy_node()
            rclpy.try_shutdown()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
        try:
            status = proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            status = proc.wait()
        for key, value in (("ROS_DOMAIN_ID", saved),
                           ("ROS_AUTOMATIC_DISCOVERY_RANGE", saved_range)):
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        lock.close()
    assert received, "the transient-local design message did not reach the late subscriber"
    assert received_volatile == []
    # SIGINT during the hold is a clean exit
    assert status == 0, proc.stderr.read()
    written = (out / "mechanism_optimized.yaml").read_text()
    assert received[0] == written
    from_topic = fb.from_mapping(yaml.safe_load(received[0]))
    from_file = fb.load_mechanism(out / "mechanism_optimized.yaml")
    # FourBarDesign has eq=False (its fields may be arrays): compare field by field
    for field in dataclasses.fields(fb.FourBarDesign):
        a, b = getattr(from_topic, field.name), getattr(from_file, field.name)
        assert np.array_equal(a, b) if not isinstance(a, str) else a == b, field.name
    assert from_topic.source.startswith("orthosis optimize")


def test_a_design_that_fails_its_check_is_not_published(tmp_path: Path) -> None:
    """Safety first: without --publish-failing, a design the fine-grid check refuses does not
    go out to a running controller; the reason names each failed check against its
    requirement (the budget here is too small for a feasible design on the crouch gait; on
    the upright run gait this budget and seed find one that passes)."""
    out = tmp_path / "opt"
    proc = subprocess.run(
        [sys.executable, "-m", "orthosis_ros.commands.cli", "optimize", "--population", "10",
         "--generations", "5", "--seed", "2", "--out", str(out), "--no-progress", "--publish",
         "--gait", str(REPO / "config" / "gait_reduced.yaml")],
        cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert "not published" in proc.stderr and "Traceback" not in proc.stderr
    assert "published the design" not in proc.stdout
    # each failing check with its value and what it had to meet, read from the report
    ver = json.loads((out / "report.json").read_text())["verification"]
    lo, hi = ver["transmission_angle_range_deg"]
    need = ver["required_transmission_angle_deg"]
    assert lo < need[0] or hi > need[1]
    assert (f"transmission_angle: {lo:.2f}..{hi:.2f} deg outside {need[0]:.2f}..{need[1]:.2f}"
            in proc.stderr), proc.stderr
    assert (out / "mechanism_optimized.yaml").is_file()  # written, for the user to look at
