"""``orthosis bringup --record BAG`` writes every orthosis topic, in single, multi and loop mode.

The bag is read back with the independent ``rosbags`` reader.
"""

import os
from pathlib import Path
import subprocess
import sys

import pytest

pytest.importorskip('rclpy')
from rosbags.rosbag2 import Reader  # noqa: E402
from rosbags.typesys import get_typestore, Stores  # noqa: E402

from orthosis_ros.ros.run_graph import RECORDED_INPUTS, record_topics  # noqa: E402
from orthosis_ros.recording import bag  # noqa: E402
from orthosis_ros.ros.cdr import cdr_size  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
TICKS = 100  # one 1 s cycle at 100 Hz


@pytest.fixture
def env(monkeypatch, leased_domain):
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('PYTHONPATH', str(REPO_ROOT) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    return dict(os.environ)


@pytest.mark.parametrize('mode', ['single', 'multi', 'loop'])
def test_bringup_records_every_topic(env, tmp_path, mode):
    bag_path = tmp_path / 'run'
    proc = subprocess.run(
        [sys.executable, '-m', 'orthosis_ros.commands.cli', 'bringup', '--mode', mode, '--cycles', '1',
         '--cycle-time-s', '1.0', '--record', str(bag_path)],
        env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    # the node processes share bringup's stderr: SIGINT at the end must stop them quietly
    assert 'FATAL' not in proc.stderr and 'Traceback' not in proc.stderr, proc.stderr
    counts = {}
    commands = []
    with Reader(bag_path) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, _, raw in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.topic == '/knee/command':
                commands.append(TYPESTORE.deserialize_cdr(raw, conn.msgtype))
            if conn.topic == '/diagnostics':  # the monitor's and (issue 15) the driver's
                msg = deserialize_message(raw, bag.message_class(conn.msgtype))
                assert len(raw) == cdr_size(msg), (len(raw), cdr_size(msg))  # exact CDR
                for st in TYPESTORE.deserialize_cdr(raw, conn.msgtype).status:
                    counts[st.name] = counts.get(st.name, 0) + 1
    # on bringup's defaults single and multi have the simulated wearer and the EKF, whose
    # topics are recorded too; the loop plays the paper's clock (no wearer, no estimator)
    expected = record_topics(wearer=mode != 'loop', estimator=mode != 'loop')
    assert types == expected
    assert counts['/gait/reference'] == TICKS
    published = set(expected) - set(RECORDED_INPUTS)  # inputs; nobody publishes them
    statuses = {'orthosis/safety_monitor', 'orthosis/sim_driver', 'orthosis/control_loop'}
    assert set(counts) - statuses == published  # control_loop: the loop's own timing status
    assert '/mechanism_design' in types  # the optimiser's design is recorded
    # the last node of the chain is drained before the run stops (multi mode lost ~45)
    assert counts['/zmp'] >= TICKS and counts['/dynamic_balance_margin'] >= TICKS, counts
    if mode == 'single':  # same executor: nothing is lost between publisher and recorder
        # /safety/state is the heartbeat (issue 15): every evaluation. The monitor's
        # /diagnostics status is sent when it changes and every diagnostics_period_s (1 s),
        # not every tick; the driver's (its mode and latch) on change and once a second
        per_tick = published - {'/diagnostics'}
        assert all(counts[t] >= TICKS for t in per_tick), counts
        assert 1 <= counts['orthosis/safety_monitor'] <= 3, counts  # the first, then 1 s on
        assert counts['orthosis/sim_driver'] >= 1, counts
    if mode == 'loop':  # the loop's observation publishers: every tick's message recorded
        # safety/state is the heartbeat of every evaluation (each tick here); the driver's
        # and the monitor's /diagnostics statuses on change and once a second
        per_tick = published - {'/diagnostics'}
        assert all(counts[t] >= TICKS for t in per_tick), counts
        # the gait's chain once per tick, exactly; the readings (the driver's and the
        # monitor's) go on after the gait ends (issue 13: the end is a state, the loop ticks on)
        chain = {'/gait/reference', '/gait/phase', '/knee/command', '/motor/command',
                 '/dynamics/output'}
        assert chain <= per_tick, per_tick
        assert all(counts[t] == TICKS for t in chain), counts
        assert counts['orthosis/safety_monitor'] >= 1, counts
        assert counts['orthosis/sim_driver'] >= 1, counts
    assert all(list(m.name) == ['right_knee', 'left_knee'] for m in commands)


def test_bringup_record_refuses_an_existing_bag(env, tmp_path):
    (tmp_path / 'run').mkdir()
    proc = subprocess.run(
        [sys.executable, '-m', 'orthosis_ros.commands.cli', 'bringup', '--record', str(tmp_path / 'run')],
        env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert 'exists' in proc.stderr and 'Traceback' not in proc.stderr


@pytest.mark.parametrize('dynamics_sub, driver_needs', [
    (None, 2),  # no report from the dynamics node yet: assume it subscribes
    ({'/gait/reference': 1, '/joint_states': 0}, 2),  # PD feedback on: it subscribes
    ({'/gait/reference': 1}, 1),  # feed-forward: it does not
])
def test_start_waits_for_the_dynamics_joint_states_only_when_it_subscribes(dynamics_sub,
                                                                          driver_needs):
    """Hand count: joint_states goes to the safety monitor and, with feedback, the dynamics
    node; the driver's publisher must be matched to exactly those before the gait starts."""
    from orthosis_ros.ros.run_graph import required_matches, unmatched
    reported = {} if dynamics_sub is None else {'dynamics': {'pub': {}, 'sub': dynamics_sub}}
    req = required_matches((), reported)
    assert req['sim_driver']['pub']['/joint_states'] == driver_needs
    assert ('/joint_states' in req['dynamics']['sub']) == (driver_needs == 2)
    assert req['safety_monitor']['sub']['/joint_states'] == 1
    # a driver matched to the monitor only is still waited for when the dynamics node reads
    driver_report = {'pub': {'/joint_states': 1, '/gait/reference': 0}, 'sub': {}}
    missing = unmatched({'sim_driver': req['sim_driver']}, {'sim_driver': driver_report})
    assert ('sim_driver pub /joint_states 1/2' in missing) == (driver_needs == 2)



@pytest.mark.parametrize('device', ['default', 'none'])
def test_recorded_device_is_the_one_the_feed_forward_wore(env, tmp_path, device):
    """The bag records the device file (issue 10 item 5), so reprocess and rerun recompute on
    the body the run wore. Reference: the dynamics node's own feed-forward knee torque as
    recorded in ``dynamics/output`` (ff_right_nm, ff_left_nm), against the core's inverse
    dynamics at the same phase times on the bag's models. The orthosis's mass moves the knee
    torque by several N m, so the other body (bare for a run with the device, dressed for one
    without) must miss the recording by more than 1 N m: the check tells the two apart."""
    import numpy as np
    import yaml

    from orthosis_ros.core.body import load_body
    from orthosis_ros.core.closure import close_double_support
    from orthosis_ros.core.device import NO_DEVICE, dressed_body, load_device
    from orthosis_ros.core.dynamics import joint_torques
    from orthosis_ros.core.gait import evaluate_gait
    from orthosis_ros.core.kinematics import JOINTS
    from orthosis_ros.core.time_scaling import knee_torque_core
    from orthosis_ros.nodes.dynamics_node import OUTPUT_LABELS
    from orthosis_ros.recording.run_config import load_run_config
    from orthosis_ros.ros.paths import config_path

    bag_path = tmp_path / 'run'
    cmd = [sys.executable, '-m', 'orthosis_ros.commands.cli', 'bringup', '--paper-clock',
           '--cycles', '1', '--cycle-time-s', '1.0', '--record', str(bag_path)]
    if device == 'none':  # every node without the device, through a params file
        data = yaml.safe_load(Path(config_path('controller.yaml')).read_text())
        for node in ('dynamics', 'safety_monitor', 'sim_driver'):
            data.setdefault(node, {}).setdefault('ros__parameters', {})['device_file'] = 'none'
        (tmp_path / 'controller.yaml').write_text(yaml.safe_dump(data))
        cmd += ['--params-file', str(tmp_path / 'controller.yaml')]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    config = load_run_config(bag_path)
    assert config.from_bag and config.device_recorded
    if device == 'default':
        assert config.texts['device'] == Path(config_path('device.yaml')).read_text()
        assert 'own mass' in config.device_note
    else:
        assert config.texts['device'] == NO_DEVICE and 'bare body' in config.device_note
    body, gait, mech = config.models()
    rows = np.array([m.message.data for m in bag.read_bag(bag_path, ['/dynamics/output'])])
    c = {n: i for i, n in enumerate(OUTPUT_LABELS)}
    t = rows[:, c['t_cycle_s']]
    ff = rows[:, [c['ff_right_nm'], c['ff_left_nm']]]
    knees = [JOINTS.index('right_knee'), JOINTS.index('left_knee')]

    def knee_torque(b):
        if gait.contact_model == 'rollover':  # heel strike and rollover: the core's own path
            return knee_torque_core(b, gait, t / gait.cycle_time_s, 1.0 / gait.cycle_time_s)
        g = close_double_support(b, evaluate_gait(gait, t))
        return joint_torques(b, g.q, g.qd, g.qdd, g.stance_right, g.double_support)[:, knees]

    np.testing.assert_allclose(knee_torque(body), ff, rtol=0, atol=1e-6)
    bare = load_body(config.write(tmp_path / 'files')['body'])
    other = bare if device == 'default' else dressed_body(
        bare, load_device(config_path('device.yaml')), mech)
    assert np.abs(knee_torque(other) - ff).max() > 1.0
