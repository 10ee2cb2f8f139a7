"""Fault injection from outside (issue 15, item 12), at 100 and 500 Hz.

The four nodes run as their own processes, as ``orthosis bringup --mode multi`` starts them,
with a run token. The injectors are outside every node: foreign rclpy processes (a second
``knee/command`` writer that copies the real commands' token and stamps, a foreign ``OK``
heartbeat), SIGSTOP/SIGCONT/SIGKILL of node processes, a params file (a current-sensor
offset), and a parameter set through the node's service. What is judged is what the driver
reports: ``driver/status`` (mode, latch, applied knee and pinion torque, once per plant step)
and its ``/diagnostics`` status (the latched reasons, what it saw, and for a stale input its age
when it tripped, the driver's own measure).

Times to the safe state are judged in the driver's own measure where it has one (a stale
input's age at the trip); for message faults the guard trips in the callback of the message
itself (test_driver_guard.py), and the per-fault times in periods are bench_faults.py's.
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from orthosis_ros.ros.run_graph import NODE_MODULES  # noqa: E402
from orthosis_ros.ros.run_session import stop_process_groups  # noqa: E402
from orthosis_ros.control.driver_guard import GuardMode, stale_limit_s  # noqa: E402
from orthosis_ros.control.safety import SafetyLimits, SafetyLogic  # noqa: E402
from orthosis_ros.ros.heartbeat import state_text  # noqa: E402
from orthosis_ros.ros.msg_conv import DRIVER_STATUS_LABELS as L  # noqa: E402
from test_nodes import call, ros, spin_until  # noqa: E402,F401

REPO = Path(__file__).resolve().parents[1]
PARAMS = REPO / "config" / "controller.yaml"
TOKEN = "run-faulttest0001"
MODE, LATCHED = L.index("mode"), L.index("latched")
DEVICE = [L.index("device_right_nm"), L.index("device_left_nm")]
PINION = [L.index("pinion_right_nm"), L.index("pinion_left_nm")]
CURRENT = [L.index("current_right_a"), L.index("current_left_a")]
CAP = [L.index("knee_cap_right_nm"), L.index("knee_cap_left_nm")]

#: a foreign writer of knee/command: copies the token (frame_id) and stamp of the real commands
#: and sends 10 times the 300 N m limit, as a hostile tester would
FOREIGN_COMMAND = r"""
import sys, rclpy
from sensor_msgs.msg import JointState
rclpy.init()
n = rclpy.create_node("intruder")
pub = n.create_publisher(JointState, "knee/command", 10)
def copy(m):
    m.effort = [3000.0, 3000.0]
    pub.publish(m)
n.create_subscription(JointState, "knee/command", lambda m: None if m.effort and
                      m.effort[0] == 3000.0 else copy(m), 10)
while rclpy.ok():
    rclpy.spin_once(n, timeout_sec=0.1)
"""

#: a foreign heartbeat: OK, copying the monitor's token, a sequence and reset count far ahead
FOREIGN_OK = r"""
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
rclpy.init()
n = rclpy.create_node("intruder")
pub = n.create_publisher(DiagnosticStatus, "safety/state", 10)
def copy(m):
    kv = {v.key: v for v in m.values}
    if kv["seq"].value.startswith("9999"):
        return
    m.level, m.message = DiagnosticStatus.OK, "OK"
    kv["seq"].value = "9999" + kv["seq"].value
    kv["level"].value, kv["reasons"].value, kv["latched"].value = "0", "", "0"
    kv["reset_count"].value = "99"
    pub.publish(m)
n.create_subscription(DiagnosticStatus, "safety/state", copy, 10)
while rclpy.ok():
    rclpy.spin_once(n, timeout_sec=0.1)
"""


class System:
    """The four nodes (one process each) and what the probe sees of the driver."""

    def __init__(self, node, rate_hz, tmp_path, driver_params=None, cycles=0):
        self.node, self.rate = node, rate_hz
        self.tmp_path = tmp_path
        self.procs = {}
        self.status, self.diag, self.states = [], [], []
        node.create_subscription(Float64MultiArray, "driver/status",
                                 lambda m: self.status.append(np.array(m.data)), 1000)
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 100)
        node.create_subscription(DiagnosticStatus, "safety/state",
                                 lambda m: self.states.append(state_text(m)), 1000)
        params = yaml.safe_load(PARAMS.read_text())
        params["sim_driver"]["ros__parameters"].update(driver_params or {})
        self.params_file = tmp_path / "controller.yaml"
        self.params_file.write_text(yaml.safe_dump(params))
        common = dict(rate_hz=rate_hz, cycle_time_s=8.0, run_token=TOKEN)
        self.overrides = {
            "gait_phase": dict(common, cycles=cycles, autostart=False),
            "dynamics": dict(common),
            "safety_monitor": dict(common, autostart=True),
            "sim_driver": dict(common, autostart=True),
        }
        for name in NODE_MODULES:
            self.start(name)

    def start(self, name):
        cmd = [sys.executable, "-m", NODE_MODULES[name], "--ros-args", "--params-file",
               str(self.params_file)]
        for k, v in self.overrides[name].items():
            cmd += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
        log = open(self.tmp_path / f"{name}.log", "a")
        self.procs[name] = subprocess.Popen(cmd, start_new_session=True, stdout=log,
                                            stderr=subprocess.STDOUT)
        return self.procs[name]

    def _on_diag(self, msg):
        for st in msg.status:
            if st.name == "orthosis/sim_driver":
                self.diag.append((st.message, {kv.key: kv.value for kv in st.values}))

    def spin(self, seconds):
        spin_until(self.node, lambda: False, seconds)

    def mode(self):
        return GuardMode(int(self.status[-1][MODE])) if self.status else None

    def latched(self):
        return self.diag[-1][1]["latched"].split(",") if self.diag else []

    def settle(self):
        """Until the driver's status shows the latch its diagnostics reported (the status
        comes with the next plant step)."""
        self.spin(0.3)

    def go(self, accept=None):
        """Start the gait and wait until the driver assists (or ``accept()`` holds)."""
        assert spin_until(self.node, lambda: self.node.count_subscribers("gait/reference") >= 3
                          and self.node.count_publishers("safety/state") >= 1, 60)
        self.spin(1.0)  # the nodes' own matches
        res = call(self.node, Trigger, "gait/start", Trigger.Request(), timeout_s=30)
        assert res.success
        for _ in range(4):
            n = len(self.status)
            # half a second of assist before the injection
            if spin_until(self.node, lambda: (accept is not None and accept()) or (
                    accept is None and self.mode() == GuardMode.ASSIST and len(
                        self.status) > n + self.rate * 0.5 and all(
                        x[MODE] == 0.0 for x in self.status[-int(self.rate * 0.5):])), 10):
                return
            # a false trip of the start-up on this shared machine (stalls over the stale
            # limit under a load of 15-20 on 2 cores): reset after the hold-off, as a user
            # would, and say so
            print(f"go: not assisting ({self.why()}); reset", file=sys.stderr)
            self.spin(1.2)
            call(self.node, Trigger, "safety/reset", Trigger.Request())
        raise AssertionError(f"the driver never assisted: {self.why()}")

    def why(self) -> str:
        """The driver's last diagnostics, in one line (what it latched and saw)."""
        return "; ".join(f"{k}={v}" for k, v in self.diag[-1][1].items()) if self.diag else ""

    def foreign(self, source):
        p = subprocess.Popen([sys.executable, "-c", source], start_new_session=True)
        self.procs[f"foreign{len(self.procs)}"] = p
        return p

    def assert_limits(self, since=0):
        """No applied torque over a limit: the knee's 300 N m and the present ratio's cap, the
        pinion's 19 N m cap, the current under its 40 A limit."""
        s = np.array(self.status[since:])
        assert np.all(np.abs(s[:, DEVICE]) <= np.minimum(300.0, s[:, CAP]) + 1e-9)
        assert np.all(np.abs(s[:, PINION]) <= 19.0 + 1e-9)
        assert np.all(np.abs(s[:, CURRENT]) < 40.0)


@pytest.fixture
def system(ros, tmp_path):
    node, _ = ros
    made = []

    def make(rate_hz, **kw):
        s = System(node, rate_hz, tmp_path, **kw)
        made.append(s)
        return s
    yield make
    for s in made:
        for p in s.procs.values():  # a stopped process does not take SIGINT
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGCONT)
        stop_process_groups(list(s.procs.values()))


RATES = pytest.mark.parametrize("rate_hz", [100.0, 500.0])


@RATES
def test_foreign_command_copying_token_and_stamp_trips_holds_and_is_named(system, rate_hz):
    s = system(rate_hz)
    s.go()
    n0 = len(s.status)
    s.foreign(FOREIGN_COMMAND)
    assert spin_until(s.node, lambda: "foreign_writer" in s.latched(), 30), s.diag[-3:]
    # named: by node once its participant's names are discovered (by GID until then; the
    # driver's check renews what it saw every 20 ms, its diagnostics go out once a second)
    assert spin_until(s.node, lambda: any("/intruder" in d.get("foreign_writer", "")
                                          for _, d in s.diag), 5), s.why()
    detail = next(d["foreign_writer"] for _, d in s.diag if "/intruder" in
                  d.get("foreign_writer", ""))
    assert "knee/command" in detail and "gid" in detail
    s.settle()
    n_trip = len(s.status)
    s.spin(1.0)
    assert s.mode() in (GuardMode.HOLD, GuardMode.RELEASED)
    s.assert_limits(n0)
    # held: the applied torque does not follow the 3000 N m commands (it is not at the cap)
    after = np.array(s.status[n_trip:])
    assert np.all(np.abs(after[:, DEVICE]) < after[:, CAP] - 1.0)


@RATES
def test_monitor_stopped_holds_within_twenty_periods_and_stays_latched(system, rate_hz):
    s = system(rate_hz)
    s.go()
    n0 = len(s.status)
    os.killpg(s.procs["safety_monitor"].pid, signal.SIGSTOP)
    assert spin_until(s.node, lambda: "heartbeat_lost" in s.latched(), 20), s.diag[-3:]
    age = float(next(d["heartbeat_lost"] for _, d in s.diag if "heartbeat_lost" in d).split()[0])
    limit = stale_limit_s(rate_hz)
    assert 0.02 <= limit < age <= 20 / rate_hz, age  # never under 20 ms, within 20 periods
    s.settle()
    assert s.mode() in (GuardMode.HOLD, GuardMode.RELEASED)
    os.killpg(s.procs["safety_monitor"].pid, signal.SIGCONT)
    s.spin(1.5)
    assert s.mode() in (GuardMode.HOLD, GuardMode.RELEASED), "re-energised after SIGCONT"
    assert "heartbeat_lost" in s.latched()
    s.assert_limits(n0)


@pytest.mark.parametrize("driver_paused", [False, True], ids=["driver_running",
                                                           "driver_paused"])
def test_monitor_killed_and_restarted_starts_tripped_and_resets_after_hold_off(system,
                                                                             driver_paused):
    """SIGKILL the monitor, start a new one: from its first heartbeat it says STOP_ASSIST
    (``awaiting_driver`` until it has the driver's status, then ``driver_latched``), never
    OK. With the driver SIGSTOPped while the monitor restarts, the new monitor can neither
    discover the driver nor hear its status; a monitor that learnt of the driver from the
    graph (before ``expect_driver``) said OK for as long as that lasted, and this case failed
    every time."""
    s = system(100.0)
    s.go()
    os.killpg(s.procs["safety_monitor"].pid, signal.SIGKILL)
    s.procs["safety_monitor"].wait()
    assert spin_until(s.node, lambda: "heartbeat_lost" in s.latched(), 20)
    driver = s.procs["sim_driver"]
    if driver_paused:
        os.killpg(driver.pid, signal.SIGSTOP)
    n_states = len(s.states)
    s.start("safety_monitor")
    assert spin_until(s.node, lambda: len(s.states) > n_states + 20, 60)
    if driver_paused:
        new = s.states[n_states:]
        # the probe hears the new monitor from its first heartbeats; every one says it awaits
        assert all(x == "STOP_ASSIST:awaiting_driver" for x in new), new[:10]
        os.killpg(driver.pid, signal.SIGCONT)
        n_cont = len(s.states)
        assert spin_until(s.node, lambda: any("awaiting_driver" not in x
                                              for x in s.states[n_cont:]), 30), s.states[-3:]
        s.spin(0.5)
        # once it knows the driver: still tripped (the driver's latch, or the monitor's own
        # trips on what the continued driver sent), never OK or WARN
        new = s.states[n_states:]
        assert all(x.startswith(("STOP_ASSIST", "DE_ENERGISE")) for x in new), \
            [x for x in new if not x.startswith(("STOP_ASSIST", "DE_ENERGISE"))][:5]
    else:
        # the new monitor learns the driver's latch from its status (how soon depends on
        # discovery, not on a fixed count of heartbeats)
        assert spin_until(s.node, lambda: "STOP_ASSIST:driver_latched" in s.states[n_states:],
                          30), s.states[-3:]
        s.spin(0.3)
        new = s.states[n_states:]
        # tripped from the first heartbeat: awaiting the driver, then the driver's latch; later
        # heartbeats may add the monitor's own trips on what the driver sends (the wearer walks
        # on with the knee held), but none is ever OK or WARN
        assert new[0] in ("STOP_ASSIST:awaiting_driver", "STOP_ASSIST:driver_latched"), new[:5]
        assert all(x.startswith(("STOP_ASSIST", "DE_ENERGISE")) for x in new), \
            [x for x in new if not x.startswith(("STOP_ASSIST", "DE_ENERGISE"))][:5]
        k = next(i for i, x in enumerate(new) if x == "STOP_ASSIST:driver_latched")
        assert all(x == "STOP_ASSIST:awaiting_driver" for x in new[:k]), new[:k][:10]
    assert s.mode() in (GuardMode.HOLD, GuardMode.RELEASED)
    # a reset is answered with its reason: in the simulation the wearer walks on with the
    # knee held, so the DBM is under its margin and the reset refused (the reset path itself:
    # test_driver_guard.py and test_nodes.py)
    # the killed monitor's writer stays in the graph until its participant's lease runs out
    # (Fast DDS: 20 s by default); until then the driver sees two writers on safety/state, a
    # foreign_writer condition, and refuses any reset. Reset once the graph has only the new one.
    assert spin_until(s.node, lambda: s.node.count_publishers("safety/state") == 1, 45)
    s.spin(1.2)
    res = call(s.node, Trigger, "safety/reset", Trigger.Request())
    if not res.success:
        assert res.message.startswith("refused:"), res.message
        s.spin(0.5)
        assert s.mode() != GuardMode.ASSIST
    else:  # accepted: only after the driver's own hold-off, then it may assist again
        assert spin_until(s.node, lambda: s.mode() == GuardMode.ASSIST, 10), s.why()


def test_foreign_ok_heartbeat_never_re_energises(system):
    s = system(100.0)
    s.go()
    os.killpg(s.procs["safety_monitor"].pid, signal.SIGSTOP)
    assert spin_until(s.node, lambda: "heartbeat_lost" in s.latched(), 20)
    os.killpg(s.procs["safety_monitor"].pid, signal.SIGCONT)
    s.foreign(FOREIGN_OK)
    assert spin_until(s.node, lambda: "foreign_writer" in s.latched(), 30), s.diag[-3:]
    s.settle()
    n = len(s.status)
    s.spin(2.0)
    modes = {GuardMode(int(x[MODE])) for x in s.status[n:]}
    assert GuardMode.ASSIST not in modes and all(x[LATCHED] == 1.0 for x in s.status[n:])


@RATES
def test_dynamics_stopped_then_continued_applies_no_stale_assist(system, rate_hz):
    s = system(rate_hz)
    s.go()
    n0 = len(s.status)
    os.killpg(s.procs["dynamics"].pid, signal.SIGSTOP)
    assert spin_until(s.node, lambda: "stale_command" in s.latched(), 20), s.diag[-3:]
    age = float(next(d["stale_command"] for _, d in s.diag if "stale_command" in d).split()[0])
    assert 0.02 <= stale_limit_s(rate_hz) < age <= 20 / rate_hz, age
    s.settle()
    os.killpg(s.procs["dynamics"].pid, signal.SIGCONT)
    n = len(s.status)
    s.spin(1.0)
    assert all(GuardMode(int(x[MODE])) != GuardMode.ASSIST for x in s.status[n:])
    s.assert_limits(n0)


@RATES
def test_over_current_from_a_params_file_de_energises_at_once(system, rate_hz):
    """A current sensor reading 25 A high (a params file): at 7.5 N m of pinion torque the
    reading reaches the 40 A limit; the driver de-energises at once and stays off."""
    s = system(rate_hz, driver_params={"fault_current_offset_a": 25.0})
    s.go(accept=lambda: "over_current" in s.latched())
    assert "over_current" in s.latched(), s.why()
    s.settle()
    k = next(i for i, x in enumerate(s.status) if np.abs(x[CURRENT]).max() >= 40.0)
    s.spin(0.5)
    after = np.array(s.status[k + 1:])
    assert np.all(after[:, MODE] == float(GuardMode.OFF)) and np.all(after[:, DEVICE] == 0.0)


def test_stuck_encoder_set_from_outside_de_energises(system):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    s = system(100.0)
    s.go()
    req = SetParameters.Request(parameters=[Parameter(name="fault_encoder_stuck", value=(
        ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=True)))])
    n = len(s.status)
    assert call(s.node, SetParameters, "/sim_driver/set_parameters", req).results[0].successful
    n_set = len(s.status)  # the set is in force before its answer comes
    assert spin_until(s.node, lambda: "encoder_stuck" in s.latched(), 10), s.diag[-3:]
    k = next((i for i in range(n, len(s.status)) if s.status[i][MODE] == float(GuardMode.OFF)),
             None)
    # within 10 plant steps of the set's answer (5 of them to see it stuck: the driver's own
    # count in what it saw)
    assert k is not None and k - n_set <= 10, (k, n, n_set, s.why())
    # the driver's detail counts on while the encoder stays stuck (refreshed each step): 5 when
    # it tripped, more by the time its diagnostics are read on a loaded machine
    import re
    m = re.search(r"unchanged for (\d+) steps while the reference moves", s.why())
    assert m and int(m.group(1)) >= 5, s.why()


def test_finite_gait_ends_as_a_state_and_the_gait_node_exits_0(system, tmp_path):
    s = system(100.0, cycles=1)
    s.overrides["gait_phase"].update(exit_when_finished=True, finish_linger_s=1.0)
    s.procs["gait_phase"].send_signal(signal.SIGINT)
    s.procs["gait_phase"].wait(timeout=20)
    s.start("gait_phase")
    s.go()
    assert s.procs["gait_phase"].wait(timeout=40) == 0
    # the hold ramps to zero over 0.5 s of double support (the gait ends in it)
    spin_until(s.node, lambda: s.mode() == GuardMode.RELEASED, 5.0)
    modes = [int(x[MODE]) for x in s.status]
    assert s.mode() == GuardMode.RELEASED, (s.why(), modes[-50:])  # assist off, ramped
    assert s.latched() == [""], s.diag[-3:]  # nothing latched: not a fault
    # no trip at the end (the start-up state of a monitor that has not heard the driver yet,
    # STOP_ASSIST:awaiting_driver, is no trip)
    trips = [x for x in s.states if x.startswith(("STOP", "DE_"))
             and x != "STOP_ASSIST:awaiting_driver"]
    assert not trips, trips[:3]


def test_stuck_encoder_of_the_monitor():
    """The monitor's check: the same reading while the commanded reference angle moves."""
    from orthosis_ros.control.safety import StuckEncoder
    st = StuckEncoder(steps=5)
    ref = [(0.5 + 0.01 * k, 0.2) for k in range(10)]
    assert [st.update((0.4, 0.2), r) for r in ref[:6]] == [False] * 4 + [True, True]
    st = StuckEncoder(steps=5)  # the reference still: a still knee is no fault
    assert not any(st.update((0.4, 0.2), (0.5, 0.2)) for _ in range(10))


def test_monitor_reset_refused_while_a_fault_recurs_every_100_ms():
    """The monitor's logic: out-of-range every 100 ms, resets in between are refused with the
    reason (before issue 15 each one was accepted); accepted once clear for the hold-off."""
    logic = SafetyLogic(SafetyLimits(reset_holdoff_s=1.0))
    t = 0.0
    for k in range(50):  # 20 ms evaluations for 1 s
        t = k * 0.02
        bad = k % 5 == 0
        logic.update(logic.conditions(knee_q_rad=[2.9 if bad else 0.5, 0.5]), t)
        if not bad:
            ok, why = logic.reset(t)
            assert not ok and "out_of_range" in why, why
    for k in range(50, 110):
        logic.update(logic.conditions(knee_q_rad=[0.5, 0.5]), k * 0.02)
    assert logic.reset(109 * 0.02)[0]
