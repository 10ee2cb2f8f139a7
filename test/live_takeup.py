"""A running bringup takes up designs that a foreign process publishes (issue 12 item 6).

Shared by ``test/test_takeup_live.py`` and ``benchmarks/bench_takeup.py``. :func:`run` starts
``orthosis bringup`` (any mode) as a subprocess with ``--record``, and, once the gait runs,
publishes designs on :data:`orthosis_ros.ros.topics.DESIGN_TOPIC` from *this* process (not the
bringup's) or lets ``orthosis optimize --publish`` (another process) publish its GA's design.
:func:`analyse` then reads the bag: per tick the commanded pinion torques (``motor/command``)
and which design they belong to (the core's :func:`orthosis_ros.core.analysis.analyze_gait` of
each design at the tick's phase, to 1e-9), the ticks answered (every ``gait/reference`` stamp
has its ``motor/command`` and its ``joint_states``), the safety states, and the time from each
tick's stamp (the gait-phase node's clock, just before publishing) to the moment the bringup
process received the driver's ``joint_states`` of that tick: the whole control path's answer
time, inside and outside the take-up windows.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]

__all__ = ["REPO", "Run", "design_mappings", "run", "analyse", "largest_gaps", "pinion_at",
           "worn_body"]


def design_mappings() -> tuple[dict, list[tuple[str, dict, bool]]]:
    """The start-up design and the published ones: (label, mapping, assembles)."""
    base = yaml.safe_load((REPO / "config/mechanism_paper.yaml").read_text())

    def variant(**kw):
        m = dict(base)
        m.update(kw)
        m["source"] = "test/live_takeup.py: " + ", ".join(f"{k}={v}" for k, v in kw.items())
        return m

    return base, [
        ("mounting 37 deg", variant(mounting_angle_deg=37.0), True),
        ("mounting 60 deg (does not assemble)", variant(mounting_angle_deg=60.0), False),
        ("mounting 33 deg", variant(mounting_angle_deg=33.0), True),
        ("mounting 35 deg", variant(mounting_angle_deg=35.0), True),
    ]


@dataclass
class Run:
    rate_hz: float
    mode: str
    status: int
    stdout: str
    stderr: str
    bag: Path
    published: list = field(default_factory=list)   # (wall ns just before publish, mapping)
    publisher: str = "topic"


def _stop(proc: subprocess.Popen, timeout_s: float = 15.0) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def run(tmp: Path, rate_hz: float, mode: str = "multi", cycles: int = 2,
        designs: Optional[list[dict]] = None, gap_s: float = 2.5, first_s: float = 1.5,
        optimize: Optional[list[str]] = None, optimize_nice: int = 0,
        timeout_s: float = 240.0) -> Run:
    """Bringup at ``rate_hz`` in ``mode``; designs published while the gait runs.

    ``designs``: mappings published from this process, ``first_s`` after the first tick and
    ``gap_s`` apart. ``optimize``: instead, ``orthosis optimize`` is started with these extra
    arguments (plus ``--publish``) once the gait runs, under ``nice optimize_nice``.
    The caller leases the ROS domain (``ROS_DOMAIN_ID`` in the environment).
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String
    from trajectory_msgs.msg import JointTrajectory

    from orthosis_ros.ros import topics
    from orthosis_ros.ros.topics import DESIGN_TOPIC, design_qos

    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    bag = tmp / f"bag_{mode}_{int(rate_hz)}"
    cmd = [sys.executable, "-m", "orthosis_ros.commands.cli", "bringup", "--mode", mode,
           "--rate-hz", f"{rate_hz:g}", "--cycles", str(cycles), "--record", str(bag),
           # the paper's clock on the plant: the take-up is what is judged here, and the loop
           # mode runs no estimator (the wearer's estimator has its own tests)
           "--paper-clock",
           # the gait pinion_at computes on (the crouch gait by name: the take-up is judged,
           # not the gait, and its checks were written on it)
           "--gait", str(REPO / "config/gait_reduced.yaml")]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    opt = None
    published: list = []
    rclpy.init()
    node = rclpy.create_node("foreign_designer")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    first = []
    node.create_subscription(JointTrajectory, topics.GAIT_REFERENCE,
                             lambda _d: first.append(time.monotonic()) if not first else None,
                             10, raw=True)
    pub = node.create_publisher(String, DESIGN_TOPIC, design_qos())

    def spin_for(s: float) -> None:
        end = time.monotonic() + s
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.02)

    try:
        end = time.monotonic() + 120.0
        while not first and time.monotonic() < end and proc.poll() is None:
            ex.spin_once(timeout_sec=0.05)
        if not first:
            raise AssertionError("the gait did not start")
        spin_for(first_s)
        if optimize is not None:
            out = tmp / "opt"
            opt = subprocess.Popen(
                ["nice", "-n", str(optimize_nice), sys.executable, "-m",
                 "orthosis_ros.commands.cli", "optimize", "--out", str(out), "--no-progress",
                 # the take-up, not the design, is under test: a small budget's design
                 # that fails its fine-grid check is published all the same
                 "--publish", "--publish-failing", "--publish-hold", "60",
                 # sized on the gait the bringup runs, as a user sizes one for their controller
                 "--gait", str(REPO / "config/gait_reduced.yaml"), *optimize],
                cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                start_new_session=True)
        for mapping in designs or []:
            published.append((time.time_ns(), mapping))
            pub.publish(String(data=yaml.safe_dump(mapping)))
            spin_for(gap_s)
        stdout, stderr = proc.communicate(timeout=timeout_s)
    finally:
        if opt is not None:
            _stop(opt)
            if (tmp / "opt/mechanism_optimized.yaml").exists():
                published.append((None, yaml.safe_load(
                    (tmp / "opt/mechanism_optimized.yaml").read_text())))
        _stop(proc)
        node.destroy_node()
        ex.shutdown()
        rclpy.try_shutdown()
    return Run(rate_hz, mode, proc.returncode, stdout, stderr, bag, published,
               "optimize" if optimize is not None else "topic")


def worn_body(design, bare=None):
    """The body the controller drives: the paper's, wearing config/device.yaml's brace with
    ``design``'s four-bar (core.device), as the nodes do by default."""
    from orthosis_ros.core.body import load_body
    from orthosis_ros.core.device import dressed_body, load_device

    bare = load_body(REPO / "config/body.yaml") if bare is None else bare
    return dressed_body(bare, load_device(REPO / "config/device.yaml"), design)


def pinion_at(design_mapping: dict, t_s: np.ndarray) -> np.ndarray:
    """(N, 2) right and left pinion torque [N m] of the design at phase times ``t_s``, by the
    core (analyze_gait on the body wearing the start-up brace, through this design)."""
    from orthosis_ros.core import fourbar as fb
    from orthosis_ros.core.analysis import analyze_gait
    from orthosis_ros.core.gait import load_gait

    gait = load_gait(REPO / "config/gait_reduced.yaml")
    design = fb.from_mapping(design_mapping)
    # the leg wears the start-up design's brace throughout (a design message changes the
    # transmission, not the hardware): the start-up mechanism's parts, this design's ratio
    worn = worn_body(fb.load_mechanism(REPO / "config/mechanism_paper.yaml"))
    a = analyze_gait(worn, gait, design, t=np.asarray(t_s))
    return np.stack([a.knees[s].mechanism.pinion_torque_nm for s in ("right", "left")], 1)


@dataclass
class Analysis:
    ticks: int
    stamps_ns: np.ndarray           # reference stamps
    design_index: np.ndarray        # per tick: index into the good designs (0 = start-up)
    unmatched: int                  # ticks whose pinion torques match no design
    missing_commands: int
    missing_joint_states: int
    answer_s: np.ndarray            # stamp -> joint_states received, per tick
    in_takeup: np.ndarray           # per tick: inside a take-up window
    takeup_latency_s: list          # per good published design: publish -> first tick of it
    safety_states: list
    publish_ns: list
    max_reference_gap_s: float
    command_ns: np.ndarray          # per tick: the recorder's receipt of its motor/command, -1


def analyse(r: Run, window_s: float = 1.0, rtol: float = 1e-9) -> Analysis:
    """See the module. ``window_s``: a take-up window is from the publish to ``window_s``
    after the first tick on the new design (or after the publish, for a refused one)."""
    from orthosis_ros.recording.mcap_reader import read_bag
    from orthosis_ros.ros import topics
    from orthosis_ros.ros.heartbeat import state_text
    from orthosis_ros.ros.msg_conv import duration_s

    def ns(st):
        return st.sec * 1_000_000_000 + st.nanosec

    ref, cmd, js, states = {}, {}, {}, []
    cmd_log = {}
    for topic, _type, log_ns, msg in read_bag(r.bag):
        if topic == "/" + topics.GAIT_REFERENCE:
            ref[ns(msg.header.stamp)] = duration_s(msg.points[0].time_from_start)
        elif topic == "/" + topics.MOTOR_COMMAND:
            cmd[ns(msg.header.stamp)] = np.array(msg.effort, dtype=float)
            cmd_log[ns(msg.header.stamp)] = log_ns
        elif topic == "/" + topics.JOINT_STATES:
            js[ns(msg.header.stamp)] = log_ns
        elif topic == "/" + topics.SAFETY_STATE:
            text = state_text(msg)
            if not states or states[-1] != text:
                states.append(text)
    stamps = np.array(sorted(ref), dtype=np.int64)
    t_phase = np.array([ref[s] for s in stamps])
    base, _ = design_mappings()
    good = [base] + [m for _, m in r.published]
    publish_ns = [p for p, _ in r.published]
    if r.publisher == "optimize":  # the publish time is the optimiser's send time, which the
        # bag keeps as the design's publish_time (its log time is when the recorder got it,
        # which can be seconds after the nodes did: a transient-local message goes to each
        # reader when that reader discovers the optimiser's process)
        from orthosis_ros.recording.mcap_reader import BagReader
        sent = [raw.publish_time for _, _, raw in
                BagReader(r.bag, topics=["/" + topics.DESIGN_TOPIC]).raw()]
        publish_ns = sent[-1:]
    cand = []
    keep = [0]
    for i, m in enumerate(good[1:], 1):
        try:
            p = pinion_at(m, t_phase)
        except ValueError:
            p = None
        cand.append(p)
        if p is not None and np.isfinite(p).all():
            keep.append(i)
    tables = {0: pinion_at(base, t_phase)}
    for i in keep[1:]:
        tables[i] = cand[i - 1]
    idx = np.full(stamps.size, -1)
    unmatched = missing_cmd = 0
    prev = 0
    for k, s in enumerate(stamps):
        e = cmd.get(int(s))
        if e is None:
            missing_cmd += 1
            idx[k] = prev
            continue
        hits = [i for i in keep if np.allclose(e, tables[i][k], rtol=rtol, atol=1e-12)]
        ahead = [i for i in hits if i >= prev]
        if not ahead:
            unmatched += 1
            continue
        prev = idx[k] = min(ahead)
    missing_js = sum(1 for s in stamps if int(s) not in js)
    answer = np.array([(js[int(s)] - s) * 1e-9 if int(s) in js else np.nan for s in stamps])
    in_w = np.zeros(stamps.size, dtype=bool)
    lat = []
    for j, p_ns in enumerate(publish_ns):
        i = j + 1
        if p_ns is None:
            continue
        on = np.flatnonzero(idx == i)
        if i in keep and on.size:
            lat.append((stamps[on[0]] - p_ns) * 1e-9)
            end = stamps[on[0]] + window_s * 1e9
        else:
            lat.append(None)
            end = p_ns + window_s * 1e9
        in_w |= (stamps >= p_ns) & (stamps <= end)
    gaps = np.diff(stamps) * 1e-9
    command_ns = np.array([cmd_log.get(int(s), -1) for s in stamps], dtype=np.int64)
    return Analysis(stamps.size, stamps, idx, unmatched, missing_cmd, missing_js, answer, in_w,
                    lat, states, publish_ns, float(gaps.max()) if gaps.size else float("nan"),
                    command_ns)


def tick_gaps(a: Analysis, source: str, skip: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Every gap [s] between two consecutive control ticks (the first ``skip`` ticks left
    out) and whether it is inside a take-up window, a gap counted where its later tick is.
    ``source``: ``"stamp"``, the ticks' own stamps (the loop's tick clock in loop mode, the
    gait-phase node's in multi), or ``"command"``, when the bringup's recorder received each
    tick's ``motor/command`` (the dynamics node's output, in multi mode)."""
    t = a.stamps_ns if source == "stamp" else a.command_ns
    keep = t >= 0
    keep[:skip] = False
    t, w = t[keep], a.in_takeup[keep]
    order = np.argsort(t, kind="stable")
    t, w = t[order], w[order]
    return np.diff(t) * 1e-9, w[1:]


def largest_gaps(a: Analysis, source: str, skip: int = 0) -> tuple[float, float]:
    """The largest gap [s] between two consecutive control ticks, inside the take-up windows
    and outside them (:func:`tick_gaps`)."""
    g, w = tick_gaps(a, source, skip)
    inside, outside = g[w], g[~w]
    return (float(inside.max()) if inside.size else float("nan"),
            float(outside.max()) if outside.size else float("nan"))
