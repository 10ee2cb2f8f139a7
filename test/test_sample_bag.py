"""The sample bag (bags/sample_cycle, from ``orthosis bringup --record``) replayed through fresh
dynamics and safety nodes gives back the knee and motor commands it recorded."""

from pathlib import Path
import threading
import time

import numpy as np
from numpy.testing import assert_allclose
import pytest

rclpy = pytest.importorskip('rclpy')
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from orthosis_ros.recording import bag  # noqa: E402
from orthosis_ros.ros.msg_conv import joint_state_arrays, stamp_s  # noqa: E402
from orthosis_ros.recording.replay import replay  # noqa: E402
from orthosis_ros.recording.run_config import load_run_config  # noqa: E402

SAMPLE = Path(__file__).resolve().parents[1] / 'bags' / 'sample_cycle'
INPUTS = ['/gait/reference', '/joint_states', '/motor_states']


def _stamp_ns(msg):
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def recorded(topic):
    return {_stamp_ns(m.message): m.message for m in bag.read_bag(SAMPLE, [topic])}


def _counts():
    counts = {}
    for m in bag.BagReader(SAMPLE).raw():
        counts[m[0]] = counts.get(m[0], 0) + 1
    return counts


def test_sample_bag_is_small_and_complete():
    assert sum(f.stat().st_size for f in SAMPLE.iterdir()) < 5e6
    counts = _counts()
    assert counts['/gait/reference'] == 800  # one 8 s cycle at 100 Hz
    # the driver steps on its own timer once the gait has ended (issue 15), so its joint
    # states go on for the last ticks until bringup stops: at least one per tick
    assert counts['/knee/command'] == 800 <= counts['/joint_states']


def test_sample_bag_has_todays_topics():
    """The bag was recorded with the current topic names and types (re-record it when
    RECORD_TOPICS changes): every recorded topic is declared, every per-tick one has data, the
    motor currents are in motor_states and the joint states carry only the knees."""
    from orthosis_ros.ros.run_graph import RECORD_TOPICS, RECORDED_INPUTS
    from orthosis_ros.ros.msg_conv import KNEE_NAMES, MOTOR_NAMES

    reader = bag.BagReader(SAMPLE)
    counts = _counts()
    for _ in reader.raw():
        pass
    assert {t: v[0] for t, v in reader.channels.items()} == RECORD_TOPICS
    assert all(counts.get(t, 0) >= 800 for t in RECORD_TOPICS
               if t not in RECORDED_INPUTS + ('/diagnostics', )), counts
    assert counts['/joint_states'] == counts['/motor_states'] == counts['/zmp']
    js = next(iter(recorded('/joint_states').values()))
    motor = next(iter(recorded('/motor_states').values()))
    assert list(js.name) == KNEE_NAMES and list(motor.name) == MOTOR_NAMES
    assert js.header.frame_id and js.header.frame_id == motor.header.frame_id  # the run token


def test_replayed_sample_reproduces_recorded_commands(monkeypatch, tmp_path, leased_domain):
    from orthosis_ros.nodes.dynamics_node import DynamicsNode
    from orthosis_ros.nodes.safety_monitor import SafetyMonitor

    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    # the nodes as in the recorded run: its parameters and its body/gait/mechanism files
    config = load_run_config(SAMPLE)
    assert config.from_bag
    files = config.write(tmp_path)

    def params(node, keys):
        p = config.node_parameters(node)
        p.update({f'{k}_file': files[k] for k in keys})
        # the sample was recorded before the nodes carried the orthosis's own mass (its run
        # configuration names no device file, and its torques are the bare body's): replayed
        # as it ran. Bags record the device now; one that does not says so (RunConfig)
        assert not config.device_recorded and files['device'] == 'none'
        p.setdefault('device_file', files['device'])
        return [Parameter(k, value=v) for k, v in p.items()]

    rclpy.init()
    dyn = DynamicsNode(parameter_overrides=params('dynamics', ('body', 'gait', 'mechanism')))
    # a replay has no driver: the monitor has no driver's latch to await
    safety = SafetyMonitor(parameter_overrides=params('safety_monitor', ('body', 'gait'))
                           + [Parameter('expect_driver', value=False)])
    listener = rclpy.create_node('listener')
    got_cmd, got_motor = {}, {}
    listener.create_subscription(JointState, '/knee/command',
                                 lambda m: got_cmd.setdefault(_stamp_ns(m), m), 1000)
    listener.create_subscription(JointState, '/motor/command',
                                 lambda m: got_motor.setdefault(_stamp_ns(m), m), 1000)
    player = rclpy.create_node('player')
    executor = SingleThreadedExecutor()
    for n in (dyn, safety, listener):
        executor.add_node(n)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        # Half speed: the nodes keep 10 messages per input (100 ms at the recorded 100 Hz), and
        # a clean CI clone once lost 3 consecutive references to a ~130 ms stall of this
        # process's one executor thread; at half speed the same queues cover 200 ms.
        report = replay(player, str(SAMPLE), rate=0.5, topics=INPUTS, clock=False)
        deadline = time.monotonic() + 5.0
        while len(got_cmd) < 800 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        executor.shutdown()
        for n in (dyn, safety, listener, player):
            n.destroy_node()
        rclpy.try_shutdown()
    assert report.error is None
    assert sum(report.published.values()) == sum(_counts()[t] for t in INPUTS)
    want_cmd, want_motor = recorded('/knee/command'), recorded('/motor/command')
    assert sorted(got_cmd) == sorted(want_cmd)
    keys = sorted(want_cmd)
    eff = lambda d: np.array([joint_state_arrays(d[k], list(d[k].name))[2] for k in keys])
    pos = lambda d: np.array([joint_state_arrays(d[k], list(d[k].name))[0] for k in keys])
    assert_allclose(eff(got_cmd), eff(want_cmd), rtol=0, atol=1e-9)
    assert_allclose(pos(got_cmd), pos(want_cmd), rtol=0, atol=1e-9)
    assert_allclose(eff(got_motor), eff(want_motor), rtol=0, atol=1e-9)
    assert np.abs(eff(want_cmd)).max() > 200.0  # the recorded run did assist
