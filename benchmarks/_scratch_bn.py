"""Benchmark the assist-controller pipeline against a raw rclpy chain measured in the same run.

Run: ``source scripts/env.sh; .venv/bin/python benchmarks/bench_nodes.py [--seconds 5]``.

At 100 Hz, 500 Hz and 1 kHz, in both bring-up modes (``single``: every node in one
SingleThreadedExecutor, as ``orthosis bringup --mode single``; ``multi``: one process per node),
the four nodes run against the simulated driver and this measures

- the dynamics node's compute per tick (``compute_us`` it publishes: the controller's tick from
  the decoded phase time to the command) and its whole ``gait/reference`` callback (decoding
  the reference from its CDR bytes, the tick, the three publishes);
- the latency from the phase publish (``gait/reference`` header stamp, taken just before
  ``publish``) to the driver's ``knee/command`` callback, whose message carries the same stamp;
- missed periods: timer slots without a publish (rcl timers skip a slot when a tick runs more
  than one period late), from the stamps of the references the driver received; and lost
  commands (references the driver got without a matching command).

The floor is a raw chain with the same hops, message types and QoS (depth 10, reliable):
a timer publishes a JointTrajectory (8 joints, one point, stamp), a second node republishes a
reused JointState with that stamp, a third records the latency; in one executor for ``single``,
three processes for ``multi``. The driver and dynamics node are subclassed only to record
timestamps. Each configuration gets its own ROS_DOMAIN_ID, leased with the node tests' lock files
(:mod:`orthosis_ros.ros.domain_leases`), discovery is LOCALHOST, the first second is dropped as
warm-up. Missed periods also get the machine's own floor: a bare Python loop sleeping to
absolute deadlines, measured first at each rate. ``--executor events`` runs this process on rclpy's experimental EventsExecutor;
``--node-executor single|events`` (``$ORTHOSIS_EXECUTOR``, default events) each multi-mode
process, the pipeline's nodes and the floor's alike. The machine is shared: its load average is
printed.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from argparse import Namespace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
PARAMS = str(REPO / "config" / "controller.yaml")
RATES_HZ = (100.0, 500.0, 1000.0, 2000.0)
NODE_MAX_HZ = 1000.0  # the nodes' rate_hz range (the loop goes to 2 kHz)
WARMUP_S = 1.0
N_JOINTS = 8


# ---------------------------------------------------------------------------------------------
# probed nodes (record timestamps, otherwise the pipeline's own classes)

class Rows:
    """Rows of numbers kept in preallocated numpy chunks: recording allocates no Python objects
    the garbage collector tracks (a list of tuples would grow the heap it scans every tick)."""

    CHUNK = 1 << 16

    def __init__(self, width: int, dtype=np.int64):
        self.width, self.dtype = width, dtype
        self.done: list[np.ndarray] = []
        self.buf = np.empty((self.CHUNK, width), dtype)
        self.n = 0

    def add(self, *values) -> None:
        if self.n == self.CHUNK:
            self.done.append(self.buf)
            self.buf, self.n = np.empty((self.CHUNK, self.width), self.dtype), 0
        self.buf[self.n] = values
        self.n += 1

    def array(self) -> np.ndarray:
        return np.concatenate(self.done + [self.buf[:self.n]])

def probed_driver_class():
    from orthosis_ros.ros.cdr_fields import reference_fields
    from orthosis_ros.nodes.sim_driver import SimDriver

    class ProbedDriver(SimDriver):
        def __init__(self, **kw):
            self.cmd_rx = Rows(2)  # (stamp ns, receive ns)
            self.ref_rx = Rows(2)  # (stamp ns, t_cycle ns)
            super().__init__(**kw)

        def _on_command(self, data):  # serialized (raw subscription), as the driver's
            now = time.time_ns()
            super()._on_command(data)
            self.cmd_rx.add(self.cmd_stamp_ns, now)  # the stamp the driver read

        def _on_reference(self, data):
            f = reference_fields(data)
            self.ref_rx.add(f.stamp_sec * 1_000_000_000 + f.stamp_nanosec,
                            round(f.t_cycle_s * 1e9))
            super()._on_reference(data)

        def results(self):
            ref = self.ref_rx.array()
            return {"cmd_rx": self.cmd_rx.array(), "ref_stamp": ref[:, 0],
                    "ref_t_cycle": ref[:, 1] / 1e9}

    return ProbedDriver


def probed_dynamics_class():
    from orthosis_ros.nodes.dynamics_node import DynamicsNode

    class ProbedDynamics(DynamicsNode):
        def __init__(self, **kw):
            self.ticks = Rows(2, float)  # (compute us, callback us)
            super().__init__(**kw)

        def _on_reference(self, msg):
            t0 = time.perf_counter()
            super()._on_reference(msg)
            self.ticks.add(self.last_output[11], (time.perf_counter() - t0) * 1e6)

        def results(self):
            return {"ticks": self.ticks.array()}

    return ProbedDynamics


def floor_classes(rate_hz: float):
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    class FloorSource(Node):
        def __init__(self, **kw):
            super().__init__("floor_source", **kw)
            self.pub = self.create_publisher(JointTrajectory, "floor/reference", 10)
            self.msg = JointTrajectory()
            self.msg.joint_names = [f"j{i}" for i in range(N_JOINTS)]
            pt = JointTrajectoryPoint()
            pt.positions = pt.velocities = pt.accelerations = [0.1] * N_JOINTS
            self.msg.points = [pt]
            self.stamps = Rows(1)
            self.create_timer(1.0 / rate_hz, self._tick)

        def _tick(self):
            now = self.get_clock().now()
            self.msg.header.stamp = now.to_msg()
            self.pub.publish(self.msg)
            self.stamps.add(now.nanoseconds)

        def results(self):
            return {"pub": self.stamps.array()[:, 0]}

    class FloorRelay(Node):
        def __init__(self, **kw):
            super().__init__("floor_relay", **kw)
            self.pub = self.create_publisher(JointState, "floor/command", 10)
            self.out = JointState()
            self.out.name = ["right_knee", "left_knee"]
            self.create_subscription(JointTrajectory, "floor/reference", self._on_ref, 10)

        def _on_ref(self, msg):
            self.out.header.stamp = msg.header.stamp
            self.out.position = self.out.velocity = self.out.effort = [0.0, 0.0]
            self.pub.publish(self.out)

        def results(self):
            return {}

    class FloorSink(Node):
        def __init__(self, **kw):
            super().__init__("floor_sink", **kw)
            self.rx = Rows(2)
            self.create_subscription(JointState, "floor/command", self._on_cmd, 10)

        def _on_cmd(self, msg):
            now = time.time_ns()
            st = msg.header.stamp
            self.rx.add(st.sec * 1_000_000_000 + st.nanosec, now)

        def results(self):
            return {"cmd_rx": self.rx.array()}

    return FloorSource, FloorRelay, FloorSink


def node_overrides(rate_hz: float, mode: str | None = None) -> dict[str, dict]:
    """bringup's overrides of the four nodes on its defaults; ``mode`` ``"loop"``: without the
    phase-source parameters, as ``bringup --mode loop`` (the loop plays the paper's clock and
    refuses an estimator by name)."""
    from orthosis_ros.commands.bringup_config import overrides
    return overrides(Namespace(rate_hz=rate_hz, cycle_time_s=8.0, cycles=0, assist_level=1.0,
                               mode=mode))


# ---------------------------------------------------------------------------------------------
# child processes (multi mode)

def child_main(name: str, out: str, rate_hz: float, ros_args: list[str]) -> None:
    import rclpy
    from rclpy.executors import ExternalShutdownException
    rclpy.init(args=["--ros-args", *ros_args])
    node = None
    try:
        if name == "sim_driver":
            node = probed_driver_class()()
        elif name == "dynamics":
            node = probed_dynamics_class()()
        else:
            src, relay, sink = floor_classes(rate_hz)
            node = {"floor_source": src, "floor_relay": relay, "floor_sink": sink}[name]()
        # the nodes' own process loop (orthosis_ros.ros.spin.spin_node, as run_node):
        # executor from $ORTHOSIS_EXECUTOR, set by --node-executor, for the floor's too
        from orthosis_ros.ros.spin import spin_node
        spin_node(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError as exc:
        # SIGINT while rclpy takes a message: the context is shut down under take_message,
        # which reports it as this conversion error; it is the shutdown, not a failure
        if "Unable to convert call argument" not in str(exc):
            raise
    finally:
        if node is not None:
            np.savez(out, **node.results())
            node.destroy_node()
        rclpy.try_shutdown()


def _param_args(params: dict) -> list[str]:
    args = []
    for k, v in params.items():
        if v == "":  # rcl cannot parse an empty override (run_token:=); YAML's empty string
            v = "''"
        args += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
    return args


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of ``pid`` so far (Linux /proc), NaN when it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def _threads_cpu_s(pid: int, loop_name: str) -> dict[str, float]:
    """User + system CPU seconds of ``pid``'s threads so far (Linux /proc), grouped: the
    threads called ``loop_name`` ("loop thread"), the main thread (the executor: the observation
    publisher, services), the middleware's (Fast DDS names its threads ``dds.*``), the rest."""
    total = {"loop thread": 0.0, "main thread": 0.0, "dds threads": 0.0, "other threads": 0.0}
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/comm") as f:
                comm = f.read().strip()
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            group = ("loop thread" if comm == loop_name else "main thread" if tid == str(pid)
                     else "dds threads" if comm.startswith("dds.") else "other threads")
            total[group] += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return {k: float("nan") for k in total}
    return total


class Children:
    def __init__(self):
        self.procs: list[subprocess.Popen] = []
        self.names: list[str] = []
        self.tmp = tempfile.mkdtemp(prefix="bench_nodes_")
        self.cpu_mark: dict[str, tuple[float, float]] = {}

    def start(self, cmd: list[str], name: str) -> None:
        self.procs.append(subprocess.Popen(cmd, cwd=REPO, start_new_session=True,
                                           stdout=subprocess.DEVNULL))
        self.names.append(name)

    def mark_cpu(self) -> None:
        """Note each process's CPU time now (the start of the measured window)."""
        now = time.monotonic()
        self.cpu_mark = {n: (now, _cpu_s(p.pid)) for n, p in zip(self.names, self.procs)}

    def cpu_share(self) -> dict[str, float]:
        """Each process's CPU use since :meth:`mark_cpu`, as a share of one core."""
        now = time.monotonic()
        return {n: (_cpu_s(p.pid) - self.cpu_mark[n][1]) / (now - self.cpu_mark[n][0])
                for n, p in zip(self.names, self.procs) if n in self.cpu_mark}

    def probe(self, name: str, rate_hz: float, params: dict | None = None) -> str:
        out = os.path.join(self.tmp, f"{name}.npz")
        cmd = [sys.executable, __file__, "--child", name, "--out", out, "--rate", str(rate_hz),
               "--ros-args", "--params-file", PARAMS, *_param_args(params or {})]
        self.start(cmd, name)
        return out

    def module(self, module: str, params: dict) -> None:
        self.start([sys.executable, "-m", module, "--ros-args", "--params-file", PARAMS,
                    *_param_args(params)], module.rsplit(".", 1)[1])

    def stop(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def _load(path: str) -> dict:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


# ---------------------------------------------------------------------------------------------
# one configuration

def _spin_for(executor, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)


def _spin_measured(executor, kids: "Children", warmup_s: float, seconds: float
                   ) -> dict[str, float]:
    """Spin through the warm-up, then ``seconds``; CPU shares (of one core) over the latter."""
    _spin_for(executor, warmup_s)
    kids.mark_cpu()
    t0, c0 = time.monotonic(), time.process_time()
    _spin_for(executor, seconds)
    cpu = kids.cpu_share()
    cpu["this process"] = (time.process_time() - c0) / (time.monotonic() - t0)
    return cpu


def _wait(executor, pred, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        executor.spin_once(timeout_sec=0.05)
    return pred()


def _start_gait(node, executor) -> None:
    from std_srvs.srv import Trigger
    cli = node.create_client(Trigger, "gait/start")
    if not cli.wait_for_service(timeout_sec=20.0):
        raise RuntimeError("gait/start did not appear")
    fut = cli.call_async(Trigger.Request())
    if not _wait(executor, fut.done, 10.0):
        raise RuntimeError("gait/start did not answer")


def make_executor(kind: str):
    from orthosis_ros.ros.run_session import make_executor as bringup_executor
    return bringup_executor(kind)


def _tear_down(kids: "Children", nodes: list, executor) -> None:
    """Stop the child processes, then this process's nodes, executor and context."""
    import rclpy
    kids.stop()
    for n in nodes:
        n.destroy_node()
    executor.shutdown()
    rclpy.try_shutdown()


def run_pipeline(mode: str, rate_hz: float, seconds: float, executor_kind: str = "single"
                 ) -> dict:
    import rclpy
    from rclpy.parameter import Parameter

    ov = node_overrides(rate_hz)
    rclpy.init(args=["--ros-args", "--params-file", PARAMS])
    executor = make_executor(executor_kind)
    nodes, kids = [], Children()
    try:
        if mode == "single":
            from orthosis_ros.nodes.gait_phase import GaitPhasePublisher
            from orthosis_ros.nodes.safety_monitor import SafetyMonitor
            classes = ((SafetyMonitor, "safety_monitor"), (probed_driver_class(), "sim_driver"),
                       (probed_dynamics_class(), "dynamics"), (GaitPhasePublisher, "gait_phase"))
            for cls, name in classes:  # bringup's order
                nodes.append(cls(parameter_overrides=[Parameter(k, value=v)
                                                      for k, v in ov[name].items()]))
            for n in nodes:
                executor.add_node(n)
            control = nodes[-1]
        else:
            kids.module("orthosis_ros.nodes.safety_monitor", ov["safety_monitor"])
            out_drv = kids.probe("sim_driver", rate_hz, ov["sim_driver"])
            out_dyn = kids.probe("dynamics", rate_hz, ov["dynamics"])
            kids.module("orthosis_ros.nodes.gait_phase", ov["gait_phase"])
            control = rclpy.create_node("bench_control")
            executor.add_node(control)
            if not _wait(executor, lambda: control.count_subscribers("gait/reference") >= 3
                         and control.count_publishers("knee/command") >= 1
                         and control.count_publishers("joint_states") >= 1, 30.0):
                raise RuntimeError("the pipeline's nodes did not come up")
        from orthosis_ros.ros.spin import freeze_startup_heap
        freeze_startup_heap()  # as orthosis bringup does before the gait starts
        _start_gait(control, executor)
        cpu = _spin_measured(executor, kids, WARMUP_S, seconds)
        if mode == "single":
            drv, dyn = nodes[1].results(), nodes[2].results()
    finally:
        _tear_down(kids, nodes, executor)
    if mode == "multi":
        drv, dyn = _load(out_drv), _load(out_dyn)
    return dict(pipeline_figures(drv, dyn, rate_hz, seconds), cpu=cpu)


def run_floor(mode: str, rate_hz: float, seconds: float, executor_kind: str = "single"
              ) -> dict:
    import rclpy

    rclpy.init()
    executor = make_executor(executor_kind)
    nodes, kids = [], Children()
    try:
        if mode == "single":
            nodes = [cls() for cls in floor_classes(rate_hz)]
            for n in nodes:
                executor.add_node(n)
            from orthosis_ros.ros.spin import freeze_startup_heap
            freeze_startup_heap()  # as the pipeline's
            cpu = _spin_measured(executor, kids, WARMUP_S, seconds)
            src, sink = nodes[0].results(), nodes[2].results()
        else:
            out_sink = kids.probe("floor_sink", rate_hz)
            kids.probe("floor_relay", rate_hz)
            control = rclpy.create_node("bench_control")
            executor.add_node(control)
            _wait(executor, lambda: control.count_subscribers("floor/command") >= 1
                  and control.count_subscribers("floor/reference") >= 1, 30.0)
            out_src = kids.probe("floor_source", rate_hz)
            _wait(executor, lambda: control.count_publishers("floor/reference") >= 1, 30.0)
            # + the source's start-up
            cpu = _spin_measured(executor, kids, 1.0 + WARMUP_S, seconds)
    finally:
        _tear_down(kids, nodes, executor)
    if mode == "multi":
        src, sink = _load(out_src), _load(out_sink)
    return dict(floor_figures(src, sink, rate_hz, seconds), cpu=cpu)


# ---------------------------------------------------------------------------------------------
# figures

def _window(stamps_ns: np.ndarray, seconds: float) -> np.ndarray:
    if stamps_ns.size == 0:
        return np.zeros(0, dtype=bool)
    t0 = stamps_ns.min() + WARMUP_S * 1e9
    return (stamps_ns >= t0) & (stamps_ns < t0 + seconds * 1e9)


def _latency_us(cmd_rx: np.ndarray, seconds: float) -> np.ndarray:
    sel = _window(cmd_rx[:, 0], seconds)
    return (cmd_rx[sel, 1] - cmd_rx[sel, 0]) / 1e3


def _missed(stamps_ns: np.ndarray, ticks: np.ndarray, rate_hz: float) -> tuple[int, int]:
    """(skipped timer slots, slots) between consecutive publishes ``ticks`` apart."""
    if stamps_ns.size < 2:
        return 0, 0
    period_ns = 1e9 / rate_hz
    slots = np.rint(np.diff(stamps_ns) / period_ns).astype(int)
    return int(np.maximum(slots - np.diff(ticks), 0).sum()), int(slots.sum())


def _pct(x: np.ndarray, q) -> list[float]:
    return np.percentile(x, q).tolist() if x.size else [float("nan")] * len(q)


def pipeline_figures(drv: dict, dyn: dict, rate_hz: float, seconds: float) -> dict:
    lat = _latency_us(drv["cmd_rx"], seconds)
    stamps = drv["ref_stamp"]
    sel = _window(stamps, seconds)
    n_cycle = int(round(8.0 * rate_hz))
    k = np.rint(drv["ref_t_cycle"] * rate_hz).astype(int)
    k = k + n_cycle * np.concatenate([[0], np.cumsum(np.diff(k) < 0)])  # unwrap the cycles
    skipped, slots = _missed(stamps[sel], k[sel], rate_hz)
    lost_refs = int(np.maximum(np.diff(k[sel]) - 1, 0).sum()) if sel.sum() > 1 else 0
    got = set(drv["cmd_rx"][:, 0].tolist())
    lost_cmds = int(sum(1 for s in stamps[sel].tolist() if s not in got))
    ticks = dyn["ticks"][int(WARMUP_S * rate_hz):]
    return {"latency_us": lat, "skipped": skipped, "slots": slots, "lost_refs": lost_refs,
            "lost_cmds": lost_cmds, "compute_us": ticks[:, 0], "callback_us": ticks[:, 1]}


def floor_figures(src: dict, sink: dict, rate_hz: float, seconds: float) -> dict:
    pub = src["pub"]
    sel = _window(pub, seconds)
    skipped, slots = _missed(pub[sel], np.arange(pub.size)[sel], rate_hz)
    got = set(sink["cmd_rx"][:, 0].tolist())
    lost = int(sum(1 for s in pub[sel].tolist() if s not in got))
    return {"latency_us": _latency_us(sink["cmd_rx"], seconds), "skipped": skipped,
            "slots": slots, "lost_cmds": lost}


def sleep_loop_missed(rate_hz: float, seconds: float
                      ) -> tuple[float, float, list[float], float]:
    """The machine's own floor for missed periods: a bare Python loop sleeping to absolute
    deadlines (no ROS), run alone. (share of periods woken more than one period late in %,
    worst lateness in us, lateness p50/p99/max in us: the floor of the loop's tick-start
    jitter; its thread's CPU as a share of one core: what waking at the rate costs alone, the
    floor of the loop thread's CPU). With ``--loop-priority`` it runs at the loop thread's
    SCHED_FIFO priority (a time-shared floor beside a real-time loop would flatter the loop),
    then goes back to time-sharing."""
    prio = LOOP_PRIORITY[0]
    if prio > 0:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    try:
        return _sleep_loop(rate_hz, seconds)
    finally:
        if prio > 0:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def _sleep_loop(rate_hz: float, seconds: float) -> tuple[float, float, list[float], float]:
    period = 1.0 / rate_hz
    n = int(rate_hz * seconds)
    c0 = time.thread_time()
    t0 = time.monotonic()
    late = np.empty(n)
    for k in range(n):
        deadline = t0 + (k + 1) * period
        wait = deadline - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        late[k] = time.monotonic() - deadline
    cpu = (time.thread_time() - c0) / (time.monotonic() - t0)
    return (100.0 * float(np.mean(late > period)), float(late.max()) * 1e6,
            (np.percentile(late, [50, 99, 100]) * 1e6).tolist(), cpu)


# ---------------------------------------------------------------------------------------------
# loop mode: the control_loop node in its own process, a recorder process writing every topic

#: topics the loop publishes once per tick (a recorder must have each of them every tick)
PER_TICK = ("/gait/reference", "/gait/phase", "/knee/command", "/motor/command",
            "/dynamics/output", "/joint_states", "/driver/status", "/zmp",
            "/dynamic_balance_margin")


def _trigger(node, executor, name: str, timeout_s: float = 60.0):
    from std_srvs.srv import Trigger
    cli = node.create_client(Trigger, name)
    if not cli.wait_for_service(timeout_sec=timeout_s):
        raise RuntimeError(f"{name} did not appear")
    fut = cli.call_async(Trigger.Request())
    # the loop node answers once its configure (the tables of one cycle) is done
    if not _wait(executor, fut.done, timeout_s):
        raise RuntimeError(f"{name} did not answer")
    return fut.result()


#: SCHED_FIFO priority of the loop thread (``--loop-priority``; 0: normal scheduling)
LOOP_PRIORITY = [0]


def run_loop(mode: str, rate_hz: float, seconds: float, executor_kind: str = "single") -> dict:
    """``orthosis bringup --mode loop`` as the benchmark runs it: the loop process, the
    recorder process (rosbag2 MCAP of every topic, as ``--record``), this process starting the
    gait and reading the loop's stats; the loop's per-tick timing from its stats file."""
    import json

    import rclpy

    from orthosis_ros.commands.bringup_config import loop_params_file
    from orthosis_ros.ros.run_graph import RECORD_TOPICS
    from orthosis_ros.nodes.control_loop import LOOP_THREAD_NAME
    from orthosis_ros.recording.bag import BagReader
    kids = Children()
    loop_file = loop_params_file(PARAMS, node_overrides(rate_hz, "loop"),
                                 os.path.join(kids.tmp, "control_loop.yaml"))
    stats_file = os.path.join(kids.tmp, "loop_stats.npz")
    bag = os.path.join(kids.tmp, "bag")
    # the design topic is the loop's input (nobody publishes it here)
    from orthosis_ros.ros.topics import DESIGN_TOPIC
    topics = [t for t in RECORD_TOPICS if t != "/" + DESIGN_TOPIC]
    types = [RECORD_TOPICS[t] for t in topics]
    rclpy.init()
    executor = make_executor(executor_kind)
    control = rclpy.create_node("bench_control")
    executor.add_node(control)
    try:
        kids.start([sys.executable, "-m", "orthosis_ros.nodes.recorder", "--ros-args",
                    "-p", f"bag_path:={bag}", "-p", f"topics:={json.dumps(topics)}",
                    "-p", f"types:={json.dumps(types)}"], "recorder")
        kids.start([sys.executable, "-m", "orthosis_ros.nodes.control_loop", "--ros-args",
                    "--params-file", loop_file, "-p", f"stats_path:={stats_file}",
                    "-p", f"realtime_priority:={LOOP_PRIORITY[0]}"],
                   "control_loop")
        # every topic matched to the recorder at the loop's end (its ~/connections)
        def matched():
            r = _trigger(control, executor, "/control_loop/connections")
            pub = json.loads(r.message)["pub"]
            return all(pub.get(t, 0) >= 1 for t in topics)
        # configure builds the tables of one cycle on the tick grid (seconds at 2 kHz)
        if not _wait(executor, matched, 120.0):
            raise RuntimeError("the recorder did not match every topic of the loop")
        _trigger(control, executor, "gait/start")
        _spin_for(executor, WARMUP_S)
        loop_pid = kids.procs[kids.names.index("control_loop")].pid
        t0, th0 = time.monotonic(), _threads_cpu_s(loop_pid, LOOP_THREAD_NAME)
        cpu = _spin_measured(executor, kids, 0.0, seconds)
        th1, dt = _threads_cpu_s(loop_pid, LOOP_THREAD_NAME), time.monotonic() - t0
        threads = {k: (th1[k] - th0[k]) / dt for k in th0}
        cpu["loop thread"] = threads["loop thread"]
        _trigger(control, executor, "gait/stop")
        stats = json.loads(_trigger(control, executor, "/control_loop/loop_stats").message)
        _spin_for(executor, 1.0)  # the last observations reach the recorder
    finally:
        kids.stop()  # SIGINT: the loop writes its stats file, the recorder closes the bag
        control.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()
    counts: dict[str, int] = {}
    for topic, _, _ in BagReader(bag).raw():
        counts[topic] = counts.get(topic, 0) + 1
    with np.load(stats_file) as z:
        late, t2c = z["lateness_s"], z["tick_to_command_s"]
        deadline, skipped = z["deadline_s"], z["skipped"]
    # the measured window by deadline: the gait's first tick + the warm-up, then `seconds`
    t0 = deadline[0] + WARMUP_S if deadline.size else 0.0
    sel = (deadline >= t0) & (deadline < t0 + seconds)
    ticks = stats["ticks_run"]
    lost = {t: ticks - counts.get(t, 0) for t in PER_TICK}; print("LOST", lost, "ticks", ticks, flush=True)
    # a period is missed when its tick starts more than a period late or is skipped (woken
    # after the next deadline), as the bare sleep loop counts its late wake-ups
    n_skip = float(skipped[sel].sum())
    n_late = float(np.sum(late[sel] > 1.0 / rate_hz))
    missed = 100.0 * (n_late + n_skip) / max(sel.sum() + n_skip, 1.0)
    return {"lateness_us": late[sel] * 1e6, "t2c_us": t2c[sel] * 1e6, "cpu": cpu,
            "threads": threads, "ticks_per_s": float(sel.sum()) / seconds,
            "missed_pct": missed,
            "skipped": stats["missed_periods"], "deadlines": stats["deadlines"],
            "ticks": ticks, "lost": lost, "ring_dropped": stats["observations_overwritten"]
            + stats["observations_decimated"], "overrun_faults": stats["overrun_faults"]}


def _ratio(a: float, b: float) -> str:
    return f"{a / b:5.2f}x" if b > 0 else "  n/a"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="measured seconds per config")
    ap.add_argument("--rates", type=float, nargs="+", default=list(RATES_HZ),
                    help="control rates (Hz) to measure; default %(default)s")
    ap.add_argument("--modes", nargs="+", choices=("single", "multi", "loop"),
                    default=["single", "multi", "loop"], help="bring-up modes to measure")
    ap.add_argument("--figure", metavar="PNG", default=None,
                    help="also draw the latency distributions, pipeline against floor, per "
                         "rate and mode, into this PNG")
    ap.add_argument("--loop-priority", type=int, default=0,
                    help="SCHED_FIFO priority of the control loop's thread (needs the "
                         "privilege; 0: normal scheduling, the default)")
    ap.add_argument("--child")
    ap.add_argument("--out")
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--executor", choices=("single", "events"), default="single",
                    help="executor of this process (the single mode's nodes, or the control "
                         "node): rclpy's SingleThreadedExecutor or experimental EventsExecutor")
    ap.add_argument("--node-executor", choices=("single", "events"), default=None,
                    help="executor of each multi-mode process, the pipeline's nodes and the "
                         "floor's alike (sets $ORTHOSIS_EXECUTOR, as the nodes' run_node reads "
                         "it; default: $ORTHOSIS_EXECUTOR, else events)")
    args, rest = ap.parse_known_args(argv)
    if args.child:
        ros = rest[rest.index("--ros-args") + 1:] if "--ros-args" in rest else []
        child_main(args.child, args.out, args.rate, ros)
        return 0

    from orthosis_ros.ros.domain_leases import lease_domain

    from orthosis_ros.ros.spin import EXECUTOR_ENV, executor_kind
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ[EXECUTOR_ENV] = executor_kind(args.node_executor)
    t_start = time.monotonic()
    print(f"bench_nodes: {os.cpu_count()} CPUs, load average at start "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}; {args.seconds:g} s per config "
          f"after {WARMUP_S:g} s warm-up; executor {args.executor}, multi-mode processes "
          f"(pipeline and floor) {os.environ[EXECUTOR_ENV]}")
    results = {}
    LOOP_PRIORITY[0] = args.loop_priority
    rates, modes = args.rates, args.modes
    sleep_floor = {rate: sleep_loop_missed(rate, args.seconds) for rate in rates}
    for rate in rates:
        for mode in modes:
            if mode != "loop" and rate > NODE_MAX_HZ:
                continue  # above the nodes' rate_hz range
            runs = (("loop", run_loop),) if mode == "loop" else (("floor", run_floor),
                                                                 ("pipeline", run_pipeline))
            for kind, fn in runs:
                # leased like the node tests' domains (same lock files), so a test and this
                # benchmark never share one
                domain, lock = lease_domain()
                os.environ["ROS_DOMAIN_ID"] = str(domain)
                load = os.getloadavg()[0]
                try:
                    r = fn(mode, rate, args.seconds, args.executor)
                except Exception as exc:  # noqa: BLE001 - report and go on
                    print(f"  {kind} {mode} {rate:g} Hz failed: {exc}")
                    r = None
                finally:
                    lock.close()
                results[(rate, mode, kind)] = (r, load)
                print(f"  done {kind:8s} {mode:6s} {rate:6g} Hz (load {load:.2f}, domain "
                      f"{domain}, {time.monotonic() - t_start:.0f} s)", flush=True)

    node_modes = [m for m in modes if m != "loop"]
    print()
    print("Latency phase publish -> driver receives the command (us), pipeline vs raw floor")
    hdr = (f"{'rate':>6} {'mode':6} {'load':>5} | {'p50':>7} {'p99':>8} {'max':>8} | "
           f"{'floor p50':>9} {'p99':>7} {'max':>8} | {'p50 x':>6} {'p99 x':>6} | "
           f"{'missed %':>8} {'floor':>6} | lost")
    print(hdr)
    print("-" * len(hdr))
    verdicts = []
    for rate in rates:
        for mode in node_modes:
            if (rate, mode, "pipeline") not in results:
                continue
            p, load = results[(rate, mode, "pipeline")]
            f, _ = results[(rate, mode, "floor")]
            if p is None or f is None:
                print(f"{rate:6g} {mode:6} (failed)")
                continue
            lp = _pct(p["latency_us"], [50, 99, 100])
            lf = _pct(f["latency_us"], [50, 99, 100])
            mp = 100.0 * p["skipped"] / max(p["slots"], 1)
            mf = 100.0 * f["skipped"] / max(f["slots"], 1)
            print(f"{rate:6g} {mode:6} {load:5.2f} | {lp[0]:7.0f} {lp[1]:8.0f} {lp[2]:8.0f} | "
                  f"{lf[0]:9.0f} {lf[1]:7.0f} {lf[2]:8.0f} | {_ratio(lp[0], lf[0]):>6} "
                  f"{_ratio(lp[1], lf[1]):>6} | {mp:8.3f} {mf:6.3f} | "
                  f"{p['lost_cmds']} cmd, {p['lost_refs']} ref (floor {f['lost_cmds']})")
            if mode == "multi":
                verdicts.append((f"multi {rate:g} Hz latency p50 <= 1.5x floor",
                                 lp[0] <= 1.5 * lf[0], f"{lp[0] / lf[0]:.2f}x"))
                verdicts.append((f"multi {rate:g} Hz latency p99 <= 1.5x floor",
                                 lp[1] <= 1.5 * lf[1], f"{lp[1] / lf[1]:.2f}x"))
            if mode == "single" and rate == 500.0:
                verdicts.append(("single 500 Hz latency p99 < 1 ms", lp[1] < 1000.0,
                                 f"{lp[1]:.0f} us"))
            if rate == 500.0:
                verdicts.append((f"{mode} 500 Hz missed periods < 0.1 %", mp < 0.1,
                                 f"{mp:.3f} % ({p['skipped']}/{p['slots']}); raw floor "
                                 f"{mf:.3f} %, bare sleep loop {sleep_floor[rate][0]:.3f} %"))
    print()
    print("Dynamics node per tick (us): compute = controller tick from the decoded phase time "
          "(the node's compute_us); callback = the whole gait/reference callback: decoding, "
          "tick, three publishes")
    print(f"{'rate':>6} {'mode':6} | {'compute p50':>11} {'p99':>7} {'max':>7} | "
          f"{'callback p50':>12} {'p99':>7} | ticks")
    for rate in rates:
        for mode in node_modes:
            if (rate, mode, "pipeline") not in results:
                continue
            p, _ = results[(rate, mode, "pipeline")]
            if p is None:
                continue
            c = _pct(p["compute_us"], [50, 99, 100])
            cb = _pct(p["callback_us"], [50, 99])
            print(f"{rate:6g} {mode:6} | {c[0]:11.1f} {c[1]:7.1f} {c[2]:7.1f} | "
                  f"{cb[0]:12.1f} {cb[1]:7.1f} | {p['compute_us'].size}")
            verdicts.insert(0, (f"{mode} {rate:g} Hz compute p99 < 100 us", c[1] < 100.0,
                                f"{c[1]:.1f} us"))
    print()
    print("CPU per process over the measured window (share of one core; the machine has "
          f"{os.cpu_count()}): pipeline | floor")
    for rate in rates:
        for mode in node_modes:
            if (rate, mode, "pipeline") not in results:
                continue
            shares = []
            for kind in ("pipeline", "floor"):
                r, _ = results[(rate, mode, kind)]
                cpu = r["cpu"] if r is not None else {}
                shares.append(", ".join(f"{n} {v:.2f}" for n, v in cpu.items())
                              + f" = {sum(cpu.values()):.2f}")
            print(f"{rate:6g} {mode:6} | {shares[0]} | {shares[1]}")
    print()
    print("Missed periods of a bare Python loop sleeping to absolute deadlines (no ROS, nothing "
          "else of this benchmark running): what this machine gives a timer")
    for rate in rates:
        miss, worst, jit, cpu = sleep_floor[rate]
        print(f"{rate:6g} Hz: {miss:.3f} % more than a period late, worst {worst:.0f} us; "
              f"lateness p50 {jit[0]:.0f} us, p99 {jit[1]:.0f} us; CPU {cpu:.3f} of a core")
    if "loop" in modes:
        loop_report(results, rates, sleep_floor, verdicts)
    print()
    print("Targets")
    for name, ok, fig in verdicts:
        print(f"  {'MET    ' if ok else 'NOT MET'}  {name}: {fig}")
    print(f"load average at end {' '.join(f'{x:.2f}' for x in os.getloadavg())}; "
          f"total {time.monotonic() - t_start:.0f} s")
    if args.figure:
        latency_figure(results, [r for r in rates if r <= NODE_MAX_HZ], node_modes,
                       args.figure)
        print(f"figure: {args.figure}")
    return 0


def loop_report(results: dict, rates, sleep_floor: dict, verdicts: list) -> None:
    """The loop mode's table, each figure beside its floor from the same run, and the issue's
    targets at 1 kHz."""
    print()
    print("Control loop (--mode loop): the control_loop process (CPU proc) and its loop thread, "
          "a recorder process writing every topic (rec); jitter = tick start after its deadline, t2c = tick start to the "
          "command handed to the drives (us); floor = the bare sleep loop of this run")
    hdr = (f"{'rate':>6} {'load':>5} | {'CPU proc':>8} {'thread':>6} {'rec':>5} | "
           f"{'jit p50':>7} {'p99':>6} "
           f"{'max':>7} | {'floor p50':>9} {'p99':>6} {'max':>7} | {'t2c p50':>7} {'p99':>5} "
           f"{'max':>6} | {'missed %':>8} {'floor':>6} | {'skipped':>7} {'faults':>6} | "
           f"lost (recorder, ring)")
    print(hdr)
    print("-" * len(hdr))
    for rate in rates:
        r, load = results.get((rate, "loop", "loop"), (None, 0.0))
        if r is None:
            print(f"{rate:6g} (failed)")
            continue
        j = _pct(r["lateness_us"], [50, 99, 100])
        t = _pct(r["t2c_us"], [50, 99, 100])
        fm, _, fj, _ = sleep_floor[rate]
        lost = sum(max(v, 0) for v in r["lost"].values())
        cpu_loop = r["cpu"].get("control_loop", float("nan"))
        cpu_rec = r["cpu"].get("recorder", float("nan"))
        cpu_thread = r["cpu"].get("loop thread", float("nan"))
        print(f"{rate:6g} {load:5.2f} | {cpu_loop:8.2f} {cpu_thread:6.2f} {cpu_rec:5.2f} | "
              f"{j[0]:7.0f} "
              f"{j[1]:6.0f} {j[2]:7.0f} | {fj[0]:9.0f} {fj[1]:6.0f} {fj[2]:7.0f} | "
              f"{t[0]:7.0f} {t[1]:5.0f} {t[2]:6.0f} | {r['missed_pct']:8.3f} {fm:6.3f} | "
              f"{r['skipped']:7d} {r['overrun_faults']:6d} | {lost} of "
              f"{r['ticks'] * len(PER_TICK)}, {r['ring_dropped']}")
    print("CPU of the control_loop process by thread (share of one core): the loop thread, the "
          "main thread (executor: the observation publisher), the middleware's (dds.*), others; "
          "the bare sleep loop's thread at the same rate (what waking alone costs)")
    for rate in rates:
        r, _ = results.get((rate, "loop", "loop"), (None, 0.0))
        if r is not None:
            print(f"{rate:6g} | " + ", ".join(f"{k} {v:.2f}" for k, v in r["threads"].items())
                  + f" | bare sleep loop {sleep_floor[rate][3]:.3f}")
    print("The same per tick run (CPU us per tick; under load ticks are skipped, so a share of a "
          "core alone under-counts a loop that ran fewer ticks): whole process, loop thread, "
          "main thread, dds threads; ticks run per second")
    for rate in rates:
        r, _ = results.get((rate, "loop", "loop"), (None, 0.0))
        if r is not None and r["ticks_per_s"] > 0:
            per = 1e6 / r["ticks_per_s"]
            th = r["threads"]
            print(f"{rate:6g} | {r['cpu'].get('control_loop', float('nan')) * per:6.0f} "
                  f"{th['loop thread'] * per:6.0f} {th['main thread'] * per:6.0f} "
                  f"{th['dds threads'] * per:6.0f} | {r['ticks_per_s']:.0f} ticks/s")
    for rate in rates:
        r, _ = results.get((rate, "loop", "loop"), (None, 0.0))
        if r is None:
            continue
        j = _pct(r["lateness_us"], [50, 99, 100])
        t = _pct(r["t2c_us"], [50, 99, 100])
        fm, _, fj, _ = sleep_floor[rate]
        lost = sum(max(v, 0) for v in r["lost"].values())
        cpu_loop = r["cpu"].get("control_loop", float("nan"))
        cpu_rec = r["cpu"].get("recorder", float("nan"))
        cpu_thread = r["cpu"].get("loop thread", float("nan"))
        if rate == 1000.0:
            verdicts.append(("loop 1 kHz CPU <= 0.35 of a core (the whole loop process)",
                             cpu_loop <= 0.35,
                             f"{cpu_loop:.2f}, of which the loop thread {cpu_thread:.2f}, the "
                             f"rest the publisher and executor (recorder process "
                             f"{cpu_rec:.2f})"))
            verdicts.append(("loop 1 kHz missed periods <= bare sleep loop + 0.1 %",
                             r["missed_pct"] <= fm + 0.1,
                             f"{r['missed_pct']:.3f} % against {fm:.3f} %"))
            verdicts.append(("loop 1 kHz tick-start jitter p99 < 0.5 ms", j[1] < 500.0,
                             f"{j[1]:.0f} us (bare sleep loop {fj[1]:.0f} us)"))
            verdicts.append(("loop 1 kHz tick-to-command p99 < 200 us", t[1] < 200.0,
                             f"{t[1]:.0f} us"))
            verdicts.append(("loop 1 kHz no observation lost with a recorder running",
                             lost == 0 and r["ring_dropped"] == 0,
                             f"{lost} lost at the recorder, {r['ring_dropped']} in the ring, "
                             f"of {r['ticks'] * len(PER_TICK)}"))


def latency_figure(results: dict, rates, modes, path: str) -> None:
    """Empirical latency distributions (1 - CDF, log scales): the tail is what differs."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(len(modes), len(rates), figsize=(4.2 * len(rates),
                             3.4 * len(modes)), squeeze=False, sharex=True, sharey=True)
    for i, mode in enumerate(modes):
        for j, rate in enumerate(rates):
            ax = axes[i][j]
            for kind, style in (("pipeline", "-"), ("floor", "--")):
                r, _ = results.get((rate, mode, kind), (None, 0.0))
                if r is None or r["latency_us"].size == 0:
                    continue
                lat = np.sort(r["latency_us"]) / 1e3
                tail = 1.0 - np.arange(lat.size) / lat.size
                ax.step(lat, tail, style, where="post",
                        label=f"{kind} (p99 {np.percentile(lat, 99):.2f} ms)")
            ax.axhline(0.01, color="0.7", lw=0.8)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_title(f"{mode}, {rate:g} Hz")
            ax.legend(fontsize=8)
            if i == len(modes) - 1:
                ax.set_xlabel("phase publish -> driver has the command (ms)")
            if j == 0:
                ax.set_ylabel("share of ticks slower")
    fig.suptitle("bench_nodes: latency of the control path against the raw rclpy floor "
                 "(same hops, same run)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
