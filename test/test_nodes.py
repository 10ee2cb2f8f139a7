"""Multi-process node tests: each node a subprocess, this test a plain rclpy node.

Every test gets its own ROS_DOMAIN_ID: leased with a lock file
(:mod:`orthosis_ros.ros.domain_leases`, which benchmarks/bench_nodes.py leases from too); outside
the default 0 and 100-199 (as every test that starts nodes here does, via the
``leased_domain`` fixture of conftest.py); and checked to hold
no other participants. ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST.
Two sessions on one host used to share a domain now and then: the dynamics node then computed
on another run's phase messages (off this run's tick grid) and the monitor saw another run's
faults (or answered another run's reset).

Latencies are checked in samples, not in this process's clock: the monitor stamps each
evaluation with the joint state it was made on, and for staleness reports the silent input's
age as it measured it.
"""

import collections
import itertools
import os
from pathlib import Path
import re
import subprocess
import sys
import time

import numpy as np
import pytest
from numpy.testing import assert_allclose
import yaml

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterType, ParameterValue  # noqa
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64, Float64MultiArray, String  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from orthosis_ros.ros.run_session import stop_process_groups  # noqa: E402
from orthosis_ros.core import fourbar as fb  # noqa: E402
from orthosis_ros.core.analysis import analyze_gait  # noqa: E402
from orthosis_ros.core.body import load_body  # noqa: E402
from orthosis_ros.core.gait import CONTACT_PHASES, evaluate_gait, load_gait  # noqa: E402
from orthosis_ros.core.kinematics import JOINTS  # noqa: E402
from orthosis_ros.ros.msg_conv import KNEE_NAMES, joint_state, reference_msg  # noqa
from orthosis_ros.ros import topics  # noqa: E402
from orthosis_ros.ros.msg_conv import MOTOR_NAMES  # noqa: E402
from orthosis_ros.ros.topics import DESIGN_TOPIC  # noqa: E402
from orthosis_ros.ros.heartbeat import HeartbeatWriter, state_text  # noqa: E402
from orthosis_ros.ros.msg_conv import DRIVER_STATUS_LABELS  # noqa: E402
from orthosis_ros.ros.domain_leases import lease_domain  # noqa: E402

PARAMS = "config/controller.yaml"
#: the gait the nodes below run and are checked against (the core's on the same file)
CROUCH_GAIT = "config/gait_reduced.yaml"
GAIT_NODES = {"dynamics_node", "gait_phase", "safety_monitor", "sim_driver"}
_NODE_NAMES = {"test_probe", "dynamics", "gait_phase", "safety_monitor", "sim_driver",
               "safety_monitor_inputs", "orthosis_optimize", "bringup_recorder"}


def _worn(design, body=None):
    """The body the nodes drive by default: the paper's, wearing config/device.yaml's brace with
    ``design``'s four-bar (the orthosis's own mass, core.device)."""
    from orthosis_ros.core.device import dressed_body, load_device
    return dressed_body(load_body("config/body.yaml") if body is None else body,
                        load_device("config/device.yaml"), design)


def _foreign_nodes(node):
    """Nodes in the graph that this test did not start (names other than ours, or twice)."""
    counts = collections.Counter(node.get_node_names())
    return sorted(n for n, c in counts.items() if n not in _NODE_NAMES or c > 1)


@pytest.fixture
def ros():
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    procs = []
    tried = set()
    for _ in range(5):  # a domain with someone else's participants in it is skipped
        domain, lock = lease_domain(tried)
        tried.add(domain)
        os.environ["ROS_DOMAIN_ID"] = str(domain)
        rclpy.init()
        node = rclpy.create_node("test_probe")
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        if node.get_node_names() == ["test_probe"]:
            break
        node.destroy_node()
        rclpy.try_shutdown()
        lock.close()
    else:
        pytest.fail(f"every domain tried ({sorted(tried)}) had other participants")

    def start(module, **params):
        if module in GAIT_NODES:
            # these tests hold the nodes to the paper-contact core (evaluate_gait, its contact
            # phases) on the crouch gait, by name since the default became the upright gait
            params.setdefault("gait_file", CROUCH_GAIT)
        cmd = [sys.executable, "-m", f"orthosis_ros.nodes.{module}", "--ros-args",
               "--params-file", PARAMS]
        for k, v in params.items():
            cmd += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
        p = subprocess.Popen(cmd, start_new_session=True, stderr=subprocess.PIPE, text=True)
        procs.append(p)
        return p

    try:
        yield node, start
        foreign = _foreign_nodes(node)
        assert not foreign, f"domain {domain} was shared with other runs' nodes: {foreign}"
    finally:
        stop_process_groups(procs)
        node.destroy_node()
        rclpy.try_shutdown()
        lock.close()


def spin_until(node, pred, timeout_s):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.01)
        if pred():
            return True
    return False


def call(node, srv_type, name, request, timeout_s=10.0):
    cli = node.create_client(srv_type, name)
    assert cli.wait_for_service(timeout_sec=timeout_s), f"{name} did not appear"
    fut = cli.call_async(request)
    assert spin_until(node, fut.done, timeout_s)
    return fut.result()


def _double_param(name, value):
    v = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value))
    return SetParameters.Request(parameters=[ParameterMsg(name=name, value=v)])


def set_param(node, target, name, value):
    return call(node, SetParameters, f"/{target}/set_parameters",
                _double_param(name, value)).results[0]


def _on_grid(t_s, rate_hz):
    return np.abs(t_s * rate_hz - np.round(t_s * rate_hz)) < 1e-6


def test_published_torques_equal_core_over_a_cycle(ros):
    node, start = ros
    out = []
    node.create_subscription(Float64MultiArray, "dynamics/output",
                             lambda m: out.append(np.array(m.data)), 1000)
    start("dynamics_node", rate_hz=25.0)
    assert spin_until(node, lambda: node.count_subscribers("gait/reference") >= 1, 20)
    # runs on: the ticks published before gait_phase and dynamics matched are lost, so the
    # test waits for every tick of the cycle rather than for the first 200 messages
    start("gait_phase", rate_hz=25.0, cycles=0, autostart=True)

    def ticks_seen():
        return np.unique(np.round(np.array(out)[:, 0] * 25.0)).size if out else 0

    assert spin_until(node, lambda: ticks_seen() >= 200, 40), f"{ticks_seen()} of 200 ticks"
    data = np.array(out)
    # every phase the node computed on is one of this run's grid times (0.04 s, 200 a cycle)
    assert np.all(_on_grid(data[:, 0], 25.0)), data[~_on_grid(data[:, 0], 25.0), 0]
    mech = fb.load_mechanism("config/mechanism_paper.yaml")
    a = analyze_gait(_worn(mech), load_gait("config/gait_reduced.yaml"), mech, t=data[:, 0])
    for i, side in enumerate(("right", "left")):
        assert_allclose(data[:, 1 + i], a.knees[side].knee_torque_nm, rtol=0, atol=1e-9)
        assert_allclose(data[:, 3 + i], a.knees[side].knee_torque_nm, rtol=0, atol=1e-9)
        assert_allclose(data[:, 5 + i], a.knees[side].mechanism.pinion_torque_nm, rtol=0,
                        atol=1e-9)
    assert np.all(data[:, 12] == 1.0)  # assist enabled throughout (no monitor here)


class Feeder:
    """Publishes reference, command, joint states and motor current at the control rate.

    ``sent`` holds, per tick, the joint state's header stamp (None when not sent) and whether
    the tick was faulty; ``diags`` the monitor's status key/values, in arrival order.
    """

    def __init__(self, node, rate_hz):
        self.node, self.rate = node, rate_hz
        self.gait = load_gait("config/gait_reduced.yaml")
        self.pub_ref = node.create_publisher(JointTrajectory, "gait/reference", 10)
        self.pub_cmd = node.create_publisher(JointState, "knee/command", 10)
        self.pub_js = node.create_publisher(JointState, "joint_states", 10)
        self.pub_current = node.create_publisher(JointState, topics.MOTOR_STATES, 10)
        self.states = []
        self.diags = []
        self.sent = []
        # the monitor's heartbeat (DiagnosticStatus since issue 15), read as "LEVEL:reasons"
        node.create_subscription(DiagnosticStatus, "safety/state",
                                 lambda m: self.states.append((time.monotonic(), state_text(m))),
                                 100)
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 100)
        self.clients = {}
        self.k = 0

    def _on_diag(self, msg):
        st = msg.status[0]
        self.diags.append(dict({kv.key: kv.value for kv in st.values}, level=st.message))

    def tick(self, knee_q=None, knee_qd=None, torque=(10.0, 10.0), current=(1.0, 1.0),
             reference=True, command=True, joint_states=True, faulty=False,
             js_names=KNEE_NAMES):
        t = (self.k % 800) / 100.0
        g = evaluate_gait(self.gait, t)
        # the reference and its command carry one stamp, as gait_phase's and dynamics' do
        # (the driver steps a tick once, on a stamp that advances)
        tick_stamp = self.node.get_clock().now().to_msg()
        if reference:
            ref = reference_msg(JOINTS, t, g.q[0], g.qd[0], g.qdd[0])
            ref.header.stamp = tick_stamp
            self.pub_ref.publish(ref)
        q = g.q[0, [2, 5]] if knee_q is None else knee_q
        qd = g.qd[0, [2, 5]] if knee_qd is None else knee_qd
        if command:
            self.pub_cmd.publish(joint_state(KNEE_NAMES, q, qd, torque, tick_stamp))
        self.pub_current.publish(joint_state(MOTOR_NAMES, effort=current))
        stamp = None
        if joint_states:
            now = self.node.get_clock().now().to_msg()
            stamp = f"{now.sec}.{now.nanosec:09d}"
            self.pub_js.publish(joint_state(js_names, q, qd, [0.0, 0.0], now))
        self.sent.append((stamp, faulty))
        self.k += 1

    def run(self, n=None, until=None, **kw):
        """``n`` ticks, or ticks until ``until()`` holds (at most 500)."""
        for i in itertools.count():
            if (n is not None and i >= n) or (until is not None and until()) or i >= 500:
                return
            end = time.monotonic() + 1.0 / self.rate
            self.tick(**kw)
            while time.monotonic() < end:
                rclpy.spin_once(self.node, timeout_sec=max(0.0, end - time.monotonic()))

    def call(self, srv_type, name, request, **tick_kw):
        """A service call with the inputs kept flowing (a pause would itself be a fault)."""
        if name not in self.clients:
            self.clients[name] = self.node.create_client(srv_type, name)
        cli = self.clients[name]
        self.run(until=cli.service_is_ready, **tick_kw)
        assert cli.service_is_ready(), f"{name} did not appear"
        fut = cli.call_async(request)
        self.run(until=fut.done, **tick_kw)
        assert fut.done(), f"{name} did not answer"
        return fut.result()

    def reset(self):
        return self.call(Trigger, "safety/reset", Trigger.Request())

    def level(self):
        return self.states[-1][1].split(":")[0] if self.states else None


def _monitor_ready(node, start, rate_hz=50.0, **params):
    # a reset needs every condition clear for reset_holdoff_s (1 s by default): these tests
    # reset 10 ticks (0.2 s) after a fault; the hold-off itself is test_faults.py's
    params.setdefault("reset_holdoff_s", 0.1)
    # the monitor alone: no driver's latch to await (with a driver, test_faults.py)
    params.setdefault("expect_driver", False)
    start("safety_monitor", rate_hz=rate_hz, **params)
    f = Feeder(node, rate_hz)
    assert spin_until(node, lambda: node.count_subscribers("joint_states") >= 1, 20)
    f.run(until=lambda: f.states)  # the monitor's first evaluation has arrived
    for _ in range(5):  # a stall of this process longer than the stale limit trips it
        f.reset()
        f.run(10)
        if f.level() == "OK" and all(s.startswith("OK") for _, s in f.states[-10:]):
            return f
    pytest.fail(f"monitor not OK after warm-up: {f.states[-3:]}")


def _first_trip(f, level, since=0):
    return next((d for d in f.diags[since:] if d["level"] == level), None)


_STALE_PERIODS = 5


@pytest.mark.parametrize("fault, level, reason", [
    (dict(knee_q=np.array([np.nan, 0.5])), "DE_ENERGISE", "non_finite"),
    # joint states without the knees: their angles are unknown, as good as non-finite
    (dict(js_names=["right_hip", "left_hip"]), "DE_ENERGISE", "non_finite"),
    (dict(knee_q=np.array([2.9, 0.5])), "STOP_ASSIST", "out_of_range"),  # angle range
    (dict(torque=(400.0, 10.0)), "DE_ENERGISE", "over_torque"),  # limit 300 N m
    (dict(knee_qd=np.array([0.5, -12.0])), "DE_ENERGISE", "over_speed"),  # limit 10 rad/s
    (dict(current=(1.0, 55.0)), "DE_ENERGISE", "over_current"),  # limit 40 A
    (dict(joint_states=False), "STOP_ASSIST", "stale_input"),
    (dict(reference=False), "STOP_ASSIST", "stale_input"),
    (dict(command=False), "STOP_ASSIST", "stale_input"),
], ids=["non_finite", "no_knees", "out_of_range", "over_torque", "over_speed", "over_current",
        "stale_joint_states", "stale_phase", "stale_command"])
def test_monitor_trips_within_two_periods_and_latches(ros, fault, level, reason):
    node, start = ros
    silent = {"joint_states": "joint_states", "reference": "phase", "command": "command"}
    stale = next((silent[k] for k in fault if k in silent), None)
    # long enough a stale limit in the other cases that only the fault under test can trip
    f = _monitor_ready(node, start, stale_periods=_STALE_PERIODS if stale else 50)
    n_before, n_diag = len(f.sent), len(f.diags)
    # until the trip has come back (a busy host delays it; which sample it was made on, or
    # the age the monitor saw, is what is judged)
    f.run(until=lambda: _first_trip(f, level, n_diag), faulty=True, **fault)
    trip = _first_trip(f, level, n_diag)
    assert trip is not None, f.diags[-5:]
    assert reason in trip["reasons"].split(","), trip
    if stale:
        # the monitor's own measure: the silent input's age when it tripped, at most the
        # stale limit plus two periods
        assert stale in trip["stale"].split(","), trip
        assert float(trip["stale_age_s"]) <= (_STALE_PERIODS + 2) / f.rate, trip
    else:
        faulty_stamps = [s for s, bad in f.sent[n_before:] if bad]
        # tripped on the first or second faulty sample: within two control periods
        assert trip["joint_states_stamp"] in faulty_stamps[:2], (trip, faulty_stamps)
        res = f.call(Trigger, "safety/reset", Trigger.Request(), **fault)
        assert not res.success and "still active" in res.message and reason in res.message
    f.run(10)
    assert f.level() == level and reason in f.states[-1][1]  # latched, with its reason
    assert f.reset().success
    f.run(5)
    assert f.level() == "OK"


def test_monitor_dbm_trip(ros):
    node, start = ros
    f = _monitor_ready(node, start)
    n_diag = len(f.diags)
    req = _double_param("dbm_warn_m", 0.45)
    assert f.call(SetParameters, "/safety_monitor/set_parameters", req).results[0].successful
    n_before = len(f.sent)
    req = _double_param("dbm_margin_m", 0.4)
    assert f.call(SetParameters, "/safety_monitor/set_parameters", req).results[0].successful
    n_set = len(f.sent)  # joint states sent from here on are judged against the new margin
    f.run(until=lambda: _first_trip(f, "STOP_ASSIST", n_diag))
    trip = _first_trip(f, "STOP_ASSIST", n_diag)
    assert trip is not None and trip["reasons"] == "dbm_below_margin", f.diags[-3:]
    stamps = [s for s, _ in f.sent[n_before:]]
    # on the first or second joint state after the margin was set (or one in flight during it)
    assert trip["joint_states_stamp"] in stamps[:n_set - n_before + 2]
    assert float(trip["dbm_m"]) < 0.4


def test_monitor_diagnostics_on_change_and_each_period_not_every_evaluation(ros):
    """50 evaluations at 50 Hz (1 s) in OK: the DBM is sent for each, /diagnostics once a
    diagnostics_period_s (0.4 s here); a trip is sent at once, on its own evaluation."""
    node, start = ros
    dbm = []
    node.create_subscription(Float64, topics.DBM,
                             lambda m: dbm.append(m.data), 1000)
    f = _monitor_ready(node, start, diagnostics_period_s=0.4)
    n_dbm, n_diag, t0 = len(dbm), len(f.diags), time.monotonic()
    f.run(50)
    spin_until(node, lambda: False, 0.1)
    elapsed = time.monotonic() - t0
    assert len(dbm) - n_dbm >= 45  # an evaluation per joint state (a few may be in flight)
    # one per started 0.4 s period of the window, and at least one per whole period in it
    n = len(f.diags) - n_diag
    assert int(elapsed / 0.4) <= n <= int(elapsed / 0.4) + 1, (n, elapsed)
    n_before = len(f.sent)
    f.run(until=lambda: _first_trip(f, "DE_ENERGISE", n_diag), faulty=True,
          torque=(400.0, 10.0))
    trip = _first_trip(f, "DE_ENERGISE", n_diag)
    assert trip is not None and "over_torque" in trip["reasons"]
    faulty = [s for s, bad in f.sent[n_before:] if bad]
    assert trip["joint_states_stamp"] in faulty[:2]  # not held back to the next period


def test_gait_phase_start_stop_pause(ros):
    node, start = ros
    phase, refs = [], []
    node.create_subscription(Float64MultiArray, "gait/phase",
                             lambda m: phase.append(np.array(m.data)), 1000)
    node.create_subscription(JointTrajectory, "gait/reference", refs.append, 1000)
    start("gait_phase", rate_hz=100.0, autostart=False)
    assert spin_until(node, lambda: node.count_publishers("gait/phase") >= 1, 20)

    def quiet(duration_s=0.3):
        """Messages in flight when the service answered arrive in 0.1 s; then none."""
        spin_until(node, lambda: False, 0.1)
        n = len(phase)
        spin_until(node, lambda: False, duration_s)
        return len(phase) == n

    assert quiet() and not phase  # autostart false: nothing until started
    assert call(node, Trigger, "gait/start", Trigger.Request()).success
    assert spin_until(node, lambda: len(phase) >= 20, 10)
    assert call(node, SetBool, "gait/pause", SetBool.Request(data=True)).success
    assert quiet()
    k_paused = round(phase[-1][0] * 100.0)
    n = len(phase)
    assert call(node, SetBool, "gait/pause", SetBool.Request(data=False)).success
    assert spin_until(node, lambda: len(phase) >= n + 10, 10)
    assert round(phase[n][0] * 100.0) == k_paused + 1  # resumes where it paused
    assert call(node, Trigger, "gait/stop", Trigger.Request()).success
    assert quiet()
    n = len(phase)
    assert call(node, Trigger, "gait/start", Trigger.Request()).success
    assert spin_until(node, lambda: len(phase) >= n + 5, 10)
    data = np.array(phase)
    # ticks 0, 1, 2, ... through the pause; after stop and start from 0 again
    assert_allclose(data[:n, 0] * 100.0, np.arange(n), rtol=0, atol=1e-6)
    assert_allclose(data[n:, 0] * 100.0, np.arange(len(data) - n), rtol=0, atol=1e-6)
    assert_allclose(data[:, 1], data[:, 0], rtol=0, atol=1e-12)  # all within the first cycle
    assert_allclose(data[:, 2], data[:, 1] / 8.0, rtol=0, atol=1e-12)
    # the phase's stance and contact, and each reference point, are the core's at its time
    gait = load_gait("config/gait_reduced.yaml")
    g = evaluate_gait(gait, data[:, 1])
    assert_allclose(data[:, 3], g.stance_right.astype(float), rtol=0, atol=0)
    assert_allclose(data[:, 4], [CONTACT_PHASES.index(str(c)) for c in g.contact], rtol=0,
                    atol=0)
    assert spin_until(node, lambda: len(refs) >= len(phase), 5)
    t_ref = np.array([m.points[0].time_from_start.sec + m.points[0].time_from_start.nanosec
                      * 1e-9 for m in refs])
    g = evaluate_gait(gait, t_ref)
    assert all(list(m.joint_names) == list(JOINTS) for m in refs)
    for field, want in (("positions", g.q), ("velocities", g.qd), ("accelerations", g.qdd)):
        got = np.array([getattr(m.points[0], field) for m in refs])
        assert_allclose(got, want, rtol=0, atol=1e-12, err_msg=field)
    stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in refs])
    assert np.all(np.diff(stamps) > 0) and abs(stamps[-1] - time.time()) < 60  # wall clock


def _design_yaml(**changes):
    mapping = yaml.safe_load(Path("config/mechanism_paper.yaml").read_text())
    mapping.update(changes)
    return yaml.safe_dump(mapping, sort_keys=False)


def test_dynamics_takes_up_a_published_design_without_restart(ros):
    node, start = ros
    body, gait = load_body("config/body.yaml"), load_gait("config/gait_reduced.yaml")
    t_probe = np.array([0.4, 2.0, 5.2])  # right stance (two) and left stance

    def expected(text):
        design = fb.from_mapping(yaml.safe_load(text))
        # the brace worn is the start-up mechanism's; the design changes the transmission
        a = analyze_gait(_worn(fb.load_mechanism("config/mechanism_paper.yaml"), body), gait,
                         design, t=t_probe)
        return np.column_stack([a.knees[side].mechanism.pinion_torque_nm
                                for side in ("right", "left")])
    design_a = _design_yaml(mounting_angle_deg=37.0)
    design_b = _design_yaml(mounting_angle_deg=34.5)
    design_bad = _design_yaml(mounting_angle_deg=60.0)  # rocker past its 90 deg dead point
    paper = expected(Path("config/mechanism_paper.yaml").read_text())
    exp_a, exp_b = expected(design_a), expected(design_b)
    # distinguishable far beyond the 1e-9 comparison
    assert np.min(np.abs(exp_a - paper)) > 1e-4 and np.min(np.abs(exp_b - exp_a)) > 1e-4

    out = []
    node.create_subscription(Float64MultiArray, "dynamics/output",
                             lambda m: out.append(np.array(m.data)), 1000)
    qos = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pub_design = node.create_publisher(String, DESIGN_TOPIC, qos)
    pub_design.publish(String(data=design_a))  # before the node exists: a late joiner
    pub_ref = node.create_publisher(JointTrajectory, "gait/reference", 10)
    start("dynamics_node", rate_hz=25.0)
    assert spin_until(node, lambda: node.count_subscribers("gait/reference") >= 1, 20)

    def pinion_at_probes():
        """Send the three probe phases until all three come back; their pinion torques."""
        got = {}
        for _ in range(100):
            for t in t_probe:
                g = evaluate_gait(gait, float(t))
                pub_ref.publish(reference_msg(JOINTS, float(t), g.q[0], g.qd[0], g.qdd[0]))
            n = len(out)
            spin_until(node, lambda: len(out) >= n + 3, 0.2)
            got = {round(o[0] * 25): o[5:7] for o in out[n:]}
            if len(got) == 3:
                return np.array([got[round(t * 25)] for t in t_probe])
        pytest.fail(f"dynamics answered {len(got)} of 3 probe phases")

    def until_taken(exp):
        for _ in range(50):
            got = pinion_at_probes()
            if np.allclose(got, exp, rtol=0, atol=1e-9):
                return got
        return got

    assert_allclose(until_taken(exp_a), exp_a, rtol=0, atol=1e-9)  # the design at start-up
    pub_design.publish(String(data=design_b))
    assert_allclose(until_taken(exp_b), exp_b, rtol=0, atol=1e-9)  # taken up while running
    pub_design.publish(String(data=design_bad))
    spin_until(node, lambda: False, 0.5)
    assert_allclose(pinion_at_probes(), exp_b, rtol=0, atol=1e-9)  # refused, B kept
    # every output was one of the designs (the paper's until A arrived), never a mixture
    rows = {round(t * 25): i for i, t in enumerate(t_probe)}
    for o in out:
        i = rows[round(o[0] * 25)]
        assert any(np.allclose(o[5:7], e[i], rtol=0, atol=1e-9)
                   for e in (paper, exp_a, exp_b)), o


def test_dynamics_pd_feedback_on_measured_knees_and_its_subscription(ros):
    """kp/kd act on the measured knees (hand calculation over the core's feed-forward); the
    joint_states subscription exists only while feedback is on (set at run time)."""
    node, start = ros
    gait = load_gait("config/gait_reduced.yaml")
    t_probe = np.array([0.4, 2.0, 5.2])
    mech = fb.load_mechanism("config/mechanism_paper.yaml")
    a = analyze_gait(_worn(mech), gait, mech, t=t_probe)
    ff = np.column_stack([a.knees[s].knee_torque_nm for s in ("right", "left")])
    g = evaluate_gait(gait, t_probe)
    knees = [JOINTS.index("right_knee"), JOINTS.index("left_knee")]
    dq, dqd = np.array([0.05, -0.03]), np.array([-0.4, 0.25])  # measured = reference + these
    kp, kd = 120.0, 7.5
    out = []
    node.create_subscription(Float64MultiArray, "dynamics/output",
                             lambda m: out.append(np.array(m.data)), 1000)
    pub_ref = node.create_publisher(JointTrajectory, "gait/reference", 10)
    pub_js = node.create_publisher(JointState, "joint_states", 10)
    start("dynamics_node", rate_hz=25.0)
    assert spin_until(node, lambda: node.count_subscribers("gait/reference") >= 1, 20)
    # feed-forward by default: the measured knees are not read at all
    spin_until(node, lambda: False, 0.3)  # time for a subscription to be discovered
    assert node.count_subscribers("joint_states") == 0

    def commands():
        """Each probe phase with its measured knees until all three answer: cmd (3, 2)."""
        for _ in range(100):
            n = len(out)
            for i, t in enumerate(t_probe):
                pub_js.publish(joint_state(KNEE_NAMES, g.q[i, knees] + dq,
                                           g.qd[i, knees] + dqd, [0.0, 0.0]))
                spin_until(node, lambda: False, 0.02)  # the state before its reference
                pub_ref.publish(reference_msg(JOINTS, float(t), g.q[i], g.qd[i], g.qdd[i]))
            spin_until(node, lambda: len(out) >= n + 3, 0.3)
            got = {round(o[0] * 25): o[3:5] for o in out[n:]}
            if len(got) == 3:
                return np.array([got[round(t * 25)] for t in t_probe])
        pytest.fail("dynamics did not answer the probe phases")

    for name, value in (("kp_nm_per_rad", kp), ("kd_nm_s_per_rad", kd)):
        assert set_param(node, "dynamics", name, value).successful
    assert spin_until(node, lambda: node.count_subscribers("joint_states") == 1, 10)
    expected = ff + kp * (-dq) + kd * (-dqd)  # tau = ff + kp (q_ref - q) + kd (qd_ref - qd)
    for _ in range(20):  # the first states may still be in flight when the subscription opens
        got = commands()
        if np.allclose(got, expected, rtol=0, atol=1e-9):
            break
    assert_allclose(got, expected, rtol=0, atol=1e-9)
    for name in ("kp_nm_per_rad", "kd_nm_s_per_rad"):
        assert set_param(node, "dynamics", name, 0.0).successful
    assert spin_until(node, lambda: node.count_subscribers("joint_states") == 0, 10)
    assert_allclose(commands(), ff, rtol=0, atol=1e-9)  # back to the feed-forward alone


def test_bad_parameters_refused(ros):
    node, start = ros
    start("safety_monitor", rate_hz=50.0)
    r = set_param(node, "safety_monitor", "dbm_margin_m", 0.9)
    assert not r.successful and "range" in r.reason
    r = set_param(node, "safety_monitor", "dbm_warn_m", 0.001)  # below the stop margin
    assert not r.successful and "dbm_warn_m" in r.reason
    r = set_param(node, "safety_monitor", "knee_torque_limit_nm", 1000.0)
    assert not r.successful  # read-only limit
    p = start("dynamics_node", assist_level=1.5)
    assert p.wait(timeout=20) != 0
    assert "assist_level" in p.stderr.read()


def test_driver_watchdog_holds_and_latches(ros):
    """Before issue 15 the watchdog zeroed the torque and cleared itself when commands came
    back. Now (items 4 and 6 of issue 15) a stale command latches and the driver holds the knee
    at the angle of the fault instead of following any command: the applied torque is the
    hold's, not the command's, until a reset."""
    node, start = ros
    js = []
    status = []
    node.create_subscription(JointState, "joint_states", lambda m: js.append(m), 100)
    node.create_subscription(Float64MultiArray, "driver/status",
                             lambda m: status.append(np.array(m.data)), 100)
    start("sim_driver", rate_hz=100.0, command_writer="test_probe",
          reference_writer="test_probe", monitor_writer="test_probe", autostart=True)
    f = Feeder(node, 100.0)
    f.pub_js = node.create_publisher(JointState, "unused_joint_states", 10)
    pub_hb = node.create_publisher(DiagnosticStatus, "safety/state", 10)
    hb = HeartbeatWriter()
    assert spin_until(node, lambda: node.count_subscribers("knee/command") >= 1, 20)
    mode = DRIVER_STATUS_LABELS.index("mode")
    diag = []
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: diag.extend(
        (st.message, {kv.key: kv.value for kv in st.values}) for st in m.status), 100)

    def run(n, **kw):
        for _ in range(n):
            pub_hb.publish(hb.write(0, (), False, 0))
            f.run(1, **kw)
    for _ in range(500):  # until the driver steps (its subscriptions matched)
        run(1)
        if status and status[-1][mode] == 0.0:
            break
    run(50)
    assert status and status[-1][0] == 0.0 and status[-1][mode] == 0.0, diag[-3:]  # ASSIST
    assert_allclose(js[-1].effort[:2], [10.0, 10.0])  # the command, applied
    run(25, command=False)  # the limit is 15 periods (150 ms at 100 Hz)
    assert status[-1][0] == 1.0 and status[-1][mode] == 2.0, diag[-3:]  # stale, HOLD
    # the driver's own measure: the command's age when it tripped, within 20 periods
    age = next(d["stale_command"] for _, d in diag if "stale_command" in d)
    assert 0.15 < float(age.split()[0]) <= 0.2, age
    held = np.array(js[-1].effort[:2])
    assert np.all(np.abs(held - 10.0) > 1e-6)  # no longer the command
    run(5)
    assert status[-1][0] == 1.0 and status[-1][mode] == 2.0  # latched: commands back, no
    assert np.all(np.abs(np.array(js[-1].effort[:2]) - 10.0) > 1e-6)  # assist


@pytest.mark.parametrize("pd", [False, True], ids=["feed_forward", "pd_feedback"])
def test_multi_process_bringup_measures_every_sample_without_safety_events(ros, tmp_path, pd):
    """One 8 s cycle at 100 Hz, one process per node: the gait starts only once every hop is
    matched, so no tick is lost and no input looks stale at start-up. With PD feedback the
    dynamics node also reads joint_states, and the start waits for that match too."""
    node, _ = ros
    env = dict(os.environ, PYTHONPATH=str(Path.cwd()) + os.pathsep
               + os.environ.get("PYTHONPATH", ""))
    params = yaml.safe_load(Path(PARAMS).read_text())
    if pd:
        params["dynamics"]["ros__parameters"].update(kp_nm_per_rad=50.0, kd_nm_s_per_rad=2.0)
    params_file = tmp_path / "controller.yaml"
    params_file.write_text(yaml.safe_dump(params))
    # the clock on the plant, as this test was written for (bringup's default is now the
    # estimator on the simulated wearer, ~4 ms a tick more in the driver; test_bringup_phase)
    proc = subprocess.run([sys.executable, "-m", "orthosis_ros.commands.cli", "bringup", "--mode", "multi",
                           "--cycles", "1", "--paper-clock", "--params-file", str(params_file)], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    ticks = re.search(r"(\d+)/(\d+) phase ticks, (\d+) measured samples", proc.stdout)
    assert ticks is not None, proc.stdout
    assert [int(x) for x in ticks.groups()] == [800, 800, 800], proc.stdout + proc.stderr
    events = re.search(r"safety events: (\d+)", proc.stdout)
    assert events is not None and int(events.group(1)) == 0, proc.stdout + proc.stderr


def test_driver_steps_a_tick_whose_command_overtook_its_reference(ros):
    """In multi-process mode the command (dynamics' writer) can reach the driver before the
    reference it answers (gait_phase's writer): the tick is stepped on that command, once,
    when the reference comes; a command that never comes is stepped over by the next tick."""
    from rclpy.parameter import Parameter

    from orthosis_ros.nodes.sim_driver import SimDriver
    drv = SimDriver(parameter_overrides=[Parameter("autostart", value=True),
                                         Parameter("gait_file", value=CROUCH_GAIT)])
    try:
        stepped = []
        drv._advance = lambda t, stamp: stepped.append((round(t * 100), stamp.nanosec))
        gait = load_gait("config/gait_reduced.yaml")

        def ref(k):  # serialized, as its raw subscription delivers it
            g = evaluate_gait(gait, k / 100.0)
            m = reference_msg(JOINTS, k / 100.0, g.q[0], g.qd[0], g.qdd[0])
            m.header.stamp.nanosec = 1000 + k
            return serialize_message(m)

        def cmd(k):
            m = joint_state(KNEE_NAMES, [0.5, 0.5], [0.0, 0.0], [1.0, 1.0])
            m.header.stamp.nanosec = 1000 + k
            return serialize_message(m)
        drv._on_reference(ref(0))
        drv._on_command(cmd(0))  # the usual order
        drv._on_command(cmd(1))  # overtook reference 1
        assert stepped == [(0, 1000)]
        drv._on_reference(ref(1))
        assert stepped == [(0, 1000), (1, 1001)]
        drv._on_reference(ref(2))  # no command for tick 2 ...
        drv._on_command(cmd(3))  # ... and tick 3's overtook its reference
        assert stepped == [(0, 1000), (1, 1001), (2, 1002)]
        drv._on_reference(ref(3))
        assert stepped == [(0, 1000), (1, 1001), (2, 1002), (3, 1003)]
    finally:
        drv.destroy_node()


def test_driver_takes_up_a_published_design(ros):
    """The driver's four-bar follows mechanism_design (transient local: published
    before the driver exists): its pinion ratio is the core's for the new design, so the pinion
    torque limit caps the knee torque through it; a design that does not assemble is refused."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from orthosis_ros.nodes.sim_driver import SimDriver
    node, _ = ros
    body, gait = load_body("config/body.yaml"), load_gait("config/gait_reduced.yaml")
    design = _design_yaml(mounting_angle_deg=37.0)
    qos = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pub_design = node.create_publisher(String, DESIGN_TOPIC, qos)
    pub_design.publish(String(data=design))
    drv = SimDriver(parameter_overrides=[Parameter("autostart", value=True),
                                         Parameter("rate_hz", value=100.0),
                                         Parameter("gait_file", value=CROUCH_GAIT)])
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    executor.add_node(drv)
    try:
        paper = drv.table.dknee_dpinion.copy()
        end = time.monotonic() + 10.0
        while time.monotonic() < end and np.array_equal(drv.table.dknee_dpinion, paper):
            executor.spin_once(timeout_sec=0.05)
        t = np.arange(800) / 100.0
        a = analyze_gait(body, gait, fb.from_mapping(yaml.safe_load(design)), t=t)
        want = np.column_stack([a.knees[s].mechanism.dknee_dpinion for s in ("right", "left")])
        assert np.max(np.abs(want - paper)) > 1e-3  # distinguishable from the paper's
        assert_allclose(drv.table.dknee_dpinion, want, rtol=0, atol=1e-12)
        # a command over the pinion cap (under the 300 N m knee limit, so not itself a fault):
        # the knee torque is the pinion cap through the new ratio. The cap keeps a 5 % margin
        # below the current limit (issue 15: the current trips at its limit, so a clamp at
        # exactly 40 A would trip it): 19 N m, not 20.
        k = 200  # right stance
        stepped = []
        drv.pub_js.publish = stepped.append
        now = time.monotonic()
        drv.guard.heartbeat(now, 1, 0)  # armed by an OK heartbeat
        drv.guard.command(now, [299.0, 299.0])
        drv._advance(k / 100.0, node.get_clock().now().to_msg())
        cap = drv.guard.config.pinion_cap_nm
        assert cap == min(drv.motor.torque_limit_nm,
                          0.95 * drv.motor.current_limit_a * drv.motor.torque_constant_nm_per_a)
        assert np.all(cap / np.abs(want[k]) < 299.0)  # the pinion cap binds here
        effort = deserialize_message(stepped[-1], JointState).effort  # sent as CDR bytes
        assert_allclose(effort[:2], cap / np.abs(want[k]), rtol=1e-12)
        # far over the knee limit: refused as invalid, and held within the cap
        drv.guard.command(time.monotonic(), [1e4, 1e4])
        drv._advance((k + 1) / 100.0, node.get_clock().now().to_msg())
        assert "invalid_command" in drv.guard.latched
        effort = deserialize_message(stepped[-1], JointState).effort
        assert np.all(np.abs(effort[:2]) <= cap / np.abs(want[k + 1]) + 1e-9)
        assert np.all(np.abs(np.array(effort[:2]) - 1e4) > 1.0)
        pub_design.publish(String(data=_design_yaml(mounting_angle_deg=60.0)))  # no assembly
        end = time.monotonic() + 0.8
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        assert_allclose(drv.table.dknee_dpinion, want, rtol=0, atol=1e-12)  # refused, kept
    finally:
        executor.remove_node(drv)
        executor.remove_node(node)
        drv.destroy_node()
