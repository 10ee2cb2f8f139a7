"""Launch the assist controller against the simulated driver (ROS installs with `launch`).

``ros2 launch orthosis_ros bringup.launch.py [cycles:=2] [rate_hz:=100.0] [cycle_time_s:=8.0]
[assist_level:=1.0] [estimator:=ekf] [cadence_schedule:=step:1.0,1.15@8s] [stride_cv:=0.0]
[min_phase_confidence:=0.5] [params_file:=...] [executor:=events|single]``

``estimator:=clock cadence_schedule:=none`` is the paper's fixed playback (bringup's
``--paper-clock``).

The nodes, parameters and executor of ``orthosis bringup --mode multi`` (same names and
defaults; the params file is the installed config/controller.yaml unless given), without its
summary, --record and --rerun. ``cycles:=0`` runs the gait until stopped.

Start-up differs where bringup's own process did the work: launch configures and then
activates the lifecycle nodes (their ``autostart`` is off, so each transition is asked for
once), the safety monitor before the driver, and starts the gait-phase node (publishing at
once) when the driver is active. Each step happens once: a later deactivation is left alone.

Before any node, :func:`check_configuration` (an OpaqueFunction, once the arguments are
known) checks the params file and the arguments against the nodes' ParamSpec tables, as
``orthosis bringup`` does (``orthosis_ros.commands.bringup_config.check_launch_arguments``): a bad
one is one line on stderr and exit status 2, no node started. It also sets the Fast DDS
loopback profile (``config/fastdds_loopback.xml``, :mod:`orthosis_ros.ros.transport`) for
every node process, unless ``FASTRTPS_DEFAULT_PROFILES_FILE`` names a profile of your own.
The end of a finite gait is a state, not a fault (issue 15): the gait-phase node publishes
``gait/finished``, the driver ramps its hold to zero torque, and the node exits 0 a second
later (``exit_when_finished``); its exit shuts the whole launch down, so ``cycles:=N`` ends
with status 0. ``run_token`` (default: a random one per launch, drawn once) is given to every
node: the driver refuses commands, references and heartbeats without it.

The PyPI wheels ship no ``launch``/``launch_ros``: there, generate_launch_description raises
RuntimeError, and ``orthosis bringup`` does the same job.
"""

import os
import sys

try:
    from launch import LaunchDescription
    from launch.actions import (DeclareLaunchArgument, EmitEvent, OpaqueFunction,
                                RegisterEventHandler, SetEnvironmentVariable, Shutdown)
    from launch.event_handlers import OnProcessExit
    from launch.events import matches_action
    from launch.substitutions import (EnvironmentVariable, LaunchConfiguration,
                                      PathJoinSubstitution, PythonExpression)
    from launch_ros.actions import LifecycleNode, Node
    from launch_ros.event_handlers import OnStateTransition
    from launch_ros.events.lifecycle import ChangeState
    from launch_ros.parameter_descriptions import ParameterValue
    from launch_ros.substitutions import FindPackageShare
    from lifecycle_msgs.msg import Transition
except ImportError:  # the PyPI wheels ship no launch package
    LaunchDescription = SetEnvironmentVariable = None


def check_configuration(context, *_args, **_kwargs):
    """The params file and the launch arguments, checked before any node starts; then the
    loopback DDS environment for the node processes (SetEnvironmentVariable actions).

    A bad configuration prints one line and ends launch with exit status 2 at once: nothing
    has been started yet, and launch itself would turn an exception into status 1.
    """
    from orthosis_ros.commands.bringup_config import check_launch_arguments
    from orthosis_ros.ros.param_file import EXIT_STATUS, ConfigError
    from orthosis_ros.ros.transport import loopback_environment

    cfg = context.launch_configurations
    try:
        check_launch_arguments(cfg["params_file"], cfg["cycles"], cfg["rate_hz"],
                               cfg["cycle_time_s"], cfg["assist_level"], cfg["estimator"],
                               cfg["cadence_schedule"], cfg["stride_cv"],
                               cfg["min_phase_confidence"])
    except ConfigError as exc:
        print(f"bringup.launch.py: error: {' '.join(str(exc).split())}", file=sys.stderr,
              flush=True)
        os._exit(EXIT_STATUS)
    return [SetEnvironmentVariable(name, value)
            for name, value in loopback_environment(os.environ).items()]


def shutdown_when_gait_ends(_event, context):
    """The gait-phase node has exited: shut the launch down, unless it is shutting down
    already (then a second Shutdown event would stop launch_ros's ROS adapter twice, which
    raises "Cannot shutdown a ROS adapter that is not running" and makes the exit status 1)."""
    if context.is_shutdown:
        return None
    return [Shutdown(reason="the gait has finished")]


def generate_launch_description():
    if LaunchDescription is None:
        raise RuntimeError("the ROS 2 launch package is not installed; use `orthosis bringup`")
    arguments = [
        DeclareLaunchArgument("cycles", default_value="2",
                              description="gait cycles to run; 0 runs until stopped"),
        DeclareLaunchArgument("rate_hz", default_value="100.0", description="control rate"),
        DeclareLaunchArgument("cycle_time_s", default_value="8.0",
                              description="gait cycle time (s)"),
        DeclareLaunchArgument("assist_level", default_value="1.0",
                              description="share of the required knee torque the device gives"),
        DeclareLaunchArgument(
            "estimator", default_value="ekf",
            choices=["clock", "phase_portrait", "ekf", "adaptive_oscillator"],
            description="gait phase source: an estimator on the wearer's thigh IMU and foot "
                        "switches, or clock (with cadence_schedule:=none: the paper's fixed "
                        "playback)"),
        DeclareLaunchArgument(
            "cadence_schedule", default_value="step:1.0,1.15@8s",
            description="the simulated wearer's cadence schedule (factors of the nominal "
                        "cadence, e.g. constant:0.8); none: no wearer"),
        DeclareLaunchArgument("stride_cv", default_value="0.0",
                              description="the wearer's stride-to-stride variability"),
        DeclareLaunchArgument(
            "min_phase_confidence", default_value="0.5",
            description="with an estimator: stop assist while its confidence is below this"),
        DeclareLaunchArgument(
            "params_file",
            default_value=PathJoinSubstitution([FindPackageShare("orthosis_ros"), "config",
                                                "controller.yaml"]),
            description="ros2 params file of the four nodes"),
        DeclareLaunchArgument(
            "executor", default_value=EnvironmentVariable("ORTHOSIS_EXECUTOR",
                                                          default_value="events"),
            choices=["events", "single"],
            description="each node process's executor: rclpy's EventsExecutor or "
                        "SingleThreadedExecutor"),
        DeclareLaunchArgument(
            "run_token",
            # a launch argument's default is substituted once: every node gets the same
            default_value=PythonExpression(["'run-' + __import__('secrets').token_hex(8)"]),
            description="the token every command, reference and heartbeat of this run "
                        "carries (the driver refuses messages without it)"),
    ]
    params_file = LaunchConfiguration("params_file")
    rate_hz = ParameterValue(LaunchConfiguration("rate_hz"), value_type=float)
    cycle_time_s = ParameterValue(LaunchConfiguration("cycle_time_s"), value_type=float)
    executor_env = {"ORTHOSIS_EXECUTOR": LaunchConfiguration("executor")}
    run_token = ParameterValue(LaunchConfiguration("run_token"), value_type=str)
    # the phase source, as orthosis bringup's overrides set it (every parameter, whichever
    # the source): an estimator needs the wearer's sensors, the clock assists on the table
    estimator = LaunchConfiguration("estimator")
    schedule = LaunchConfiguration("cadence_schedule")
    estimating = ParameterValue(PythonExpression(["'", estimator, "' != 'clock'"]),
                                value_type=bool)

    safety_monitor = LifecycleNode(
        package="orthosis_ros", executable="safety_monitor", name="safety_monitor",
        namespace="", output="screen", additional_env=executor_env,
        parameters=[params_file, {
            "rate_hz": rate_hz, "cycle_time_s": cycle_time_s, "run_token": run_token,
            "autostart": False,
            "min_phase_confidence": ParameterValue(PythonExpression([
                "0.0 if '", estimator, "' == 'clock' else float(",
                LaunchConfiguration("min_phase_confidence"), ")"]), value_type=float)}])
    sim_driver = LifecycleNode(
        package="orthosis_ros", executable="sim_driver", name="sim_driver",
        namespace="", output="screen", additional_env=executor_env,
        parameters=[params_file, {
            "rate_hz": rate_hz, "cycle_time_s": cycle_time_s, "run_token": run_token,
            "patient_share": ParameterValue(
                PythonExpression(["1.0 - float(", LaunchConfiguration("assist_level"), ")"]),
                value_type=float),
            "autostart": False,
            "wearer": ParameterValue(PythonExpression(["'", schedule, "'.lower() != 'none'"]),
                                     value_type=bool),
            "cadence_schedule": ParameterValue(schedule, value_type=str),
            "stride_cv": ParameterValue(LaunchConfiguration("stride_cv"), value_type=float)}])
    dynamics = Node(
        package="orthosis_ros", executable="dynamics", name="dynamics",
        output="screen", additional_env=executor_env,
        parameters=[params_file, {
            "rate_hz": rate_hz, "cycle_time_s": cycle_time_s, "run_token": run_token,
            "assist_level": ParameterValue(LaunchConfiguration("assist_level"),
                                           value_type=float),
            "phase_source": ParameterValue(PythonExpression([
                "'table' if '", estimator, "' == 'clock' else 'estimate'"]), value_type=str)}])
    gait_phase = Node(
        package="orthosis_ros", executable="gait_phase", name="gait_phase",
        output="screen", additional_env=executor_env,
        parameters=[params_file, {
            "rate_hz": rate_hz, "cycle_time_s": cycle_time_s, "run_token": run_token,
            "cycles": ParameterValue(LaunchConfiguration("cycles"), value_type=int),
            "autostart": True, "exit_when_finished": True,
            "estimator": ParameterValue(estimator, value_type=str),
            # the simulated wearer starts walking at the gait's phase 0 with the gait
            "known_start": estimating}])

    return LaunchDescription([
        *arguments,
        # before anything starts: the configuration, and the loopback-only DDS profile
        OpaqueFunction(function=check_configuration),
        # safety monitor: configure (below), then activate once configured
        RegisterEventHandler(OnStateTransition(
            target_lifecycle_node=safety_monitor, start_state="configuring",
            goal_state="inactive", handle_once=True,
            entities=[EmitEvent(event=ChangeState(
                lifecycle_node_matcher=matches_action(safety_monitor),
                transition_id=Transition.TRANSITION_ACTIVATE))])),
        # the driver is configured once the monitor guards it
        RegisterEventHandler(OnStateTransition(
            target_lifecycle_node=safety_monitor, start_state="activating",
            goal_state="active", handle_once=True,
            entities=[EmitEvent(event=ChangeState(
                lifecycle_node_matcher=matches_action(sim_driver),
                transition_id=Transition.TRANSITION_CONFIGURE))])),
        RegisterEventHandler(OnStateTransition(
            target_lifecycle_node=sim_driver, start_state="configuring",
            goal_state="inactive", handle_once=True,
            entities=[EmitEvent(event=ChangeState(
                lifecycle_node_matcher=matches_action(sim_driver),
                transition_id=Transition.TRANSITION_ACTIVATE))])),
        # the gait starts once the driver steps the plant
        RegisterEventHandler(OnStateTransition(
            target_lifecycle_node=sim_driver, start_state="activating",
            goal_state="active", handle_once=True, entities=[gait_phase])),
        # the end of a finite gait ends the launch (the node exits 0 once it has finished);
        # not when launch is already shutting down (Ctrl-C): a second Shutdown then made
        # launch_ros's adapter raise and the launch exit 1
        RegisterEventHandler(OnProcessExit(
            target_action=gait_phase, on_exit=shutdown_when_gait_ends)),
        safety_monitor,
        sim_driver,
        dynamics,
        EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(safety_monitor),
                                    transition_id=Transition.TRANSITION_CONFIGURE)),
    ])
