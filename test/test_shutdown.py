"""SIGINT stops every node process without ``[FATAL] Exception in 'timers' callback`` and without
a traceback (issue 14 item 10)."""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip('rclpy')
REPO_ROOT = Path(__file__).resolve().parents[1]
NODES = ['gait_phase', 'dynamics_node', 'safety_monitor', 'sim_driver']


@pytest.mark.parametrize('module', NODES)
def test_node_stops_quietly_on_sigint(module, leased_domain, tmp_path):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONPATH=str(REPO_ROOT) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    err_path = tmp_path / 'err.txt'
    with open(err_path, 'w') as err:
        proc = subprocess.Popen([sys.executable, '-m', f'orthosis_ros.nodes.{module}'],
                                env=env, stdout=err, stderr=subprocess.STDOUT,
                                start_new_session=True)
        try:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and 'started' not in err_path.read_text():
                time.sleep(0.2)
            time.sleep(1.0)  # its timers running
            proc.send_signal(signal.SIGINT)
            rc = proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    text = err_path.read_text()
    assert rc == 0, text
    assert 'FATAL' not in text and 'Traceback' not in text, text


@pytest.mark.parametrize('delay_s', [0.05, 0.3, 0.8])
def test_bringup_stops_a_node_still_starting_without_a_traceback(delay_s, leased_domain,
                                                                  tmp_path):
    """bringup stops its node processes when a start-up check fails (a bad connection, a
    second writer): a node still importing rclpy has no stop handler yet, and the SIGINT that
    bringup sent then printed a KeyboardInterrupt traceback into bringup's own stderr. Its
    stop_process_groups sends SIGTERM, whose default ends a process that has not started."""
    from orthosis_ros.ros.run_session import stop_process_groups

    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONPATH=str(REPO_ROOT) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    err_path = tmp_path / 'err.txt'
    with open(err_path, 'w') as err:
        proc = subprocess.Popen([sys.executable, '-m', 'orthosis_ros.nodes.sim_driver'],
                                env=env, stdout=err, stderr=subprocess.STDOUT,
                                start_new_session=True)
        time.sleep(delay_s)
        stop_process_groups([proc], timeout_s=20.0)
    text = err_path.read_text()
    assert proc.returncode in (0, -signal.SIGTERM), (proc.returncode, text)
    assert 'Traceback' not in text and 'KeyboardInterrupt' not in text, text
