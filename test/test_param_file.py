"""orthosis_ros.ros.param_file against rcl's own parser and the nodes' own checks.

The reference for how a params file is read is rcl itself: the same file is loaded through
``rclpy.init(--params-file)`` into a node that declares whatever it is given
(``automatically_declare_parameters_from_overrides``), and the names, values and types it
ends up with are compared with :func:`load_params_file`'s. The cross-field rules are checked
against the classes that enforce them at run time (SafetyLimits, MeasuredBalance).
"""

import math

import pytest
import yaml

from orthosis_ros.commands import bringup, bringup_config
from orthosis_ros.ros import run_graph
from orthosis_ros.ros import param_file as pf
from orthosis_ros.ros.params import ParamSpec

rclpy = pytest.importorskip('rclpy')

#: plain and quoted scalars whose typing differs between YAML 1.1 (PyYAML) and rcl
SCALARS = ['100', '100.0', '1e3', '-2.5E-3', '0x10', '010', '08', '+5', '-0', 'yes', 'No',
           'on', 'OFF', 'y', 'true', 'False', '.inf', '-.Inf', '.nan', 'inf', 'nan', 'abc',
           'null', '~', '1_000', '9223372036854775808', '1e999', "'100'", '"true"', '0.5']


def _rcl_values(path, node_name, context):
    """What rcl gives node ``node_name`` from ``path``: {name: (type name, value)}."""
    from rclpy.parameter import Parameter
    node = rclpy.create_node(node_name, context=context,
                             automatically_declare_parameters_from_overrides=True,
                             start_parameter_services=False)
    try:
        out = {}
        for name, p in node._parameters.items():
            if name in pf.BUILTIN_SPECS:
                continue
            kind = {Parameter.Type.BOOL: bool, Parameter.Type.INTEGER: int,
                    Parameter.Type.DOUBLE: float, Parameter.Type.STRING: str}.get(p.type_, list)
            value = p.value if kind is not list else list(p.value)
            out[name] = (kind.__name__, value)
        return out
    finally:
        node.destroy_node()


def _same(a, b):
    return a == b or (isinstance(a, float) and isinstance(b, float)
                      and math.isnan(a) and math.isnan(b))


def test_scalars_nested_names_and_node_keys_read_as_rcl_reads_them(tmp_path, leased_domain):
    text = ['probe_ns:', '  probe:', '    ros__parameters:']
    text += [f'      v{i}: {s}' for i, s in enumerate(SCALARS)]
    text += ['      group:', '        inner: 2.0', '        deeper:', '          x: "s"',
             '      ints: [1, 2, 3]', '      names: [a, "b"]']
    path = tmp_path / 'p.yaml'
    path.write_text('\n'.join(text) + '\n')
    context = rclpy.Context()
    rclpy.init(args=['--ros-args', '--params-file', str(path), '-r', '__ns:=/probe_ns'],
               context=context)
    try:
        want = _rcl_values(path, 'probe', context)
    finally:
        rclpy.shutdown(context=context)
    parsed = pf.load_params_file(path)
    assert [key for key, _, _ in parsed.sections] == ['/probe_ns/probe']
    got = {name: (type(v.value).__name__, v.value) for name, v in parsed.sections[0][2].items()}
    assert set(got) == set(want)
    for name in want:
        assert got[name][0] == want[name][0], (name, got[name], want[name])
        assert _same(got[name][1], want[name][1]), (name, got[name], want[name])
    assert got['v0'] == ('int', 100) and got['v5'] == ('int', 8) and got['v6'] == ('float', 8.0)
    assert got['v9'] == ('bool', True) and got['v27'] == ('str', '100')


@pytest.mark.parametrize('key, fqn, applies', [
    ('/sim_driver', '/sim_driver', True), ('/**', '/ns/sim_driver', True),
    ('/**/sim_driver', '/a/b/sim_driver', True), ('/*', '/sim_driver', True),
    ('/*', '/ns/sim_driver', False), ('/ns/*', '/ns/sim_driver', True),
    ('/dynamics', '/sim_driver', False), ('/ns/sim_driver', '/sim_driver', False),
])
def test_node_keys_match_as_rclpy_applies_them(tmp_path, leased_domain, key, fqn, applies):
    path = tmp_path / 'p.yaml'
    path.write_text(yaml.safe_dump({key: {'ros__parameters': {'marker': 7}}}))
    ns, name = fqn.rsplit('/', 1)
    context = rclpy.Context()
    rclpy.init(args=['--ros-args', '--params-file', str(path), '-r', f'__ns:={ns or "/"}'],
               context=context)
    try:
        got = _rcl_values(path, name, context)
    finally:
        rclpy.shutdown(context=context)
    assert ('marker' in got) is applies
    assert pf.node_key_matches(key, fqn) is applies


def test_tables_read_without_import_are_the_modules_own():
    import importlib
    for module in [*run_graph.NODE_MODULES.values(), run_graph.LOOP_MODULE]:
        fast = pf.module_specs(module)
        real = importlib.import_module(module).SPECS
        assert list(fast) == list(real), module
        for name in real:
            assert vars(fast[name]) == vars(real[name]), (module, name)


def _controller(tmp_path, **changes):
    with open(bringup_config.default_params_file()) as f:
        data = yaml.safe_load(f)
    for dotted, value in changes.items():
        node, key = dotted.split('.')
        data[node]['ros__parameters'][key] = value
    path = tmp_path / 'c.yaml'
    path.write_text(yaml.safe_dump(data))
    return path


def test_the_shipped_params_file_passes():
    values = bringup_config.check_configuration(
        bringup_config.default_params_file(),
        bringup_config.overrides(bringup.build_parser().parse_args([])))
    assert values['safety_monitor']['knee_torque_limit_nm'] == 300.0
    assert values['gait_phase']['autostart'] is False  # bringup's override on top of the file


@pytest.mark.parametrize('change, words', [
    ({'sim_driver.torqe_limit_nm': 20.0}, ["'torqe_limit_nm'", 'did you mean torque_limit_nm']),
    ({'dynamics.assist_level': 1.5}, ['dynamics.assist_level: 1.5', '[0.0, 1.0]']),
    ({'safety_monitor.stale_periods': 2.5}, ['stale_periods: 2.5 is a double',
                                             'an integer in [1, 1000]']),
    ({'gait_phase.autostart': 'yes please'}, ["'yes please' is a string", 'true or false']),
    ({'dynamics.rate_hz': 100}, ['is an integer', 'write 100.0']),
    ({'dynamics.body_file': '/no/such/body.yaml'}, ['no such file']),
    ({'sim_driver.device_file': '/no/such/device.yaml'}, ['no such file', "'none' to leave"]),
])
def test_bad_values_name_file_line_key_value_and_allowed(tmp_path, change, words):
    path = _controller(tmp_path, **change)
    with pytest.raises(pf.ConfigError) as err:
        bringup_config.check_configuration(str(path), {})
    line = str(err.value)
    assert '\n' not in line and line.startswith(f'{path}:')
    for w in words:
        assert w in line, line


def test_device_file_none_passes_in_every_node(tmp_path):
    """``device_file: none`` (the orthosis's mass left out) is a value each node takes
    (core.device.NO_DEVICE); the params file check once refused it as a missing file."""
    path = _controller(tmp_path, **{f'{n}.device_file': 'none'
                                    for n in ('dynamics', 'safety_monitor', 'sim_driver')})
    values = bringup_config.check_configuration(str(path), {})
    assert {values[n]['device_file'] for n in ('dynamics', 'safety_monitor',
                                                'sim_driver')} == {'none'}


def test_unknown_node_names_the_nearest():
    params = pf.ParamsFile('f.yaml', [('/sim_drvier', 3, {})])
    with pytest.raises(pf.ConfigError, match="f.yaml:3: unknown node 'sim_drvier'; did you "
                                             "mean sim_driver"):
        pf.check_params_file(params, bringup_config.node_spec_tables())


def test_misspelt_ros__parameters_is_named(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('dynamics:\n  ros_parameters:\n    assist_level: 0.5\n')
    with pytest.raises(pf.ConfigError, match=r'p.yaml:3: .*did you mean ros__parameters'):
        pf.load_params_file(path)


def test_wildcard_section_checks_every_node_it_applies_to(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters:\n    rate_hz: 2000.0\n')
    with pytest.raises(pf.ConfigError, match=r'gait_phase.rate_hz: 2000.0 is outside'):
        bringup_config.check_configuration(str(path), {})
    path.write_text('/**:\n  ros__parameters:\n    use_sim_time: false\n    nonsense: 1\n')
    with pytest.raises(pf.ConfigError, match="unknown parameter of \\*\\* 'nonsense'"):
        bringup_config.check_configuration(str(path), {})


def test_whole_ticks_rule_agrees_with_the_tick_grid_classes():
    from orthosis_ros.control.safety import MeasuredBalance
    from orthosis_ros.core.body import load_body
    from orthosis_ros.core.gait import load_gait
    from orthosis_ros.ros.paths import config_path
    body = load_body(config_path('body.yaml'))
    specs = {'rate_hz': ParamSpec(100.0, ''), 'cycle_time_s': ParamSpec(8.0, '')}
    for rate, cycle in [(100.0, 8.0), (100.0, 8.005), (333.0, 3.0), (250.0, 1.002),
                        (1000.0, 0.5), (30.0, 8.05)]:
        gait = load_gait(config_path('gait_reduced.yaml'), cycle_time_s=cycle)
        try:
            MeasuredBalance(body, gait, rate)
            grid_ok = True
        except ValueError:
            grid_ok = False
        values = {k: pf.Value(v, 'x') for k, v in (('rate_hz', rate), ('cycle_time_s', cycle))}
        try:
            pf.check_cross_fields('n', pf.effective_values('n', specs, [], values))
            rule_ok = True
        except pf.ConfigError:
            rule_ok = False
        assert rule_ok is grid_ok, (rate, cycle)


@pytest.mark.parametrize('values', [
    {'dbm_margin_m': 0.02, 'dbm_warn_m': 0.01}, {'dbm_margin_m': 0.02, 'dbm_warn_m': 0.02},
    {'knee_angle_min_rad': 1.0, 'knee_angle_max_rad': 1.0},
    {'knee_angle_min_rad': 1.5, 'knee_angle_max_rad': 1.0}, {},
])
def test_monitor_rules_agree_with_safety_limits(values):
    from orthosis_ros.control.safety import SafetyLimits
    from orthosis_ros.nodes.safety_monitor import SPECS, SafetyMonitor
    p = {name: spec.default for name, spec in SPECS.items()}
    p.update(values)
    try:
        SafetyMonitor._limits(p)
        limits_ok = True
    except ValueError:
        limits_ok = False
    assert SafetyLimits  # the class the node's _limits builds
    eff = {k: pf.Value(v, 'x' if k in values else 'default') for k, v in p.items()}
    try:
        pf.check_cross_fields('safety_monitor', eff)
        rule_ok = True
    except pf.ConfigError:
        rule_ok = False
    assert rule_ok is limits_ok


def test_node_arguments_remaps_and_p_overrides(tmp_path):
    from orthosis_ros.nodes.sim_driver import SPECS
    path = tmp_path / 'p.yaml'
    path.write_text('/ns/drv:\n  ros__parameters:\n    current_limit_a: 900.0\n'
                    'sim_driver:\n  ros__parameters:\n    current_limit_a: 30.0\n')
    argv = ['x', '--ros-args', '--params-file', str(path)]
    assert pf.check_node_arguments('sim_driver', SPECS, argv)['current_limit_a'] == 30.0
    with pytest.raises(pf.ConfigError, match='current_limit_a: 900.0 is outside'):
        pf.check_node_arguments('sim_driver', SPECS,
                                argv + ['-r', '__node:=drv', '-r', '__ns:=/ns'])
    with pytest.raises(pf.ConfigError, match="-p torqe_limit_nm:=3.0: unknown parameter"):
        pf.check_node_arguments('sim_driver', SPECS, argv + ['-p', 'torqe_limit_nm:=3.0'])
    with pytest.raises(pf.ConfigError, match='rate_hz x cycle_time_s'):
        pf.check_node_arguments('sim_driver', SPECS, argv + ['-p', 'cycle_time_s:=8.001'])
    # -p for another node is that node's business
    assert pf.check_node_arguments('sim_driver', SPECS,
                                   argv + ['-p', 'dynamics:bogus:=1'])['rate_hz'] == 100.0


def test_module_constants_may_appear_in_a_table_read_without_import(tmp_path, monkeypatch):
    (tmp_path / 'fake_node_mod.py').write_text(
        'import struct\n'
        'from orthosis_ros.ros.params import ParamSpec\n'
        'TIMEOUT_S = 0.25\n'
        '_S = struct.Struct("<i")\n'
        'SPECS = {"timeout_s": ParamSpec(TIMEOUT_S, "t", 0.5 * TIMEOUT_S, 4 * TIMEOUT_S),\n'
        '         "n": ParamSpec(3, "n", 1, 2**31 - 1)}\n'
        'raise RuntimeError("imported")\n')
    monkeypatch.syspath_prepend(str(tmp_path))
    table = pf.module_specs('fake_node_mod')
    assert vars(table['timeout_s']) == vars(ParamSpec(0.25, 't', 0.125, 1.0))
    assert table['n'].hi == 2**31 - 1
