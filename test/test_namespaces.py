"""Every topic is relative: two orthoses under ``/left_leg`` and ``/right_leg`` on one ROS domain
do not hear each other, and an older bag's topic names are read through the rename map.

The two bringups run at once, each in multi mode (one process per node) with its recorder, on
the same leased domain. Had any topic of one resolved outside its namespace, the other's driver
would see a second writer or a foreign token on a control topic and trip ``foreign_writer``
(the run would end early and count safety events), and its bag would hold both runs' messages.
"""

import os
import time
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip('rclpy')
from rosbags.rosbag2 import Reader  # noqa: E402
from rosbags.typesys import get_typestore, Stores  # noqa: E402

from orthosis_ros.commands.bringup_config import check_namespace  # noqa: E402
from orthosis_ros.ros.run_graph import (RECORD_TOPICS, with_namespace,  # noqa: E402
                                        without_namespace)
from orthosis_ros.ros import topics  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
TICKS = 200  # one 8 s cycle at 25 Hz (the default gait: a 1 s cycle trips on its torques)


def test_every_name_is_relative_but_the_clock():
    names = {k: v for k, v in vars(topics).items()
             if k.isupper() and isinstance(v, str) and not k.endswith('_NAME')}
    absolute = {k for k, v in names.items() if v.startswith('/')}
    assert absolute == {'CLOCK'}, absolute
    # ROS name rules: lowercase tokens of alphanumerics and single underscores, no unit suffix
    for k, v in names.items():
        for token in v.lstrip('~/').split('/'):
            assert token and token[0].isalpha() and token == token.lower(), (k, v)
            assert '__' not in token and not token.endswith('_'), (k, v)
            assert not token.endswith(('_m', '_a', '_s', '_hz', '_nm', '_rad')), (k, v)
    assert topics.in_namespace(topics.JOINT_STATES, '/left_leg') == '/left_leg/joint_states'
    assert topics.in_namespace(topics.JOINT_STATES, '') == '/joint_states'
    assert topics.in_namespace(topics.CLOCK, '/left_leg') == '/clock'


def test_namespace_option_is_checked():
    assert check_namespace('left_leg') == '/left_leg' and check_namespace('') == ''
    assert with_namespace('/joint_states', '/a/b') == '/a/b/joint_states'
    assert without_namespace('/a/b/joint_states', '/a/b') == '/joint_states'
    for bad in ('/left leg', '/1leg', '/left__leg', '/leg_', '/a//b'):
        with pytest.raises(ValueError, match='not a ROS namespace'):
            check_namespace(bad)


@pytest.fixture
def env(monkeypatch, leased_domain):
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('PYTHONPATH', str(REPO_ROOT) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    return dict(os.environ)


def _bag(path):
    counts, tokens = {}, {}
    with Reader(path) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, _, raw in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.msgtype in ('sensor_msgs/msg/JointState', 'trajectory_msgs/msg/JointTrajectory',
                                'geometry_msgs/msg/PointStamped'):
                msg = TYPESTORE.deserialize_cdr(raw, conn.msgtype)
                tokens.setdefault(conn.topic, set()).add(msg.header.frame_id)
    return types, counts, tokens


def test_two_bringups_in_namespaces_do_not_hear_each_other(env, tmp_path):
    procs = {}
    for ns in ('/left_leg', '/right_leg'):
        procs[ns] = subprocess.Popen(
            [sys.executable, '-m', 'orthosis_ros.commands.cli', 'bringup', '--mode', 'multi',
             '--cycles', '1', '--rate-hz', '25', '--namespace', ns, '--paper-clock',
             '--run-token', f'token-{ns[1:]}', '--record', str(tmp_path / ns[1:])],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out = {ns: p.communicate(timeout=180) for ns, p in procs.items()}
    for ns, p in procs.items():
        stdout, stderr = out[ns]
        assert p.returncode == 0, (ns, stderr)
        assert 'safety events: 0\n' in stdout, (ns, stdout)
    for ns in procs:
        types, counts, tokens = _bag(tmp_path / ns[1:])
        # every recorded topic is the namespaced one, of the same type as at the root
        assert types == {with_namespace(t, ns): v for t, v in RECORD_TOPICS.items()}
        # exactly one run's messages: a leak would double them
        for t in ('/gait/reference', '/knee/command'):
            assert counts[ns + t] == TICKS, (ns, t, counts)
        # the driver's readings go on for a few steps after the gait's last tick (its end is a
        # state; it holds and ramps): at least one per tick, far fewer than a second run's
        for t in ('/joint_states', '/motor_states'):
            assert TICKS <= counts[ns + t] <= TICKS + 20, (ns, t, counts)
        # and only this run's token (frame_id) on the control topics
        for t in ('/gait/reference', '/knee/command', '/joint_states', '/motor_states'):
            assert tokens[ns + t] == {f'token-{ns[1:]}'}, (ns, t, tokens[ns + t])
        assert tokens[ns + '/zmp'] == {'world'}


SAMPLE = REPO_ROOT / 'bags' / 'sample_cycle'


def _old_style_copy(out):
    """The sample bag as a bag from before the renames: the DBM and design topics under their
    old names, the motor currents as ``*_motor_current_a`` entries of the joint states."""
    from orthosis_ros.recording import bag
    from orthosis_ros.recording.run_config import bag_custom_data
    from orthosis_ros.ros.msg_conv import MOTOR_CURRENT_NAMES, joint_state
    from sensor_msgs.msg import JointState
    from rclpy.serialization import deserialize_message

    old_name = {new: old for old, new in topics.RENAMED.items()}
    reader = bag.BagReader(SAMPLE)
    rows = list(reader.raw())
    current = {}
    for topic, _type, raw in rows:
        if topic == '/motor_states':
            m = deserialize_message(raw.data, JointState)
            current[(m.header.stamp.sec, m.header.stamp.nanosec)] = list(m.effort)
    nan = float('nan')
    with bag.BagWriter(out, custom_data=bag_custom_data(SAMPLE)) as writer:
        for topic, (type_name, _meta) in reader.channels.items():
            if topic != '/motor_states':
                writer.add_topic(old_name.get(topic, topic), type_name)
        for topic, _type, raw in rows:
            if topic == '/motor_states':
                continue
            if topic == '/joint_states':
                m = deserialize_message(raw.data, JointState)
                key = (m.header.stamp.sec, m.header.stamp.nanosec)
                old = joint_state(list(m.name) + MOTOR_CURRENT_NAMES,
                                  list(m.position) + [nan, nan], list(m.velocity) + [nan, nan],
                                  list(m.effort) + current[key])
                old.header = m.header
                writer.write(topic, old, log_time_ns=raw.log_time)
            else:
                writer.write_cdr(old_name.get(topic, topic), raw.data, raw.log_time)
    return out


def test_an_old_bag_replays_reprocesses_and_exports_under_todays_names(tmp_path, leased_domain,
                                                                        monkeypatch):
    """A bag with the names from before the renames: replay publishes its DBM on today's
    topic (and nothing on the old one), reprocess and the rerun export give what they give on
    the re-recorded sample, value for value."""
    import rclpy
    from std_msgs.msg import Float64

    from orthosis_ros.recording import bag
    from orthosis_ros.recording.replay import replay
    from orthosis_ros.recording.reprocess import reprocess_bag
    from orthosis_ros.recording.rerun_export import bag_to_rrd

    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    old = _old_style_copy(tmp_path / 'old')
    old_topics = {t for t, _ty, _r in bag.BagReader(old).raw()}
    assert '/dynamic_balance_margin_m' in old_topics and '/motor_states' not in old_topics
    n_dbm = sum(1 for t, _ty, _r in bag.BagReader(SAMPLE).raw() if t == '/dynamic_balance_margin')

    rclpy.init()
    try:
        node = rclpy.create_node('listener')
        got = {'/dynamic_balance_margin': [], '/dynamic_balance_margin_m': []}
        for t, v in got.items():
            node.create_subscription(Float64, t, lambda m, v=v: v.append(m.data), 2000)
        player = rclpy.create_node('player')
        import threading
        done = threading.Event()

        def spin():
            while not done.is_set():
                rclpy.spin_once(node, timeout_sec=0.02)
        spinner = threading.Thread(target=spin)
        spinner.start()
        try:
            report = replay(player, str(old), rate=4.0, clock=False, wait_subscribers=True,
                            topics=['/dynamic_balance_margin_m'], depth=2000)
            end = time.monotonic() + 3.0
            while len(got['/dynamic_balance_margin']) < n_dbm and time.monotonic() < end:
                time.sleep(0.05)
        finally:
            done.set()
            spinner.join()
        assert report.error is None and report.unmatched == []
        assert dict(report.published) == {'/dynamic_balance_margin': n_dbm}
        assert len(got['/dynamic_balance_margin']) == n_dbm and got['/dynamic_balance_margin_m'] == []
        # an explicit --remap still wins over the rename map
        report = replay(player, str(old), rate=float('inf'), clock=False,
                        topics=['/dynamic_balance_margin_m'],
                        remap={'/dynamic_balance_margin_m': '/dbm_old'})
        assert dict(report.published) == {'/dbm_old': n_dbm}
        node.destroy_node()
        player.destroy_node()
    finally:
        rclpy.try_shutdown()

    new_result, _ = reprocess_bag(SAMPLE, tmp_path / 'new_re')
    old_result, _ = reprocess_bag(old, tmp_path / 'old_re')
    np.testing.assert_array_equal(old_result.table, new_result.table)
    assert bag_to_rrd(old, tmp_path / 'old.rrd') == bag_to_rrd(SAMPLE, tmp_path / 'new.rrd')


INTRUDER = '''
import sys, time
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
rclpy.init()
node = rclpy.create_node('intruder')
pub = node.create_publisher(DiagnosticStatus, sys.argv[1], 10)
print('up', flush=True)
end = time.monotonic() + 120
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
'''


@pytest.mark.parametrize('mode, namespace', [('single', ''), ('multi', '/left_leg')])
def test_a_second_writer_on_the_domain_is_refused_before_the_gait(env, tmp_path, mode,
                                                                  namespace):
    """An outside process (a foreign rclpy node) already writes the run's safety/state in the
    same domain and namespace: the driver would trip foreign_writer for the whole run, so
    bringup stops before the gait with one line naming the topic and the writers."""
    topic = with_namespace('/' + topics.SAFETY_STATE, namespace)
    intruder = subprocess.Popen([sys.executable, '-c', INTRUDER, topic], env=env,
                                stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert intruder.stdout.readline().strip() == 'up'
        cmd = [sys.executable, '-m', 'orthosis_ros.commands.cli', 'bringup', '--mode', mode,
               '--cycles', '1', '--paper-clock', '--rate-hz', '25']
        if namespace:
            cmd += ['--namespace', namespace]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    finally:
        intruder.terminate()
        intruder.wait(10)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert 'Traceback' not in proc.stderr
    before = [x for x in proc.stderr.splitlines() if 'another writer on the control' in x]
    during = [x for x in proc.stderr.splitlines() if 'the driver found another writer' in x]
    # seen in the graph before the gait (usual), or, when discovery is slower than bringup's
    # 2 s watch, by the driver's own check in the first ticks: the run stops at once
    assert before or during, proc.stderr
    if before:
        assert f'{topic} has 2 publishers' in before[0], before[0]
        assert '/intruder' in before[0] or 'not named yet' in before[0], before[0]
        assert 'phase ticks' not in proc.stdout  # no gait ran
    else:
        assert f'foreign_writer: {topic}' in during[0], during[0]
        ticks = int(proc.stdout.split('phase ticks')[0].split()[-1].split('/')[0])
        assert ticks < 200, proc.stdout  # stopped, not run to the end


def test_a_writer_that_joins_mid_run_stops_the_run(env, tmp_path):
    """The same foreign writer, started once the gait runs: the driver latches
    foreign_writer (it owns that check), and bringup stops the run with one line naming it and
    exit status 1, instead of running on to the end with the knee held."""
    topic = '/' + topics.SAFETY_STATE
    proc = subprocess.Popen(
        # two 8 s cycles: time for the intruder's discovery on a loaded machine
        [sys.executable, '-m', 'orthosis_ros.commands.cli', 'bringup', '--cycles', '2',
         '--paper-clock', '--rate-hz', '25'], env=env, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, start_new_session=True)
    intruder = None
    try:
        for line in proc.stdout:  # bringup says its scheduling just before the gait starts
            if 'SCHED_' in line or 'time-shared' in line:
                break
        intruder = subprocess.Popen([sys.executable, '-c', INTRUDER, topic], env=env,
                                    stdout=subprocess.PIPE, text=True, start_new_session=True)
        out, err = proc.communicate(timeout=120)
    finally:
        for p in (proc, intruder):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(10)
    assert proc.returncode == 1, out + err
    during = [x for x in err.splitlines() if 'the driver found another writer' in x]
    assert during and f'foreign_writer: {topic}' in during[0], err
    ticks = int(out.split('phase ticks')[0].split()[-1].split('/')[0])
    assert ticks < 400, out  # the two 8 s cycles at 25 Hz were not run to their end
    assert 'Traceback' not in err
