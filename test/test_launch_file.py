"""launch/bringup.launch.py agrees with the package, with `orthosis bringup`, and with the nodes.

`launch` and `launch_ros` are not installable here (no ROS 2 wheels of them), so the launch file
is read with `ast`, never run: which nodes it starts, with which parameters, and the order in
which launch would configure and activate the lifecycle nodes (its event handlers played
through on the lifecycle state machine, :func:`_play`). The state machine and the
transition-event labels those handlers match are checked against the real nodes: they are
started with the launch file's own parameters and taken through the same `change_state` calls
launch_ros's LifecycleNode action makes (:func:`test_nodes_take_the_launch_transitions`).
"""

import argparse
import ast
import collections
import importlib.util
import math
import os
from pathlib import Path
import subprocess
import sys
import time

import pytest
import yaml

from orthosis_ros.commands import bringup, bringup_config
from orthosis_ros.ros import run_graph, run_session
from orthosis_ros.ros.spin import EXECUTOR_ENV, EXECUTORS
from test_install_layout import _console_scripts
from test_packaging import (PACKAGE_NAME, REPO_ROOT, ROSDEP_KEY_BY_IMPORT,  # noqa: F401
                            package_xml, setup_kwargs)

LAUNCH_FILE = REPO_ROOT / 'launch' / 'bringup.launch.py'
PARAMS_FILE = REPO_ROOT / 'config' / 'controller.yaml'

#: bringup options with no launch argument, and why
BRINGUP_ONLY = {
    'mode': 'a launch file always starts one process per node (bringup --mode multi)',
    'record': "bringup's in-process bag recorder",
    'rerun': "bringup's in-process rerun stream",
    # every topic is relative: a launch is namespaced by ROS's own means, an including launch
    # file's PushRosNamespace (or GroupAction), not by an argument of this one
    'namespace': "launch_ros's PushRosNamespace in an including launch file",
    # issue 11's estimator, cadence_schedule, stride_cv and min_phase_confidence are launch
    # arguments too (--paper-clock is estimator:=clock cadence_schedule:=none)
    # SCHED_FIFO for the node processes is set by bringup's process (ros/realtime.py) through
    # $ORTHOSIS_RT_PRIORITY; under launch the same variable is the user's to set (README)
    'rt_priority': "bringup's SCHED_FIFO for its processes ($ORTHOSIS_RT_PRIORITY under launch)",
    # a launch argument's value always overrides: a gait:= argument would override the params
    # file's own gait_file with its default, so under launch the gait is the params file's
    'gait': "the params file's gait_file on each node (params_file:=) under launch",
    'unknown_start': "a check of the estimators' start-up without the known start (the "
                     "launch file's gait_phase.known_start follows estimator)",
}

#: (node, parameter) -> (bringup's value, the launch file's): where launch itself does the
#: start-up that bringup's process does (configure/activate, gait/start once connected)
START_UP_DIFFERENCES = {
    ('safety_monitor', 'autostart'): (True, False),
    ('sim_driver', 'autostart'): (True, False),
    ('gait_phase', 'autostart'): (False, True),
    # bringup's process ends the run itself; in launch the gait node's exit ends it
    ('gait_phase', 'exit_when_finished'): (False, True),
}

#: primary-state steps of rcl's lifecycle state machine, as (start_state, goal_state) labels
#: of the TransitionEvents on ~/transition_event; the nodes are checked to publish these
STEPS = {
    'TRANSITION_CONFIGURE': ('unconfigured', [('unconfigured', 'configuring'),
                                              ('configuring', 'inactive')]),
    'TRANSITION_ACTIVATE': ('inactive', [('inactive', 'activating'), ('activating', 'active')]),
    'TRANSITION_DEACTIVATE': ('active', [('active', 'deactivating'),
                                         ('deactivating', 'inactive')]),
}


# --- reading the launch file ---------------------------------------------------------------

class LaunchFile:
    """generate_launch_description's assignments, node actions and returned entity list."""

    def __init__(self, path: Path = LAUNCH_FILE):
        self.tree = ast.parse(path.read_text(), filename=str(path))
        funcs = [n for n in self.tree.body if isinstance(n, ast.FunctionDef)
                 and n.name == 'generate_launch_description']
        assert len(funcs) == 1, 'no generate_launch_description()'
        self.func = funcs[0]
        self.env: dict[str, ast.expr] = {}
        for stmt in ast.walk(self.func):
            if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1 \
                    and isinstance(stmt.targets[0], ast.Name):
                self.env[stmt.targets[0].id] = stmt.value
        returns = [n for n in ast.walk(self.func) if isinstance(n, ast.Return)]
        assert len(returns) == 1
        ld = returns[0].value
        assert _name(ld) == 'LaunchDescription' and len(ld.args) == 1
        self.entities = self.expand(ld.args[0])
        self.nodes = {}  # node name -> (variable or None, Call)
        for call in self.calls('Node') + self.calls('LifecycleNode'):
            name = self.literal(_kw(call, 'name'))
            assert name not in self.nodes, f'node {name} started twice'
            var = next((v for v, e in self.env.items() if e is call), None)
            self.nodes[name] = (var, call)
        self.arguments = {self.literal(c.args[0]): c for c in self.calls('DeclareLaunchArgument')}

    def calls(self, name: str) -> list[ast.Call]:
        return [c for c in ast.walk(self.func) if isinstance(c, ast.Call) and _name(c) == name]

    def resolve(self, node):
        while isinstance(node, ast.Name) and node.id in self.env:
            node = self.env[node.id]
        return node

    def expand(self, node) -> list:
        """A list expression's elements, ``*name`` spliced in, names resolved."""
        node = self.resolve(node)
        assert isinstance(node, ast.List), ast.dump(node)
        out = []
        for elt in node.elts:
            if isinstance(elt, ast.Starred):
                out += self.expand(elt.value)
            else:
                out.append(elt)
        return out

    def literal(self, node):
        return ast.literal_eval(self.resolve(node))

    def value(self, node, args: dict[str, str], share: Path):
        """What launch would make of a substitution or parameter value, for these arguments."""
        node = self.resolve(node)
        if isinstance(node, ast.Constant):
            return node.value
        if isinstance(node, ast.Dict):
            return {self.value(k, args, share): self.value(v, args, share)
                    for k, v in zip(node.keys, node.values)}
        if isinstance(node, ast.List):
            return [self.value(e, args, share) for e in node.elts]
        name = _name(node)
        if name == 'LaunchConfiguration':
            return args[self.literal(node.args[0])]
        if name == 'ParameterValue':
            value_type = self.resolve(_kw(node, 'value_type')).id
            text = self.text(node.args[0], args, share)
            # launch_ros reads a bool as YAML: PythonExpression's 'True'/'False'
            return {'float': float, 'int': int, 'str': str,
                    'bool': lambda t: {'true': True, 'false': False}[t.lower()]}[value_type](text)
        if name == 'FindPackageShare':
            assert self.literal(node.args[0]) == PACKAGE_NAME
            return str(share)
        if name == 'PathJoinSubstitution':
            return os.path.join(*self.value(node.args[0], args, share))
        if name == 'PythonExpression':  # launch evaluates the joined text with math imported
            return str(eval(self.text(node.args[0], args, share), {'math': math}))
        if name == 'EnvironmentVariable':
            return os.environ.get(self.literal(node.args[0]),
                                  self.literal(_kw(node, 'default_value')))
        raise AssertionError(f'no model of {ast.unparse(node)}')

    def text(self, node, args, share) -> str:
        value = self.value(node, args, share)
        return ''.join(value) if isinstance(value, list) else str(value)

    def default_arguments(self, share: Path = REPO_ROOT) -> dict[str, str]:
        return {name: self.text(_kw(c, 'default_value'), {}, share)
                for name, c in self.arguments.items()}

    def parameters(self, node_name: str, args: dict[str, str], share: Path = REPO_ROOT):
        """(params files, the overrides dict) a node gets."""
        entries = self.expand(_kw(self.nodes[node_name][1], 'parameters'))
        files = [self.value(e, args, share) for e in entries[:-1]]
        return files, self.value(entries[-1], args, share)


def _name(node) -> str | None:
    if isinstance(node, ast.Call):
        node = node.func
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return node.attr
    return None


def _kw(call: ast.Call, key: str):
    found = [k.value for k in call.keywords if k.arg == key]
    return found[0] if found else None


@pytest.fixture(scope='module')
def launch_file() -> LaunchFile:
    return LaunchFile()


def _entry_modules(setup_kwargs) -> dict[str, str]:
    return {e.split('=')[0].strip(): e.split('=')[1].strip().split(':')[0]
            for e in setup_kwargs['entry_points']['console_scripts']}


def _node_class(module: str) -> tuple[str, list[str]]:
    """(name given to super().__init__, base class names) of the class main() runs."""
    path = REPO_ROOT / Path(*module.split('.')).with_suffix('.py')
    tree = ast.parse(path.read_text())
    main = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == 'main')
    run = next(c for c in ast.walk(main) if isinstance(c, ast.Call) and _name(c) == 'run_node')
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == run.args[0].id)
    names = [ast.literal_eval(c.args[0]) for c in ast.walk(cls)
             if isinstance(c, ast.Call) and _name(c) == '__init__'
             and isinstance(c.func.value, ast.Call) and _name(c.func.value) == 'super']
    assert len(names) == 1, (module, names)
    return names[0], [_name(b) for b in cls.bases]


# --- the launch file against the package ---------------------------------------------------

def test_without_launch_it_raises_runtime_error_naming_orthosis_bringup():
    spec = importlib.util.spec_from_file_location('bringup_launch', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if importlib.util.find_spec('launch_ros') is not None:  # a ROS install: it builds
        assert type(module.generate_launch_description()).__name__ == 'LaunchDescription'
    else:
        with pytest.raises(RuntimeError, match='orthosis bringup'):
            module.generate_launch_description()


def test_its_imports_are_exec_depends_of_package_xml(package_xml):
    exec_depends = {e.text for e in package_xml.findall('exec_depend')}
    tree = ast.parse(LAUNCH_FILE.read_text())
    imported = {n.module.split('.')[0] for n in ast.walk(tree)
                if isinstance(n, ast.ImportFrom) and n.module}
    assert {'launch', 'launch_ros', 'lifecycle_msgs'} <= imported
    imported.discard(PACKAGE_NAME)  # its own package (the configuration check) is no dependency
    assert {ROSDEP_KEY_BY_IMPORT[m] for m in imported} <= exec_depends


def test_every_node_is_a_console_script_of_this_package(launch_file, setup_kwargs):
    scripts = set(_console_scripts(setup_kwargs))
    for name, (_, call) in launch_file.nodes.items():
        assert launch_file.literal(_kw(call, 'package')) == PACKAGE_NAME, name
        assert launch_file.literal(_kw(call, 'executable')) in scripts, name


def test_it_starts_the_nodes_bringup_starts(launch_file, setup_kwargs):
    modules = _entry_modules(setup_kwargs)
    started = {name: modules[launch_file.literal(_kw(call, 'executable'))]
               for name, (_, call) in launch_file.nodes.items()}
    assert started == run_graph.NODE_MODULES


def test_node_names_are_the_params_file_keys_and_the_node_classes_names(launch_file,
                                                                       setup_kwargs):
    assert set(launch_file.nodes) == set(yaml.safe_load(PARAMS_FILE.read_text()))
    modules = _entry_modules(setup_kwargs)
    for name, (_, call) in launch_file.nodes.items():
        node_name, _ = _node_class(modules[launch_file.literal(_kw(call, 'executable'))])
        assert node_name == name


def test_lifecycle_node_action_exactly_for_the_lifecycle_nodes(launch_file, setup_kwargs):
    modules = _entry_modules(setup_kwargs)
    lifecycle = set()
    for name, (_, call) in launch_file.nodes.items():
        _, bases = _node_class(modules[launch_file.literal(_kw(call, 'executable'))])
        assert _name(call) == ('LifecycleNode' if 'LifecycleNode' in bases else 'Node'), name
        if _name(call) == 'LifecycleNode':
            lifecycle.add(name)
            # launch_ros's LifecycleNode takes name and namespace as required keywords
            assert launch_file.literal(_kw(call, 'namespace')) == '', name
    assert lifecycle == {'safety_monitor', 'sim_driver'}


def test_params_file_is_the_installed_controller_yaml(launch_file, setup_kwargs):
    default = _kw(launch_file.arguments['params_file'], 'default_value')
    share = Path('/opt/prefix/share/orthosis_ros')
    relative = Path(launch_file.value(default, {}, share)).relative_to(share)
    installed = dict(setup_kwargs['data_files'])[os.path.join('share', PACKAGE_NAME,
                                                              relative.parent)]
    assert str(relative) in installed
    assert Path(bringup_config.default_params_file()) == REPO_ROOT / relative
    args = launch_file.default_arguments()
    for name in launch_file.nodes:
        files, _ = launch_file.parameters(name, args)
        assert files == [str(REPO_ROOT / relative)], name


# --- the launch file against orthosis bringup ----------------------------------------------

def _bringup_options() -> dict[str, argparse.Action]:
    return {a.dest: a for a in bringup.build_parser()._actions if a.dest != 'help'}


def test_launch_arguments_are_bringups_options_with_its_defaults(launch_file, monkeypatch):
    options = _bringup_options()
    assert set(BRINGUP_ONLY) <= set(options)
    assert set(launch_file.arguments) == set(options) - set(BRINGUP_ONLY)
    monkeypatch.delenv(EXECUTOR_ENV, raising=False)
    defaults = launch_file.default_arguments()
    for name in ('cycles', 'rate_hz', 'cycle_time_s', 'assist_level'):
        option = options[name]
        assert option.type(defaults[name]) == option.default, name
    assert defaults['executor'] == options['executor'].default
    # the phase source: bringup's defaults (the EKF on the wearer's cadence step)
    ns = bringup.build_parser().parse_args([])
    for name in ('estimator', 'cadence_schedule', 'stride_cv', 'min_phase_confidence'):
        assert defaults[name] == str(getattr(ns, name)), name
    assert launch_file.literal(_kw(launch_file.arguments['estimator'], 'choices')) \
        == list(bringup_config.ESTIMATOR_CHOICES)
    assert launch_file.literal(_kw(launch_file.arguments['executor'], 'choices')) \
        == list(EXECUTORS) == list(options['executor'].choices)
    # bringup: $ORTHOSIS_EXECUTOR, when set, wins over its default, as here
    monkeypatch.setenv(EXECUTOR_ENV, 'single')
    assert launch_file.default_arguments()['executor'] == 'single'


def test_every_node_process_gets_the_executor_argument(launch_file):
    args = {'executor': 'single'}
    for name, (_, call) in launch_file.nodes.items():
        env = launch_file.value(_kw(call, 'additional_env'), args, REPO_ROOT)
        assert env == {EXECUTOR_ENV: 'single'}, name


@pytest.mark.parametrize('argv', [[], ['--cycles', '3', '--rate-hz', '200', '--cycle-time-s',
                                       '4', '--assist-level', '0.25'], ['--paper-clock'],
                                  ['--estimator', 'clock'],
                                  ['--estimator', 'adaptive_oscillator', '--cadence-schedule',
                                   'constant:0.8', '--stride-cv', '0.02',
                                   '--min-phase-confidence', '0.3']])
def test_node_parameters_are_bringups_overrides(launch_file, argv):
    ns = bringup.build_parser().parse_args(argv)
    args = {name: str(getattr(ns, name)) for name in launch_file.arguments
            if name not in ('params_file', 'executor')}
    args['params_file'] = str(PARAMS_FILE)
    expected = bringup_config.overrides(ns)
    assert set(launch_file.nodes) == set(expected)
    for name in expected:
        _, params = launch_file.parameters(name, args)
        want = dict(expected[name])
        for (node, key), (in_bringup, in_launch) in START_UP_DIFFERENCES.items():
            if node == name:
                assert want[key] is in_bringup, (name, key)
                want[key] = in_launch
        assert params == want, name
        # rclpy refuses an int for a float parameter: the types must agree too
        assert {k: type(v) for k, v in params.items()} == {k: type(v) for k, v in want.items()}


# --- the lifecycle start-up ----------------------------------------------------------------

def _play(launch_file: LaunchFile, after=()):
    """Run the launch description's entities and event handlers on the lifecycle states.

    Entities run in order; each EmitEvent(ChangeState) is queued, and taken in turn through
    the steps of :data:`STEPS`, each step a StateTransition event offered to the registered
    OnStateTransition handlers (matched as launch_ros matches them: target node, start_state,
    goal_state; a handle_once handler is dropped once it fires). ``after``: (node, transition)
    requests made once launch is done, as a user might. Returns the states, the log of what
    happened in order, and the handlers never fired.
    """
    lifecycle = {var: name for name, (var, call) in launch_file.nodes.items()
                 if _name(call) == 'LifecycleNode'}
    states = {name: 'unconfigured' for name in lifecycle.values()}
    started, log, handlers, pending = set(), [], [], collections.deque()
    exits = []  # OnProcessExit handlers: (target node name, on_exit entities)

    def handler_fires(handler, name, start_state, goal_state) -> bool:
        h = handler.args[0]
        assert _name(h) == 'OnStateTransition', ast.unparse(h)
        target = _kw(h, 'target_lifecycle_node')
        assert isinstance(target, ast.Name) and target.id in lifecycle, ast.unparse(h)
        return lifecycle[target.id] == name and all(
            _kw(h, key) is None or launch_file.literal(_kw(h, key)) == label
            for key, label in (('start_state', start_state), ('goal_state', goal_state)))

    def change_state(name, transition):
        assert name in started, f'{transition} asked of {name}, which is not started'
        start, steps = STEPS[transition]
        assert states[name] == start, f'{transition} asked of {name} in state {states[name]}'
        log.append(('request', name, transition))
        for start_state, goal_state in steps:
            states[name] = goal_state
            log.append(('state', name, goal_state))
            for handler in list(handlers):
                if handler_fires(handler, name, start_state, goal_state):
                    once = _kw(handler.args[0], 'handle_once')
                    if once is not None and launch_file.literal(once):
                        handlers.remove(handler)
                    run(launch_file.expand(_kw(handler.args[0], 'entities')))

    def run(entities):
        for entity in entities:
            entity = launch_file.resolve(entity)
            kind = _name(entity)
            if kind in ('Node', 'LifecycleNode'):
                name = launch_file.literal(_kw(entity, 'name'))
                assert name not in started, f'{name} started twice'
                started.add(name)
                log.append(('start', name, None))
            elif kind == 'RegisterEventHandler' and _name(entity.args[0]) == 'OnProcessExit':
                h = entity.args[0]
                target = launch_file.resolve(_kw(h, 'target_action'))
                on_exit = launch_file.resolve(_kw(h, 'on_exit'))
                # a list of actions, or a function of (event, context) returning them
                exits.append((launch_file.literal(_kw(target, 'name')),
                              on_exit.id if isinstance(on_exit, ast.Name)
                              else launch_file.expand(on_exit)))
            elif kind == 'RegisterEventHandler':
                handlers.append(entity)
            elif kind == 'EmitEvent':
                event = _kw(entity, 'event')
                assert _name(event) == 'ChangeState', ast.unparse(event)
                matcher = _kw(event, 'lifecycle_node_matcher')
                assert _name(matcher) == 'matches_action', ast.unparse(event)
                transition = _kw(event, 'transition_id')
                assert ast.unparse(transition).startswith('Transition.TRANSITION_')
                pending.append((lifecycle[matcher.args[0].id], transition.attr))
            elif kind == 'OpaqueFunction':
                log.append(('opaque', _name(_kw(entity, 'function')), None))
            else:
                assert kind == 'DeclareLaunchArgument', ast.unparse(entity)

    run(launch_file.entities)
    while pending:
        change_state(*pending.popleft())
    for name, transition in after:
        change_state(name, transition)
        while pending:
            change_state(*pending.popleft())
    _play.exits = exits
    return states, log, handlers


def test_launch_configures_then_activates_monitor_then_driver_then_starts_the_gait(
        launch_file):
    states, log, handlers = _play(launch_file)
    assert states == {'safety_monitor': 'active', 'sim_driver': 'active'}
    requests = [(name, t) for kind, name, t in log if kind == 'request']
    assert requests == [('safety_monitor', 'TRANSITION_CONFIGURE'),
                        ('safety_monitor', 'TRANSITION_ACTIVATE'),
                        ('sim_driver', 'TRANSITION_CONFIGURE'),
                        ('sim_driver', 'TRANSITION_ACTIVATE')]
    assert {name for kind, name, _ in log if kind == 'start'} == set(launch_file.nodes)
    # the driver is configured with the monitor active; the gait starts with the driver active
    assert log.index(('state', 'safety_monitor', 'active')) \
        < log.index(('request', 'sim_driver', 'TRANSITION_CONFIGURE'))
    assert log.index(('state', 'sim_driver', 'active')) < log.index(('start', 'gait_phase', None))
    assert handlers == [], 'an event handler that never fired'


def test_the_gait_nodes_exit_shuts_the_launch_down(launch_file):
    """Issue 15: a finite gait ends the launch with status 0. The gait node exits 0 once it
    has finished (exit_when_finished, its own test in test_faults.py), and that exit is
    handled by a Shutdown action: launch ends."""
    _play(launch_file)
    exits = _play.exits
    assert [name for name, _ in exits] == ['gait_phase'], exits
    (_, on_exit), = exits
    # a function since the run under real `ros2 launch` (docs/ros2-launch.md): on Ctrl-C
    # launch is shutting down already, and a second Shutdown made launch_ros raise and the
    # launch exit 1; so the Shutdown is returned only while the launch is not shutting down
    assert on_exit == 'shutdown_when_gait_ends'
    spec = importlib.util.spec_from_file_location('bringup_launch_exit', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)

    class Shutdown:  # a stand-in where launch is not installed; the real one where it is
        def __init__(self, reason):
            self.reason = reason
    if getattr(module, 'Shutdown', None) is None:
        module.Shutdown = Shutdown

    class Context:
        def __init__(self, is_shutdown):
            self.is_shutdown = is_shutdown
    actions = module.shutdown_when_gait_ends(None, Context(False))
    assert [type(a).__name__ for a in actions] == ['Shutdown']
    assert module.shutdown_when_gait_ends(None, Context(True)) is None
    _, params = launch_file.parameters('gait_phase', launch_file.default_arguments())
    assert params['exit_when_finished'] is True and params['cycles'] == 2


def test_every_node_gets_the_same_run_token(launch_file):
    """The token is one launch argument (drawn once per launch by default) that every node
    gets: the driver refuses messages without it."""
    args = launch_file.default_arguments()
    token = args['run_token']
    assert token.startswith('run-') and len(token) == 20
    assert launch_file.default_arguments()['run_token'] != token  # drawn anew per launch
    for name in launch_file.nodes:
        _, params = launch_file.parameters(name, args)
        assert params['run_token'] == token, name


def test_launch_leaves_a_later_deactivation_alone(launch_file):
    after = [('sim_driver', 'TRANSITION_DEACTIVATE'), ('safety_monitor', 'TRANSITION_DEACTIVATE')]
    states, log, _ = _play(launch_file, after)
    assert states == {'safety_monitor': 'inactive', 'sim_driver': 'inactive'}
    assert log[-1] == ('state', 'safety_monitor', 'inactive')  # no reactivation, no new gait


def test_lifecycle_nodes_get_autostart_off_so_launch_asks_each_transition_once(launch_file):
    args = launch_file.default_arguments()
    for name, (_, call) in launch_file.nodes.items():
        _, params = launch_file.parameters(name, args)
        if _name(call) == 'LifecycleNode':
            assert params['autostart'] is False, name


# --- the nodes take the transitions launch asks for ----------------------------------------

def test_nodes_take_the_launch_transitions(launch_file, leased_domain, tmp_path):
    """Each lifecycle node, started with the launch file's parameters, goes through the
    change_state calls launch_ros makes, in the launch file's order, and publishes the
    transition events its handlers match."""
    import rclpy
    from lifecycle_msgs.msg import Transition, TransitionEvent
    from lifecycle_msgs.srv import ChangeState, GetState

    args = launch_file.default_arguments()
    requests = [(name, t) for kind, name, t in _play(launch_file)[1] if kind == 'request']
    names = sorted({name for name, _ in requests})
    procs, logs, events, subs = {}, {}, {name: [] for name in names}, []
    rclpy.init()
    node = rclpy.create_node('launch_transition_probe')

    def output(name):
        return logs[name].read_text()[-2000:]

    def spin_until(pred, timeout_s):
        end = time.monotonic() + timeout_s
        while not pred() and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        return pred()

    clients = {}

    def client(srv_type, service):
        if service not in clients:
            clients[service] = node.create_client(srv_type, service)
        return clients[service]

    def call(srv_type, service, request, name, timeout_s=30.0, resend_s=None):
        """``resend_s``: re-send an idempotent request not answered that long. A server whose
        response writer has not matched a new client's reader yet drops the response
        (rmw_fastrtps: "failed to send response"); wait_for_service sees only the request
        side."""
        cli = client(srv_type, service)
        assert cli.wait_for_service(timeout_sec=timeout_s), (service, output(name))
        end = time.monotonic() + timeout_s
        while True:
            fut = cli.call_async(request)
            wait = min(resend_s or timeout_s, max(0.0, end - time.monotonic()))
            if spin_until(fut.done, wait) or time.monotonic() >= end:
                break
        assert fut.done(), (service, output(name))
        return fut.result()

    try:
        for name in names:
            files, params = launch_file.parameters(name, args)
            # launch_ros hands a Node's parameter dict over as a params file of its own
            overrides = tmp_path / f'{name}.yaml'
            overrides.write_text(yaml.safe_dump({f'/{name}': {'ros__parameters': params}}))
            cmd = [sys.executable, '-m', run_graph.NODE_MODULES[name], '--ros-args',
                   '-r', f'__node:={name}']
            for f in [*files, overrides]:
                cmd += ['--params-file', str(f)]
            logs[name] = tmp_path / f'{name}.log'
            with open(logs[name], 'w') as log:
                procs[name] = subprocess.Popen(
                    cmd, env=dict(os.environ, **{EXECUTOR_ENV: args['executor']}),
                    start_new_session=True, stdout=log, stderr=subprocess.STDOUT)
            subs.append(node.create_subscription(
                TransitionEvent, f'/{name}/transition_event',
                lambda m, n=name: events[n].append((m.start_state.label, m.goal_state.label)),
                10))
        for name in names:  # every client made now: matched long before its first call
            client(GetState, f'/{name}/get_state')
            client(ChangeState, f'/{name}/change_state')
        for name in names:  # autostart off: nothing until asked
            state = call(GetState, f'/{name}/get_state', GetState.Request(), name,
                         resend_s=2.0)
            assert state.current_state.label == 'unconfigured', (name, output(name))
        assert spin_until(lambda: all(s.get_publisher_count() for s in subs), 10.0)
        for name, transition in requests:
            req = ChangeState.Request(transition=Transition(id=getattr(Transition, transition)))
            assert call(ChangeState, f'/{name}/change_state', req, name).success, \
                (name, transition, output(name))
            want = STEPS[transition][1]
            assert spin_until(lambda: events[name][-len(want):] == want, 10.0), \
                (name, transition, events[name])
        for name in names:
            state = call(GetState, f'/{name}/get_state', GetState.Request(), name,
                         resend_s=2.0)
            assert state.current_state.label == 'active', (name, output(name))
    finally:
        run_session.stop_process_groups(list(procs.values()))
        node.destroy_node()
        rclpy.try_shutdown()


# --- the configuration is checked before anything starts -----------------------------------

def _launch_module():
    spec = importlib.util.spec_from_file_location('bringup_launch_checked', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_configuration_is_checked_before_any_node_or_transition(launch_file):
    _, log, _ = _play(launch_file)
    assert log[0] == ('opaque', 'check_configuration', None), log[:3]
    assert sum(kind == 'opaque' for kind, _, _ in log) == 1
    # the function it runs is the launch file's own, and it checks every argument the nodes
    # get against the tables (executor is an environment variable, checked by each node)
    func = next(n for n in launch_file.tree.body
                if isinstance(n, ast.FunctionDef) and n.name == 'check_configuration')
    call = next(c for c in ast.walk(func)
                if isinstance(c, ast.Call) and _name(c) == 'check_launch_arguments')
    passed = [ast.literal_eval(a.slice) for a in call.args]
    assert passed == ['params_file', 'cycles', 'rate_hz', 'cycle_time_s', 'assist_level',
                      'estimator', 'cadence_schedule', 'stride_cv', 'min_phase_confidence']
    # run_token: a free string drawn per launch (issue 15), nothing to check before start
    assert set(passed) == set(launch_file.arguments) - {'executor', 'run_token'}
    assert any(isinstance(c, ast.Call) and _name(c) == 'loopback_environment'
               for c in ast.walk(func))


class _Context:
    def __init__(self, configurations):
        self.launch_configurations = configurations


def test_check_configuration_passes_the_defaults_and_sets_the_loopback_profile(launch_file,
                                                                             monkeypatch):
    module = _launch_module()
    monkeypatch.setattr(module, 'SetEnvironmentVariable', lambda name, value: (name, value),
                        raising=False)
    monkeypatch.delenv('FASTRTPS_DEFAULT_PROFILES_FILE', raising=False)
    actions = dict(module.check_configuration(_Context(launch_file.default_arguments())))
    profile = str(REPO_ROOT / 'config' / 'fastdds_loopback.xml')
    assert actions == {'FASTRTPS_DEFAULT_PROFILES_FILE': profile,
                       'FASTDDS_DEFAULT_PROFILES_FILE': profile,
                       'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT'}
    # a profile of the user's own is left alone (opening the network on purpose)
    monkeypatch.setenv('FASTRTPS_DEFAULT_PROFILES_FILE', '/somewhere/own_profile.xml')
    assert module.check_configuration(_Context(launch_file.default_arguments())) == []


@pytest.mark.parametrize('change, expected', [
    ({'params_file': '/nonexistent/controller.yaml'}, 'no such params file'),
    ({'rate_hz': '5000.0'}, 'rate_hz: 5000.0 is outside the range'),
    ({'cycles': 'two'}, "cycles:='two': not an integer"),
    ({'cycle_time_s': '8.005'}, 'whole number of ticks'),
    ({'estimator': 'kalman'}, "estimator:='kalman': estimator kalman: unknown; allowed: clock"),
    ({'cadence_schedule': 'step:1.0,fast@8s'}, "piece 'fast@8s'"),
    ({'cadence_schedule': 'none'}, "estimator ekf needs the wearer's sensors"),
    ({'stride_cv': '0.5'}, 'sim_driver.stride_cv: 0.5 is outside the range'),
    ({'min_phase_confidence': 'high'}, "min_phase_confidence:='high': not a number"),
])
def test_check_configuration_refuses_with_one_line_and_status_2(launch_file, tmp_path,
                                                                change, expected):
    args = dict(launch_file.default_arguments(), **change)
    script = tmp_path / 'run_check.py'
    script.write_text(
        'import importlib.util, sys\n'
        f'spec = importlib.util.spec_from_file_location("l", {str(LAUNCH_FILE)!r})\n'
        'm = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)\n'
        'class C: pass\n'
        f'c = C(); c.launch_configurations = {args!r}\n'
        'm.check_configuration(c)\n'
        'print("not refused")\n')
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                         timeout=60)
    lines = [x for x in (res.stdout + res.stderr).splitlines() if x.strip()]
    assert res.returncode == 2, res.stdout + res.stderr
    assert len(lines) == 1 and lines[0].startswith('bringup.launch.py: error: '), lines
    assert expected in lines[0]
    assert 'Traceback' not in res.stderr


def test_check_launch_arguments_is_bringups_check(launch_file):
    """The launch file's values go through the same tables as bringup's options."""
    args = launch_file.default_arguments()
    values = bringup_config.check_launch_arguments(args['params_file'], args['cycles'],
                                                   args['rate_hz'], args['cycle_time_s'],
                                                   args['assist_level'], args['estimator'],
                                                   args['cadence_schedule'], args['stride_cv'],
                                                   args['min_phase_confidence'])
    ns = bringup.build_parser().parse_args([])
    assert values == bringup_config.check_configuration(str(PARAMS_FILE),
                                                        bringup_config.overrides(ns))
    assert values['sim_driver']['patient_share'] == 0.0
    assert values['gait_phase']['cycles'] == 2
