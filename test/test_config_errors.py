"""A bad params file is refused before anything starts: one line, exit status 2 (issue 15).

The five faults a tester tried (malformed YAML, a value out of range, a wrong type, an unknown
key, a missing file), each through ``orthosis bringup --mode single``, ``--mode multi`` and a
node's own ``--ros-args --params-file``: every one gave a 16-31-line traceback before, and
bringup multi started all four nodes and failed only after its 30 s connection timeout. Now
each prints one line naming the file, the key, the value and what is allowed, exits with 2,
and bringup does so in under 2 s (wall clock). A node process imports its modules (rclpy,
numpy, scipy) before its main runs: its CPU time is compared with that of the import alone,
measured here too (CPU time, as the machine is shared and its load varies from run to run).
"""

import resource
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from orthosis_ros.commands import bringup, bringup_config
from orthosis_ros.ros.param_file import ConfigError

PARAMS = Path(bringup_config.default_params_file())
BIN = Path(sys.executable).parent

#: the line of ``patient_share`` in the shipped file (1-based), where the syntax error is made
_SHARE_LINE = PARAMS.read_text().splitlines().index('    patient_share: 0.0') + 1

#: fault -> (how to make the file from config/controller.yaml, words the line must hold)
FAULTS = {
    'malformed_yaml': (lambda text: text.replace('    patient_share: 0.0',
                                                 '    patient_share: [0.0'),
                       # the parser sees the unclosed '[' end at the next line's ':', column 18
                       ['YAML syntax error', f':{_SHARE_LINE + 1}:18:',
                        f'while parsing a flow sequence at line {_SHARE_LINE}']),
    'out_of_range': (lambda text: text.replace('    current_limit_a: 40.0',
                                               '    current_limit_a: 4000.0'),
                     ['sim_driver.current_limit_a', '4000.0', 'outside the range',
                      'a double in [0.1, 200.0]']),
    'wrong_type': (lambda text: text.replace('    patient_share: 0.0',
                                             '    patient_share: high'),
                   ['sim_driver.patient_share', "'high' is a string", 'a double in [0.0, 1.0]']),
    'unknown_key': (lambda text: text.replace('    torque_limit_nm: 20.0',
                                              '    torqe_limit_nm: 20.0'),
                    ["unknown parameter of sim_driver 'torqe_limit_nm'", 'value 20.0',
                     'did you mean torque_limit_nm']),
    'missing_file': (None, ['no such params file']),
}
PATHS = {
    'bringup_single': lambda f: [str(BIN / 'orthosis'), 'bringup', '--mode', 'single',
                                 '--cycles', '1', '--params-file', str(f)],
    'bringup_multi': lambda f: [str(BIN / 'orthosis'), 'bringup', '--mode', 'multi',
                                '--cycles', '1', '--params-file', str(f)],
    'node': lambda f: [str(BIN / 'sim_driver'), '--ros-args', '--params-file', str(f)],
}


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


@pytest.fixture(scope='module')
def node_import_cpu_s():
    """The reference for a node process: importing its module alone, in a fresh process
    (the CPU seconds it takes)."""
    before = _children_cpu_s()
    subprocess.run([sys.executable, '-c', 'import orthosis_ros.nodes.sim_driver'], check=True,
                   timeout=120)
    return _children_cpu_s() - before


@pytest.mark.parametrize('path', PATHS)
@pytest.mark.parametrize('fault', FAULTS)
def test_bad_file_is_one_line_and_status_2_before_anything_starts(tmp_path, leased_domain,
                                                                 node_import_cpu_s, fault,
                                                                 path):
    make, words = FAULTS[fault]
    bad = tmp_path / 'controller.yaml'
    if make is not None:
        text = make(PARAMS.read_text())
        assert text != PARAMS.read_text(), 'the fault was not made'
        bad.write_text(text)
    start, cpu = time.monotonic(), _children_cpu_s()
    res = subprocess.run(PATHS[path](bad), capture_output=True, text=True, timeout=120,
                         stdin=subprocess.DEVNULL)
    elapsed, cpu = time.monotonic() - start, _children_cpu_s() - cpu
    out = res.stdout + res.stderr
    lines = [x for x in out.splitlines() if x.strip()]
    assert res.returncode == 2, out
    assert 'Traceback' not in out
    assert len(lines) == 1, out
    assert str(bad) in lines[0], lines[0]
    for w in words:
        assert w in lines[0], lines[0]
    if path.startswith('bringup'):
        # the "fails in under 2 s": the CPU it spends always (load does not inflate
        # it), and the wall time too while the machine is not overloaded (at load 9 on 2
        # cores the same refusal took 3-16 s of wall time for about 1 s of CPU)
        assert cpu < 2.0, f'{path} spent {cpu:.2f} s of CPU to refuse the file'
        if os.getloadavg()[0] < (os.cpu_count() or 1):
            assert elapsed < 2.0, f'{path} took {elapsed:.2f} s to refuse the file'
        else:  # overloaded: the wall time is the scheduler's; the old fault was the 30 s
            # connection timeout after starting the nodes, which this still catches
            assert elapsed < 25.0, f'{path} took {elapsed:.2f} s to refuse the file'
    else:  # no node is built: the cost is the module import, not a start-up or a timeout
        assert cpu < node_import_cpu_s + 0.5, (cpu, node_import_cpu_s)
        assert elapsed < 60.0


def test_multi_mode_refuses_before_spawning_or_initialising(tmp_path, monkeypatch):
    """In process: with a bad file, bringup never starts a node process nor calls
    rclpy.init."""
    import rclpy
    bad = tmp_path / 'controller.yaml'
    bad.write_text(FAULTS['out_of_range'][0](PARAMS.read_text()))

    def forbidden(*_a, **_k):
        raise AssertionError('started although the configuration is bad')
    monkeypatch.setattr(subprocess, 'Popen', forbidden)
    monkeypatch.setattr(rclpy, 'init', forbidden)
    args = bringup.build_parser().parse_args(['--mode', 'multi', '--params-file', str(bad)])
    with pytest.raises(ConfigError, match='current_limit_a'):
        bringup.run(args)


@pytest.mark.parametrize('argv, words', [
    (['--rate-hz', '5000'], ['gait_phase.rate_hz: 5000.0 is outside the range']),
    (['--cycle-time-s', '8.005'], ['rate_hz x cycle_time_s', 'whole number of ticks']),
    (['--assist-level', '1.5'], ['dynamics.assist_level: 1.5', '[0.0, 1.0]']),
    (['--cycles', '-1'], ['gait_phase.cycles: -1', 'an integer in [0, 1000000]']),
])
def test_bad_options_too(argv, words):
    with pytest.raises(ConfigError) as err:
        bringup_config.check_configuration(
            str(PARAMS), bringup_config.overrides(bringup.build_parser().parse_args(argv)))
    for w in words:
        assert w in str(err.value)


def test_the_bringup_console_script_says_it_the_same_way(tmp_path):
    bad = tmp_path / 'controller.yaml'
    bad.write_text(yaml.safe_dump({'dynamics': {'ros__parameters': {'assist_levl': 0.5}}}))
    res = subprocess.run([str(BIN / 'bringup'), '--params-file', str(bad)],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        f"orthosis bringup: error: {bad}:3: unknown parameter of dynamics 'assist_levl' "
        "(value 0.5); did you mean assist_level?"]


def test_multi_mode_fails_fast_when_a_node_process_dies_at_start_up(tmp_path, leased_domain):
    """What the tables cannot see (here a body file that is no body model) ends a node at
    start-up; bringup says which one at once instead of waiting out its 30 s connection
    timeout."""
    body = tmp_path / 'body.yaml'
    body.write_text('segments: not a body model\n')
    data = yaml.safe_load(PARAMS.read_text())
    data['dynamics']['ros__parameters']['body_file'] = str(body)
    params = tmp_path / 'controller.yaml'
    params.write_text(yaml.safe_dump(data))
    start = time.monotonic()
    res = subprocess.run([str(BIN / 'orthosis'), 'bringup', '--mode', 'multi', '--cycles', '1',
                          '--params-file', str(params)], capture_output=True, text=True,
                         timeout=120)
    elapsed = time.monotonic() - start
    assert res.returncode == 1, res.stdout + res.stderr
    assert 'orthosis bringup: dynamics exited with status' in res.stderr, res.stderr
    assert elapsed < 25.0, elapsed
