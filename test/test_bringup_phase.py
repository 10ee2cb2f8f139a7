"""``orthosis bringup --estimator ekf --cadence-schedule ...``: the estimate follows the wearer.

End to end in one process: the simulated driver's wearer walks 25 % faster after 6 s, the
gait-phase node estimates the phase from the thigh IMU and heel switches, the dynamics node
assists at the estimate, and the safety monitor withholds assist until the estimate is
confident (the first stride, before a heel strike has anchored it).
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip('rclpy')

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def env(monkeypatch, leased_domain):
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('PYTHONPATH', str(REPO_ROOT) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    return dict(os.environ)


# a real-time run like the default-run test below (the estimate's confidence needs the wearer's
# IMU samples on time): failed 1 of 7 runs here, the first in a fresh clone; rerun, not loosened
@pytest.mark.flaky(reruns=2)
def test_estimate_follows_a_cadence_step(env):
    proc = subprocess.run(
        [sys.executable, '-m', 'orthosis_ros.commands.cli', 'bringup', '--cycles', '2',
         '--estimator', 'ekf', '--cadence-schedule', 'step:1.0,1.25@6s', '--assist-level', '0.5',
         # the start-up without the walk's known start (the default tells the estimator)
         '--unknown-start'],
        env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    m = re.search(r'gait phase vs the wearer: RMS error ([0-9.]+) % of a cycle .* confident '
                  r'([0-9]+) % of the time, assist on ([0-9]+) % of the ticks', proc.stdout)
    assert m, proc.stdout
    rms, confident, assist = float(m.group(1)), int(m.group(2)), int(m.group(3))
    # offline (bench_phase) the EKF is at 0.1 %; here the nodes' timing under load adds to it
    assert rms < 5.0, proc.stdout
    assert confident > 50 and assist > 30, proc.stdout
    # no assist before the estimate was confident: the first state says so
    assert 'phase_unconfident' in proc.stdout, proc.stdout


# A real-time run: on this shared 2-core machine at load 10-60 a stall of the process of over
# 0.15 s is a sensor gap of the estimate (phase_unconfident) or a stale input, a stop each;
# rerun, as the other timing-sensitive runs are, rather than loosen "0 safety events"
@pytest.mark.flaky(reruns=2)
def test_the_default_run_follows_a_cadence_step(env):
    """``orthosis bringup`` on its defaults (what ``bash scripts/run`` runs): the wearer walks
    one stride at the nominal cadence (8 s), then 15 % faster (25 % until session 10: on the
    upright run gait that is over the motor's speed, bringup_config); the EKF estimates the phase
    from the thigh IMU and heel switches, the dynamics node assists at the estimate with the
    default assist level (1.0: the simulated wearer gives no torque of their own). The phase
    error is against the wearer's true phase (the sim layer's, published with each tick's
    stamp), before and after the change; issue 11's targets are 2 % steady and back under 3 %
    within 2 strides of a 25 % step (test_estimate_follows_a_cadence_step runs that one)."""
    proc = subprocess.run([sys.executable, '-m', 'orthosis_ros.commands.cli', 'bringup'],
                          env=env, capture_output=True, text=True, timeout=240)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert 'safety events: 0' in proc.stdout, out
    assert re.search(r'1600/1600 phase ticks, 1[56][0-9]{2} measured samples', proc.stdout), out
    assert re.search(r'knee tracking RMS error: right [0-9.]+ deg, left [0-9.]+ deg',
                     proc.stdout), out
    m = re.search(r'cadence change at 8 s: phase RMS error ([0-9.]+) % before, ([0-9.]+) % '
                  r'after \(max ([0-9.]+) %\), re-converged under 3 % (throughout|after '
                  r'([0-9.]+) strides)', proc.stdout)
    assert m, out
    before, after, worst = float(m.group(1)), float(m.group(2)), float(m.group(3))
    assert before <= 2.0 and after <= 2.0, out
    # never over 3 % after the step, or back under it within 2 strides
    assert m.group(4) == 'throughout' or float(m.group(5)) <= 2.0, out
    assert worst < 10.0, out  # no lost lock
    c = re.search(r'cadence followed: estimated ([0-9.]+) strides/min, the wearer\'s '
                  r'([0-9.]+)', proc.stdout)
    assert c, out
    est, true = float(c.group(1)), float(c.group(2))
    assert true == pytest.approx(1.15 * 60 / 8.0, abs=0.01), out  # the schedule's 1.15x
    assert est == pytest.approx(true, rel=0.03), out
    g = re.search(r'confident ([0-9]+) % of the time, assist on ([0-9]+) % of the ticks',
                  proc.stdout)
    assert g and int(g.group(1)) >= 95 and int(g.group(2)) >= 95, out


def test_the_paper_clock_is_one_option(env):
    """``--paper-clock``: the paper's fixed playback, no wearer and no estimator (no phase
    line in the summary), and it cannot be combined with an estimator."""
    from orthosis_ros.commands import bringup, bringup_config
    ns = bringup.build_parser().parse_args(['--paper-clock'])
    ov = bringup_config.overrides(ns)
    assert ov['gait_phase']['estimator'] == 'clock' and ov['sim_driver']['wearer'] is False
    assert ov['dynamics']['phase_source'] == 'table'
    assert ov['safety_monitor']['min_phase_confidence'] == 0.0
    proc = subprocess.run(
        [sys.executable, '-m', 'orthosis_ros.commands.cli', 'bringup', '--paper-clock',
         '--estimator', 'ekf'], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "needs the wearer's sensors" in proc.stderr and 'Traceback' not in proc.stderr


def test_bad_cadence_schedule_is_one_line(env):
    proc = subprocess.run(
        [sys.executable, '-m', 'orthosis_ros.commands.cli', 'bringup', '--cadence-schedule',
         'step:1.0,fast@8s'], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "piece 'fast@8s'" in lines[0], proc.stderr


def test_estimator_choices_match_the_control_layer():
    from orthosis_ros.commands.bringup_config import ESTIMATOR_CHOICES
    from orthosis_ros.control.phase import ESTIMATORS
    assert ESTIMATOR_CHOICES == ESTIMATORS
