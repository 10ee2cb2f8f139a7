"""``orthosis bringup``: all nodes against the simulated driver for N gait cycles, then a summary.

``--mode single`` runs every node in one process and one executor (no DDS hop on the control
path); ``--mode multi`` starts each node as its own process with the same params file;
``--mode loop`` starts the control-loop node (:mod:`orthosis_ros.nodes.control_loop`: the
four nodes' parts called in one real-time loop, topics for observation only) as one process,
its parameters mapped from the params file's four sections (:func:`loop_params_file`). Each
way this process records the topics and prints the knee tracking RMS error, peak torques, the
minimum DBM and the safety events. Ctrl-C stops everything.

``--record BAG`` writes every orthosis topic (:data:`RECORD_TOPICS`) to a rosbag2-compatible
MCAP bag through the recorder node (:mod:`orthosis_ros.nodes.recorder`), in this process's
executor; in multi mode the gait starts once every recorded topic is matched to its publisher.
The bag's custom_data holds the body, gait and mechanism YAML and the node parameters
(:mod:`orthosis_ros.recording.run_config`), so it can be recomputed after config/ has changed.
``--rerun connect [URL] | serve [PORT] | save PATH`` streams knee angle, torque, power, ZMP and
safety changes to rerun (:class:`orthosis_ros.recording.rerun_export.LiveStream`; serve binds
127.0.0.1).

The phase source (issue 11). By default a simulated wearer in the driver walks on
``--cadence-schedule`` (:data:`DEFAULT_CADENCE_SCHEDULE`: one stride at the nominal cadence,
then 25 % faster; :func:`orthosis_ros.sim.wearer.parse_cadence_schedule`), seen through the
orthosis's sensors; ``--estimator`` (:data:`DEFAULT_ESTIMATOR`: the EKF, which meets the
issue's targets in benchmarks/bench_phase.py) estimates the phase from them, told that the walk
starts at the gait's phase 0 with the gait (``--unknown-start``: not told), the dynamics node
assists at the estimated phase and cadence, and the safety monitor stops assist while the
estimate's confidence is below ``--min-phase-confidence``. The summary then also gives the
phase error against the wearer's truth, before and after the schedule's first change, the
re-convergence and the cadence followed. ``--estimator clock`` with a schedule: the clock
against the wearer, the baseline. ``--paper-clock`` (``--estimator clock --cadence-schedule
none``): the paper's fixed playback, no wearer. ``--mode loop`` runs no estimator: on the
defaults it plays the paper's clock and says so; asked for an estimator it refuses.
"""

from __future__ import annotations

import argparse
import collections
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from ..ros import topics

#: the gait-phase sources (orthosis_ros.control.phase.ESTIMATORS, named here so that the CLI
#: needs no numpy import to build its parser)
ESTIMATOR_CHOICES = ("clock", "phase_portrait", "ekf", "adaptive_oscillator")

NODE_MODULES = {
    "gait_phase": "orthosis_ros.nodes.gait_phase",
    "dynamics": "orthosis_ros.nodes.dynamics_node",
    "safety_monitor": "orthosis_ros.nodes.safety_monitor",
    "sim_driver": "orthosis_ros.nodes.sim_driver",
}

#: Every topic the orthosis nodes publish (absolute name at the root namespace -> type), as
#: ``--record`` writes them (under ``--namespace NS``: ``/NS`` + the name).
RECORD_TOPICS: dict[str, str] = {
    "/" + topics.GAIT_REFERENCE: "trajectory_msgs/msg/JointTrajectory",
    "/" + topics.GAIT_PHASE: "std_msgs/msg/Float64MultiArray",
    "/" + topics.JOINT_STATES: "sensor_msgs/msg/JointState",
    "/" + topics.MOTOR_STATES: "sensor_msgs/msg/JointState",
    "/" + topics.KNEE_COMMAND: "sensor_msgs/msg/JointState",
    "/" + topics.MOTOR_COMMAND: "sensor_msgs/msg/JointState",
    "/" + topics.DRIVER_STATUS: "std_msgs/msg/Float64MultiArray",
    "/" + topics.DYNAMICS_OUTPUT: "std_msgs/msg/Float64MultiArray",
    "/" + topics.ZMP: "geometry_msgs/msg/PointStamped",
    "/" + topics.DBM: "std_msgs/msg/Float64",
    "/" + topics.SAFETY_STATE: "diagnostic_msgs/msg/DiagnosticStatus",
    "/" + topics.DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    "/" + topics.DESIGN_TOPIC: "std_msgs/msg/String",  # the optimiser's design YAML, an input
}

#: Recorded topics that are inputs of the run (no node of it publishes them).
RECORDED_INPUTS = ("/" + topics.DESIGN_TOPIC,)


#: The control path: topic -> (publishing node, subscribing nodes). Before the gait starts,
#: every one of these is matched at both ends (:func:`unmatched`).
PIPELINE: dict[str, tuple[str, tuple[str, ...]]] = {
    "/" + topics.GAIT_REFERENCE: ("gait_phase", ("dynamics", "safety_monitor", "sim_driver")),
    "/" + topics.KNEE_COMMAND: ("dynamics", ("safety_monitor", "sim_driver")),
    "/" + topics.JOINT_STATES: ("sim_driver", ("dynamics", "safety_monitor")),
    "/" + topics.SAFETY_STATE: ("safety_monitor", ("dynamics", "sim_driver")),
}

#: Which node publishes each recorded topic (the design is an input).
PUBLISHER_OF: dict[str, str] = {
    "/" + topics.GAIT_REFERENCE: "gait_phase", "/" + topics.GAIT_PHASE: "gait_phase",
    "/" + topics.JOINT_STATES: "sim_driver", "/" + topics.DRIVER_STATUS: "sim_driver",
    "/" + topics.MOTOR_STATES: "sim_driver",
    "/" + topics.KNEE_COMMAND: "dynamics", "/" + topics.MOTOR_COMMAND: "dynamics",
    "/" + topics.DYNAMICS_OUTPUT: "dynamics", "/" + topics.ZMP: "safety_monitor",
    "/" + topics.DBM: "safety_monitor", "/" + topics.SAFETY_STATE: "safety_monitor",
    "/" + topics.DIAGNOSTICS: "safety_monitor",
}


def check_namespace(namespace: str) -> str:
    """``--namespace`` as an absolute ROS namespace (``""``: the root); ValueError, naming the
    value and the rule, if it is not one (ROS names: tokens of letters, digits and single
    underscores, not starting with a digit, between ``/``)."""
    import re
    ns = namespace.strip()
    if ns in ("", "/"):
        return ""
    token = r"[A-Za-z_][A-Za-z0-9_]*"
    if not re.fullmatch(rf"/?{token}(/{token})*", ns) or "__" in ns \
            or ns.rstrip("/").endswith("_"):
        raise ValueError(f"--namespace {namespace!r} is not a ROS namespace (tokens of letters, "
                         "digits and single underscores between '/', e.g. /left_leg)")
    return "/" + ns.lstrip("/")


def with_namespace(name: str, namespace: str) -> str:
    """A root-namespace absolute name of :data:`RECORD_TOPICS` (``/joint_states``) in
    ``namespace`` (``/left_leg/joint_states``)."""
    return topics.in_namespace(name.lstrip("/"), namespace)


def without_namespace(name: str, namespace: str) -> str:
    """The inverse of :func:`with_namespace` (a name outside ``namespace`` is returned as is)."""
    if namespace and name.startswith(namespace + "/"):
        return name[len(namespace):]
    return name


def stop_process_groups(procs, timeout_s: float = 5.0) -> None:
    """SIGINT each node process group still running, SIGKILL the ones not gone after timeout_s."""
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


#: (topic, node) pairs of :data:`PIPELINE` the node subscribes to only in some configurations:
#: the dynamics node reads the measured knees only with PD feedback or the measured-state mode.
OPTIONAL_SUBSCRIPTIONS = {("/" + topics.JOINT_STATES, "dynamics")}


def required_matches(local_topics=(), reported=None) -> dict[str, dict[str, dict[str, int]]]:
    """Per node, the matched endpoints each of its topics needs before the gait starts.

    ``local_topics``: topics this process subscribes to (each adds one subscription to its
    publisher's count). ``reported``: the nodes' connection reports so far; an
    :data:`OPTIONAL_SUBSCRIPTIONS` pair counts only when its node reports that subscription
    (or has not reported yet). Shape as :func:`orthosis_ros.ros.graph.connection_counts`.
    """
    reported = reported or {}
    req = {name: {"pub": {}, "sub": {}} for name in NODE_MODULES}
    for topic, (pub, subs) in PIPELINE.items():
        subs = [s for s in subs if (topic, s) not in OPTIONAL_SUBSCRIPTIONS
                or s not in reported or topic in reported[s]["sub"]]
        req[pub]["pub"][topic] = len(subs)
        for sub in subs:
            req[sub]["sub"][topic] = 1
    for topic in local_topics:
        if topic in PUBLISHER_OF:
            pubs = req[PUBLISHER_OF[topic]]["pub"]
            pubs[topic] = pubs.get(topic, 0) + 1
    return req


def unmatched(required: dict, reported: dict) -> list[str]:
    """What is not matched yet: ``"node pub|sub topic n/needed"`` (or ``"node: no report"``)."""
    out = []
    for name, need in required.items():
        got = reported.get(name)
        if got is None:
            out.append(f"{name}: no report")
            continue
        for kind in ("pub", "sub"):
            for topic, n in need[kind].items():
                have = got[kind].get(topic, 0)
                if have < n:
                    out.append(f"{name} {kind} {topic} {have}/{n}")
    return out


EXECUTORS = ("events", "single")


def make_executor(kind: str):
    """``"events"``: rclpy.experimental.EventsExecutor (callbacks from the middleware's event
    queue, no wait set rebuilt per callback); ``"single"``: SingleThreadedExecutor."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    if kind == "single":
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor()
    raise ValueError(f"executor must be one of {EXECUTORS}, got {kind!r}")


def _drain(executor, rec, quiet_s: float = 0.5, limit_s: float = 2.0) -> None:
    """Spin until the monitor's outputs of every reference tick have arrived (its DBM count
    reaches the reference count), or nothing came for ``quiet_s``: the last node of the chain
    runs behind the first, and stopping 50 ms after the last reference lost its last ~45 /zmp
    and DBM messages from a multi-mode bag. Multi mode only: in one process the executor has
    already delivered them, and the driver's ticks go on, so the count is no end mark there."""
    start = last_t = time.monotonic()
    last_n = rec.stats.n_dbm
    while rec.stats.n_dbm < rec.n_reference and time.monotonic() - start < limit_s:
        executor.spin_once(timeout_sec=0.01)
        if rec.stats.n_dbm != last_n:
            last_n, last_t = rec.stats.n_dbm, time.monotonic()
        elif time.monotonic() - last_t > quiet_s:
            return


def recorder_parameters(bag_path: str, namespace: str = "") -> dict:
    """Parameters of the recorder node for ``--record`` (the topics in ``namespace``)."""
    return {"bag_path": str(bag_path),
            "topics": [with_namespace(t, namespace) for t in RECORD_TOPICS],
            "types": list(RECORD_TOPICS.values()), "flush_interval_s": 1.0}


def default_params_file() -> str:
    from ..ros.params import config_path
    return config_path("controller.yaml")


def config_files(params_file: str) -> dict[str, str]:
    """body/gait/mechanism file the nodes load: the params file's dynamics *_file, or config/."""
    import yaml

    from ..ros.paths import config_path
    from ..recording.run_config import CONFIG_FILES
    data = yaml.safe_load(Path(params_file).read_text(encoding="utf-8")) or {}
    dyn = (data.get("dynamics") or {}).get("ros__parameters") or {}
    return {key: dyn.get(f"{key}_file") or str(config_path(name))
            for key, name in CONFIG_FILES.items()}


#: the control loop's node module (``--mode loop``), whose params section is optional
LOOP_MODULE = "orthosis_ros.nodes.control_loop"


def node_spec_tables(loop: bool = False) -> dict:
    """Each node's ParamSpec table (its module's ``SPECS``; read without importing it, see
    :func:`orthosis_ros.ros.param_file.module_specs`); with ``loop``, the control loop's too
    (its table is composed from the others': that one imports its module)."""
    from ..ros.param_file import module_specs
    tables = {name: module_specs(module) for name, module in NODE_MODULES.items()}
    if loop:
        tables["control_loop"] = module_specs(LOOP_MODULE)
    return tables


def _has_loop_section(params_file: str) -> bool:
    from ..ros.param_file import ConfigError, load_params_file, node_key_matches
    try:
        sections = load_params_file(params_file).sections
    except ConfigError:
        return False  # check_system says what is wrong
    return any(node_key_matches(key, "/control_loop") for key, _line, _v in sections)


def check_configuration(params_file: str, ov: dict[str, dict], mode: str = "single"
                        ) -> dict[str, dict]:
    """The params file and the values bringup (or the launch file) sets on top of it, checked
    against every node's table before anything starts; returns each node's effective values.
    A ``control_loop`` section (the loop's own parameters, ``--mode loop``) is checked against
    the loop's table in every mode (only then is the loop's module imported, ~1-3 s; the loop
    process checks the file bringup writes for it again before it starts).

    With ``mode`` ``"loop"`` the nodes' sections are checked with the control loop's
    ``rate_hz`` range (to 2 kHz: the loop has no executor or DDS hop inside a tick); in the
    node-graph modes a rate above the nodes' range is refused with that reason.

    Raises
    ------
    orthosis_ros.ros.param_file.ConfigError
        One line: file, node and key, value, what is allowed.
    """
    from ..ros.param_file import ConfigError, check_system, module_specs
    loop = mode == "loop"
    tables = node_spec_tables(loop=loop or _has_loop_section(params_file))
    rates = {node: values["rate_hz"] for node, values in ov.items() if "rate_hz" in values}
    if loop:
        loop_rate = tables["control_loop"]["rate_hz"]
        tables = {node: dict(table, rate_hz=loop_rate) if "rate_hz" in table else table
                  for node, table in tables.items()}
    else:
        node_hi = min(tables[name]["rate_hz"].hi for name in NODE_MODULES)
        for node, rate in rates.items():
            if isinstance(rate, (int, float)) and rate > node_hi:
                loop_hi = module_specs(LOOP_MODULE)["rate_hz"].hi
                lo = tables[node]["rate_hz"].lo
                raise ConfigError(
                    f"orthosis bringup options: {node}.rate_hz: {rate!r} is outside the range; "
                    f"allowed: a double in [{lo!r}, {node_hi!r}] in --mode {mode} (each tick "
                    f"crosses the executor and DDS five or six times: CPU-bound from 500 Hz); "
                    f"--mode loop runs up to {loop_hi:g} Hz")
    return check_system([params_file], tables, ov,
                        override_source="orthosis bringup options")


def check_launch_arguments(params_file: str, cycles: str, rate_hz: str, cycle_time_s: str,
                           assist_level: str, estimator: str = "ekf",
                           cadence_schedule: str = "step:1.0,1.25@8s", stride_cv: str = "0.0",
                           min_phase_confidence: str = "0.5") -> dict[str, dict]:
    """:func:`check_configuration` for ``bringup.launch.py``'s arguments (strings, as launch
    hands them over; the launch file calls it before it starts any node). The defaults are
    bringup's (:data:`DEFAULT_ESTIMATOR`, :data:`DEFAULT_CADENCE_SCHEDULE`).

    Raises
    ------
    orthosis_ros.ros.param_file.ConfigError
        A bad file or argument (an unknown estimator, a schedule that does not parse, an
        estimator without the wearer's sensors, a value out of its node parameter's range).
    """
    from ..ros.param_file import ConfigError
    args = argparse.Namespace(estimator=str(estimator), cadence_schedule=str(cadence_schedule))
    for name, text, kind in (("cycles", cycles, int), ("rate_hz", rate_hz, float),
                             ("cycle_time_s", cycle_time_s, float),
                             ("assist_level", assist_level, float),
                             ("stride_cv", stride_cv, float),
                             ("min_phase_confidence", min_phase_confidence, float)):
        try:
            setattr(args, name, kind(text))
        except (TypeError, ValueError):
            raise ConfigError(f"launch argument {name}:={text!r}: not "
                              f"{'an integer' if kind is int else 'a number'}") from None
    try:
        ov = overrides(args)
    except ValueError as exc:
        which = "estimator" if str(exc).startswith("--estimator") else "cadence_schedule"
        raise ConfigError(f"launch argument {which}:={getattr(args, which)!r}: "
                          f"{str(exc).removeprefix('--')}") from None
    return check_configuration(params_file, ov)


#: the default run: the wearer walks one stride at the nominal cadence, then 25 % faster, and
#: the EKF (the estimator that meets issue 11's targets in benchmarks/bench_phase.py) follows
DEFAULT_ESTIMATOR = "ekf"
DEFAULT_CADENCE_SCHEDULE = "step:1.0,1.25@8s"
#: --cadence-schedule none: no wearer (the driver's plant follows the reference)
NO_WEARER = "none"


class _PhaseOption(argparse.Action):
    """--estimator / --cadence-schedule: store the value and note it was given (``--mode
    loop`` plays the paper's clock unless one of them is)."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)
        namespace.phase_explicit = True


class _PaperClock(argparse.Action):
    """--paper-clock: --estimator clock --cadence-schedule none."""

    def __call__(self, parser, namespace, values, option_string=None):
        namespace.estimator, namespace.cadence_schedule = "clock", NO_WEARER


#: node -> the phase-source parameters :func:`overrides` sets (issue 11's modes)
PHASE_PARAMETERS = {"sim_driver": ("wearer", "cadence_schedule", "stride_cv"),
                    "gait_phase": ("estimator", "known_start"),
                    "dynamics": ("phase_source",),
                    "safety_monitor": ("min_phase_confidence",)}


def without_phase_parameters(ov: dict[str, dict]) -> dict[str, dict]:
    """``ov`` without :data:`PHASE_PARAMETERS` (``--mode loop``: the params file's own values
    reach the loop, which refuses an estimator or wearer by name)."""
    return {node: {k: v for k, v in values.items() if k not in PHASE_PARAMETERS.get(node, ())}
            for node, values in ov.items()}


def paper_clock(args) -> bool:
    """True when ``args`` ask for the paper's fixed playback (clock, no wearer)."""
    return (getattr(args, "estimator", DEFAULT_ESTIMATOR) == "clock"
            and getattr(args, "cadence_schedule", DEFAULT_CADENCE_SCHEDULE) == NO_WEARER)


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(prog="orthosis bringup", description=__doc__)
    p.add_argument("--cycles", type=int, default=2, help="gait cycles to run (default 2)")
    p.add_argument("--mode", choices=("single", "multi", "loop"), default="single",
                   help="single: the four nodes in this process's executor; multi: one process "
                        "each; loop: one real-time loop in its own process (the control_loop "
                        "node), topics for observation only")
    p.add_argument("--rate-hz", type=float, default=100.0, help="control rate (default 100)")
    p.add_argument("--cycle-time-s", type=float, default=8.0)
    p.add_argument("--assist-level", type=float, default=1.0)
    p.add_argument("--params-file", default=None, help="default: config/controller.yaml")
    p.add_argument("--run-token", default="",
                   help="the token every command, reference and heartbeat of this run carries "
                        "(the driver refuses messages without it); default: a random one")
    p.add_argument("--executor", choices=EXECUTORS, default="events",
                   help="this process's executor (all nodes in --mode single), and each "
                        "node process's in --mode multi unless $ORTHOSIS_EXECUTOR is set: "
                        "rclpy's experimental EventsExecutor (default) or "
                        "SingleThreadedExecutor")
    p.add_argument("--namespace", metavar="NS", default="",
                   help="run every node (and this process's) in this ROS namespace, e.g. "
                        "/left_leg: every topic is relative, so two orthoses on one domain "
                        "do not hear each other (default: the root)")
    p.add_argument("--rt-priority", type=int, default=None, metavar="N",
                   help="run this process and the node processes under SCHED_FIFO at "
                        "priority N (1-99; 0: time-shared; default 10): the stale-input "
                        "limits hold on a loaded machine only so (orthosis_ros.ros.realtime)")
    p.add_argument("--record", metavar="BAG", default=None,
                   help="record every orthosis topic to this bag folder (must not exist)")
    p.set_defaults(phase_explicit=False)
    p.add_argument("--cadence-schedule", metavar="SPEC", default=DEFAULT_CADENCE_SCHEDULE,
                   action=_PhaseOption,
                   help="the simulated wearer walks on this cadence schedule (default "
                        f"{DEFAULT_CADENCE_SCHEDULE!r}: 25 %% faster after one stride), e.g. "
                        "'constant:0.8', 'ramp:1.0,1.4@10s-30s', "
                        "'stop:1.0,0@10s-11s,1.0@16s-17s' (factors of the nominal cadence); "
                        "'none': no wearer, the plant plays the reference")
    p.add_argument("--stride-cv", type=float, default=0.0,
                   help="the wearer's stride-to-stride cadence variability (default 0)")
    p.add_argument("--estimator", choices=ESTIMATOR_CHOICES, default=DEFAULT_ESTIMATOR,
                   action=_PhaseOption,
                   help="gait phase source: an estimator on the wearer's thigh IMU and foot "
                        f"switches (default {DEFAULT_ESTIMATOR}), or the clock's fixed "
                        "playback (clock: with a wearer, the baseline that falls out of phase)")
    p.add_argument("--paper-clock", nargs=0, action=_PaperClock, dest="estimator",
                   default=argparse.SUPPRESS,
                   help="the paper's fixed playback: the clock at cycle_time_s (8 s), no "
                        "wearer and no estimator (--estimator clock --cadence-schedule none)")
    p.add_argument("--unknown-start", action="store_true",
                   help="with an estimator: do not tell it that the wearer starts walking at "
                        "the gait's phase 0 with the gait; it then waits for the first right "
                        "heel strike, without assist until then")
    p.add_argument("--min-phase-confidence", type=float, default=0.5,
                   help="with an estimator: stop assist while its confidence is below this "
                        "(default 0.5)")
    p.add_argument("--rerun", nargs="+", metavar=("MODE", "TARGET"), default=None,
                   help="stream to rerun: 'connect [URL]' to a running viewer, 'serve [PORT]' "
                        "on 127.0.0.1 only, or 'save PATH.rrd'")
    return p


def overrides(args) -> dict[str, dict]:
    common = {"rate_hz": float(args.rate_hz), "cycle_time_s": float(args.cycle_time_s),
              "run_token": str(getattr(args, "run_token", ""))}
    out = {
        "gait_phase": dict(common, cycles=int(args.cycles), autostart=False,
                           exit_when_finished=False),
        "dynamics": dict(common, assist_level=float(args.assist_level)),
        "safety_monitor": dict(common, autostart=True),
        "sim_driver": dict(common, patient_share=1.0 - float(args.assist_level), autostart=True),
    }
    estimator = str(getattr(args, "estimator", DEFAULT_ESTIMATOR))
    schedule = str(getattr(args, "cadence_schedule", DEFAULT_CADENCE_SCHEDULE))
    if estimator not in ESTIMATOR_CHOICES:
        raise ValueError(f"--estimator {estimator}: unknown; allowed: "
                         f"{', '.join(ESTIMATOR_CHOICES)}")
    wearer = schedule.lower() != NO_WEARER
    if not wearer and estimator != "clock":
        raise ValueError(f"--estimator {estimator} needs the wearer's sensors; give a "
                         f"schedule other than {NO_WEARER!r} (or --paper-clock)")
    if wearer:
        from ..sim.wearer import parse_cadence_schedule
        parse_cadence_schedule(schedule)  # a bad one: ValueError naming the piece, here
    # every phase-source parameter is set (PHASE_PARAMETERS), whichever the source, so that a
    # params file's own choice cannot half-apply (an estimator without the wearer's sensors);
    # the launch file sets the same ones from its arguments
    estimating = estimator != "clock"
    out["sim_driver"].update(wearer=wearer, cadence_schedule=schedule,
                             stride_cv=float(getattr(args, "stride_cv", 0.0)))
    # the simulated wearer starts walking at the gait's phase 0 with the gait
    out["gait_phase"].update(estimator=estimator, known_start=estimating and not getattr(
        args, "unknown_start", False))
    out["dynamics"]["phase_source"] = "estimate" if estimating else "table"
    out["safety_monitor"]["min_phase_confidence"] = \
        float(getattr(args, "min_phase_confidence", 0.5)) if estimating else 0.0
    if getattr(args, "mode", None) == "loop":
        # the loop runs no estimator: its parts take the params file's phase source (a
        # choice other than the clock's is refused by name, control_loop.unsupported)
        return without_phase_parameters(out)
    return out


class RunSummary:
    """The figures of :func:`_print_summary`, kept in bounded memory over any run length.

    A bringup at 500 Hz used to keep every command, joint state and output row in dicts and
    lists (about 45 MB/min of growth, benchmarks/bench_memory.py): here each sample updates
    sums, peaks and minima as it comes, and only what cannot be streamed is stored, in space
    fixed at the start:

    - reference knee angles wait, by stamp, for the joint state answering them (and joint
      states for their command, which a multi-process run can deliver first), at most
      ``pending`` of each (oldest dropped: a sample whose partner was lost);
    - the dynamics compute times, for their percentiles, in a ring of ``capacity`` floats
      filled at construction (the newest ``capacity`` samples count);
    - the safety states as changes, at most :attr:`MAX_STATES` (then counted only).
    """

    MAX_STATES = 1000

    def __init__(self, capacity: int, pending: int = 4096) -> None:
        self.pending = int(pending)
        self.ref: collections.OrderedDict[int, tuple[float, float]] = collections.OrderedDict()
        self.meas: collections.OrderedDict[int, tuple[float, float]] = \
            collections.OrderedDict()
        self.sq_err = [0.0, 0.0]
        self.paired = 0
        self.n_reference = 0
        self.peaks = {key: [0.0, 0.0] for key in ("peak_feedforward_nm", "peak_command_nm",
                                                   "peak_pinion_nm")}
        self.n_outputs = 0
        self.assist_sum = 0.0  # dynamics/output's assist flag (column 12), summed
        import numpy as np  # here: a bad params file is refused before numpy is imported

        self.compute_us = np.full(max(int(capacity), 1), np.nan)  # touched now, not later
        self.min_dbm = math.inf
        self.n_dbm = 0  # DBM messages seen (the drain's end mark)
        self.states: list[str] = []
        self.state_changes = 0

    def _pair(self, stamp_ns: int, q, mine, other, ref_first: bool) -> None:
        partner = other.pop(stamp_ns, None)
        if partner is None:
            mine[stamp_ns] = (float(q[0]), float(q[1]))
            if len(mine) > self.pending:
                mine.popitem(last=False)
            return
        ref, meas = (partner, q) if not ref_first else (q, partner)
        for i in (0, 1):
            self.sq_err[i] += (float(meas[i]) - float(ref[i])) ** 2
        self.paired += 1

    def command(self, stamp_ns: int, q) -> None:
        """A ``knee/command``: the reference knee angles (rad) of tick ``stamp_ns``."""
        self._pair(stamp_ns, q, self.ref, self.meas, ref_first=True)

    def joint_state(self, stamp_ns: int, q) -> None:
        """A ``joint_states``: the measured knee angles (rad), stamped with their tick."""
        self._pair(stamp_ns, q, self.meas, self.ref, ref_first=False)

    def output(self, row) -> None:
        """A ``dynamics/output`` row (OUTPUT_LABELS of the dynamics node)."""
        for key, col in (("peak_feedforward_nm", 1), ("peak_command_nm", 3),
                         ("peak_pinion_nm", 5)):
            peak = self.peaks[key]
            for i in (0, 1):
                peak[i] = max(peak[i], abs(float(row[col + i])))
        self.compute_us[self.n_outputs % len(self.compute_us)] = float(row[11])
        if len(row) > 12:
            self.assist_sum += float(row[12])
        self.n_outputs += 1

    def dbm(self, value_m: float) -> None:
        self.min_dbm = min(self.min_dbm, float(value_m))
        self.n_dbm += 1

    def state(self, text: str) -> bool:
        """A ``safety/state``; True when it differs from the last one."""
        if self.states and self.states[-1] == text:
            return False
        self.state_changes += 1
        if len(self.states) < self.MAX_STATES:
            self.states.append(text)
        else:
            self.states[-1] = text
        return True

    def summary(self, expected_ticks: int) -> dict:
        import numpy as np

        n = self.paired
        have = self.n_outputs > 0
        times = self.compute_us[:min(self.n_outputs, len(self.compute_us))]
        return {
            "reference_ticks": self.n_reference,
            "expected_ticks": expected_ticks,
            "paired_samples": n,
            "tracking_rms_deg": [math.degrees(math.sqrt(e / n)) for e in self.sq_err]
            if n else [float("nan")] * 2,
            **{key: list(peak) if have else [] for key, peak in self.peaks.items()},
            "compute_us_p50_p99": np.percentile(times, [50, 99]).tolist() if have else [],
            "min_dbm_mm": 1e3 * self.min_dbm if math.isfinite(self.min_dbm)
            else float("nan"),
            "safety_states": list(self.states),
            "assist_share": self.assist_sum / self.n_outputs if have else float("nan"),
        }


class Recorder:
    """Collects the topics the summary needs (a plain rclpy node) into a :class:`RunSummary`.

    ``capacity``: compute-time samples kept for the percentiles (the run's expected ticks).
    """

    def __init__(self, live=None, capacity: int = 1 << 16):
        from geometry_msgs.msg import PointStamped
        from rclpy.node import Node
        from sensor_msgs.msg import JointState
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from std_msgs.msg import Float64, Float64MultiArray
        from trajectory_msgs.msg import JointTrajectory

        from ..ros.cdr_fields import float64_array_values, float64_value, joint_state_fields
        from ..ros.heartbeat import state_text
        from ..ros.msg_conv import joint_state_arrays
        self.node = Node("bringup_recorder")
        self.stats = RunSummary(capacity)
        self.last_reference = time.monotonic()
        stats = self.stats
        #: (stamp ns, phase, confidence, cadence strides/s) of each gait/estimate
        self.estimates: list[tuple[int, float, float, float]] = []
        #: stamp ns -> the wearer's (time s, true phase, true cadence strides/s) then
        self.truth: dict[int, tuple[float, float, float]] = {}
        #: the wearer's time (s) of the schedule's first change of cadence, if any
        self.cadence_change_t_s: float | None = None

        def ns(stamp):
            return stamp.sec * 1_000_000_000 + stamp.nanosec

        # raw (serialized) subscriptions for what comes every tick: the fields are read from
        # the CDR bytes (ros/cdr_fields.py), no message object is built per tick, in the
        # control thread itself in --mode single, beside real-time work in the others. A
        # message that does not decode (or has no knees) is not counted: judging it is the
        # monitor's and the driver's, and an exception here would end the run
        def on_cmd(data):
            try:
                f = joint_state_fields(data)
                q, qd, tau = joint_state_arrays(f)
            except ValueError:
                return
            stamp_ns = f.stamp_sec * 1_000_000_000 + f.stamp_nanosec
            stats.command(stamp_ns, q)
            if live is not None:  # device torque; power on the reference knee rate
                live.output(stamp_ns, tau, tau * qd)

        def on_js(data):
            try:
                f = joint_state_fields(data)
                q = joint_state_arrays(f)[0]
            except ValueError:
                return
            stamp_ns = f.stamp_sec * 1_000_000_000 + f.stamp_nanosec
            stats.joint_state(stamp_ns, q)
            if live is not None:
                self.last_stamp_ns = stamp_ns
                live.joint_state(self.last_stamp_ns, q)

        def on_output(data):
            try:
                row = float64_array_values(data)
            except ValueError:
                return
            if len(row) >= 12:  # the dynamics node's OUTPUT_LABELS
                stats.output(row)

        def on_dbm(data):
            try:
                stats.dbm(float64_value(data))
            except ValueError:
                pass

        def on_ref(_data):  # raw: counted, never converted
            stats.n_reference += 1
            self.last_reference = time.monotonic()

        self.last_state_text = None

        def on_state(m):
            text = state_text(m)
            self.last_state_text = text
            if stats.state(text) and live is not None and self.last_stamp_ns is not None:
                live.safety(self.last_stamp_ns, text)

        self.driver_events: list[str] = []

        def on_diag(m):  # the driver's own status: its mode and latch (issue 15)
            for st in m.status:
                if st.name != topics.DRIVER_DIAGNOSTICS_NAME:
                    continue
                kv = {v.key: v.value for v in st.values}
                text = f"{st.message}:{kv.get('latched', '')}"
                if not self.driver_events or self.driver_events[-1] != text:
                    if len(self.driver_events) < RunSummary.MAX_STATES:  # bounded
                        self.driver_events.append(text)

        self.last_stamp_ns = None
        n = self.node
        if live is not None:
            n.create_subscription(PointStamped, topics.ZMP,
                                  lambda m: live.zmp(ns(m.header.stamp), m.point.x), 100)
        self.subscriptions = [
            n.create_subscription(JointState, topics.KNEE_COMMAND, on_cmd, 100, raw=True),
            n.create_subscription(JointState, topics.JOINT_STATES, on_js, 100, raw=True),
            n.create_subscription(JointTrajectory, topics.GAIT_REFERENCE, on_ref, 100,
                                  raw=True),
            n.create_subscription(Float64MultiArray, topics.DYNAMICS_OUTPUT, on_output, 100,
                                  raw=True),
            n.create_subscription(Float64, topics.DBM, on_dbm, 100, raw=True),
            n.create_subscription(DiagnosticStatus, topics.SAFETY_STATE, on_state, 100),
            n.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag, 100),
        ]
        # only in the estimator / wearer modes: not waited for before the gait starts
        self.optional_subscriptions = [
            n.create_subscription(Float64MultiArray, topics.GAIT_ESTIMATE, lambda m: (
                self.estimates.append((int(m.data[5]) * 1_000_000_000 + int(m.data[6]),
                                       m.data[1], m.data[3], m.data[2]))), 100),
            n.create_subscription(Float64MultiArray, topics.WEARER_TRUTH, lambda m: (
                self.truth.__setitem__(int(m.data[0]) * 1_000_000_000 + int(m.data[1]),
                                       (m.data[2], m.data[3], m.data[4]))), 100),
        ]

    @property
    def n_reference(self) -> int:
        return self.stats.n_reference

    def summary(self, expected_ticks: int) -> dict:
        out = self.stats.summary(expected_ticks)
        out.update(self.phase_errors())
        out["driver_states"] = list(self.driver_events)
        return out

    def phase_errors(self) -> dict:
        """Estimated against true phase, % of a cycle (estimator and wearer modes).

        The driver steps the wearer to each reference's stamp and publishes their true phase
        with it; the estimate of that tick carries the same stamp. RMS over all but the first
        quarter of the run, and over its last quarter. With a change of cadence in the
        wearer's schedule (:attr:`cadence_change_t_s`, the wearer's time): the RMS before and
        after it, the largest error after it, the re-convergence (the wearer's strides from
        the change until the error stays under :data:`RECONVERGED_PCT`, 0 when it never
        exceeds it) and the cadence followed (estimated against true, strides/min, mean over
        the last quarter of the run).
        """
        import numpy as np

        pairs = [(p, self.truth[t][1], c, r, *self.truth[t][::2])
                 for t, p, c, r in self.estimates if t in self.truth]
        n = len(pairs)
        if n < 8:
            return {}
        a = np.array(pairs)  # phase, true phase, confidence, cadence, wearer t, true cadence
        err = ((a[:, 0] - a[:, 1]) + 0.5) % 1.0 - 0.5
        out = {"phase_rms_pct": 100 * float(np.sqrt(np.mean(err[n // 4:] ** 2))),
               "phase_rms_last_quarter_pct":
                   100 * float(np.sqrt(np.mean(err[3 * n // 4:] ** 2))),
               "confident_share": float(np.mean(a[n // 4:, 2] >= 0.5)),
               "cadence_last_quarter_spm": [60 * float(np.mean(a[3 * n // 4:, 3])),
                                            60 * float(np.mean(a[3 * n // 4:, 5]))]}
        tc = self.cadence_change_t_s
        if tc is not None:
            before, after = a[:, 4] < tc, a[:, 4] >= tc
            if before.sum() >= 8 and after.sum() >= 8:
                pct = 100 * np.abs(err)
                bad = np.flatnonzero(after & (pct >= RECONVERGED_PCT))
                p0 = float(a[after, 1][0])
                out.update({
                    "cadence_change_t_s": float(tc),
                    "phase_rms_before_change_pct": float(np.sqrt(np.mean(pct[before] ** 2))),
                    "phase_rms_after_change_pct": float(np.sqrt(np.mean(pct[after] ** 2))),
                    "phase_max_after_change_pct": float(pct[after].max()),
                    "reconverge_strides": 0.0 if bad.size == 0
                    else float(a[bad[-1], 1] - p0),
                    "confident_share_after_change": float(np.mean(a[after, 2] >= 0.5)),
                })
        return out


#: the phase error (% of a cycle) under which the estimate counts as re-converged (issue 11:
#: back under 3 % within 2 strides of a 25 % cadence step)
RECONVERGED_PCT = 3.0


def cadence_change_time(spec: str | None) -> float | None:
    """The wearer's time (s) at which the schedule ``spec`` first changes the cadence (a
    step's time, a ramp's or a stop's start), or None for none or a constant one."""
    if spec is None or str(spec).lower() == NO_WEARER:
        return None
    from ..sim.wearer import parse_cadence_schedule
    sched = parse_cadence_schedule(spec)
    t, f = sched.knots_t_s, sched.knots_factor
    for i in range(1, len(f)):
        if f[i] != f[0]:
            return float(t[i - 1])
    return None


def _print_summary(s: dict, mode: str) -> None:
    print(f"orthosis bringup ({mode}): {s['reference_ticks']}/{s['expected_ticks']} phase ticks, "
          f"{s['paired_samples']} measured samples")
    r = s["tracking_rms_deg"]
    print(f"  knee tracking RMS error: right {r[0]:.3f} deg, left {r[1]:.3f} deg")
    for key, label in (("peak_feedforward_nm", "peak required knee torque"),
                       ("peak_command_nm", "peak device knee torque"),
                       ("peak_pinion_nm", "peak pinion torque")):
        if s[key]:
            print(f"  {label}: right {s[key][0]:.2f} N m, left {s[key][1]:.2f} N m")
    if s["compute_us_p50_p99"]:
        p50, p99 = s["compute_us_p50_p99"]
        print(f"  dynamics compute per tick: p50 {p50:.1f} us, p99 {p99:.1f} us")
    print(f"  minimum DBM: {s['min_dbm_mm']:.1f} mm")
    if "phase_rms_pct" in s:
        print(f"  gait phase vs the wearer: RMS error {s['phase_rms_pct']:.2f} % of a cycle "
              f"(last quarter {s['phase_rms_last_quarter_pct']:.2f} %), confident "
              f"{100 * s['confident_share']:.0f} % of the time, assist on "
              f"{100 * s['assist_share']:.0f} % of the ticks")
        if "cadence_change_t_s" in s:
            r = s["reconverge_strides"]
            print(f"  cadence change at {s['cadence_change_t_s']:g} s: phase RMS error "
                  f"{s['phase_rms_before_change_pct']:.2f} % before, "
                  f"{s['phase_rms_after_change_pct']:.2f} % after (max "
                  f"{s['phase_max_after_change_pct']:.2f} %), re-converged under "
                  f"{RECONVERGED_PCT:g} % " + ("throughout" if r == 0 else
                                               f"after {r:.2f} strides"))
        est, true = s["cadence_last_quarter_spm"]
        print(f"  cadence followed: estimated {est:.2f} strides/min, the wearer's "
              f"{true:.2f} (last quarter)")
    # the start-up state of a monitor that has not heard the driver yet is not an event
    events = [x for x in s["safety_states"] if not x.startswith("OK")
              and x != "STOP_ASSIST:awaiting_driver"]
    print(f"  safety events: {len(events)}" + (f" ({'; '.join(events[:10])})" if events else ""))
    driver = [x for x in s.get("driver_states", []) if not x.startswith("ASSIST:")]
    if driver:
        print(f"  driver: {'; '.join(driver[:10])}")


def _exited(procs) -> str | None:
    """``"<node> exited with status N"`` for the first node process that has ended."""
    for name, p in procs.items():
        if p.poll() is not None:
            return f"{name} exited with status {p.returncode} before the gait started"
    return None


def loop_required(local_topics) -> dict[str, dict[str, dict[str, int]]]:
    """``--mode loop``: the control loop's publishers matched to every subscription of this
    process (nothing else is on a topic: the control path is inside the loop)."""
    pubs: dict[str, int] = {}
    for topic in local_topics:
        if topic in PUBLISHER_OF:
            pubs[topic] = pubs.get(topic, 0) + 1
    return {"control_loop": {"pub": pubs, "sub": {}}}


def loop_params_file(params_file: str, ov: dict, out_path: str) -> str:
    """Write the control loop's params file (``out_path``) from the four nodes' sections of
    ``params_file`` and bringup's overrides (:func:`orthosis_ros.nodes.control_loop.
    loop_parameters`); ValueError when the sections disagree on a shared parameter."""
    import yaml

    from ..nodes.control_loop import loop_parameters
    data = yaml.safe_load(Path(params_file).read_text(encoding="utf-8")) or {}
    sections = {}
    for name in NODE_MODULES:
        values = dict((data.get(name) or {}).get("ros__parameters") or {})
        values.update(ov.get(name, {}))
        sections[name] = values
    flat = loop_parameters(sections)
    own = (data.get("control_loop") or {}).get("ros__parameters") or {}

    def flatten(mapping, prefix=""):
        for key, value in mapping.items():
            if isinstance(value, dict):
                flatten(value, f"{prefix}{key}.")
            else:
                flat[f"{prefix}{key}"] = value
    flatten(own)  # a nested part (gait_phase: {cycles: 2}) as rcl reads it
    nested: dict = {}
    for key, value in flat.items():
        part, _, name = key.rpartition(".")
        (nested.setdefault(part, {}) if part else nested)[name] = value
    Path(out_path).write_text(yaml.safe_dump({"control_loop": {"ros__parameters": nested}}),
                              encoding="utf-8")
    return out_path


def _wait_connected(executor, node, local_subs, in_process=None, timeout_s=30.0,
                    procs=None, loop_mode=False, namespace="") -> None:
    """Spin until every node's pipeline topics are matched (:func:`unmatched` is empty).

    ``in_process``: name -> node object for nodes in this executor (asked directly); the
    others are asked through their ``~/connections`` service. ``procs``: name -> node
    process: one that ends fails the wait at once, not after ``timeout_s``. A message a publisher sends
    before its writer has matched a reader is lost, and the graph shows an endpoint before the
    other processes have matched it, so counting the graph is not enough; nor are this
    process's own matches, since node-to-node pairs discover each other independently.
    """
    import json

    from std_srvs.srv import Trigger

    from ..ros.graph import connection_counts
    in_process = in_process or {}
    names = ("control_loop",) if loop_mode else NODE_MODULES
    clients = {name: node.create_client(Trigger, f"{name}/connections")  # in the namespace
               for name in names if name not in in_process}

    def root(counts):  # topic names as at the root namespace, as PIPELINE has them
        return {k: {without_namespace(t, namespace): n for t, n in v.items()}
                for k, v in counts.items()}
    deadline = time.monotonic() + timeout_s
    missing = ["not asked yet"]
    try:
        while time.monotonic() < deadline:
            if (gone := _exited(procs or {})) is not None:
                raise RuntimeError(gone)
            reported = {name: root(connection_counts(n)) for name, n in in_process.items()}
            futures = {name: cli.call_async(Trigger.Request())
                       for name, cli in clients.items() if cli.service_is_ready()}
            end = min(deadline, time.monotonic() + 2.0)
            while time.monotonic() < end and not all(f.done() for f in futures.values()):
                _spin_once(executor, 0.02)
            for name, fut in futures.items():
                if fut.done() and fut.result() is not None:
                    reported[name] = root(json.loads(fut.result().message))
            local = [without_namespace(sub.topic_name, namespace) for sub in local_subs]
            required = loop_required(local) if loop_mode else required_matches(local, reported)
            missing = unmatched(required, reported)
            missing += [f"this process sub {sub.topic_name} 0/1" for sub in local_subs
                        if sub.get_publisher_count() < 1]
            if not missing:
                return
            end = time.monotonic() + 0.05
            while time.monotonic() < end:
                _spin_once(executor, 0.01)
    finally:
        for cli in clients.values():
            node.destroy_client(cli)
    raise RuntimeError(f"nodes not connected after {timeout_s:g} s: {'; '.join(missing)}")


def _spin_once(executor, timeout_s: float) -> None:
    """One ``spin_once``; Ctrl-C (SIGINT/SIGTERM, :func:`orthosis_ros.ros.spin.
    install_stop_handlers`) is raised here, between two spins, never inside a callback."""
    from ..ros.spin import STOP
    executor.spin_once(timeout_sec=timeout_s)
    if STOP.is_set():
        raise KeyboardInterrupt


def _tear_down(executor, nodes) -> None:
    """The executor first (its callbacks on the nodes' entities are removed), then the nodes.

    Destroying a node still added to a spinning-capable EventsExecutor left its rmw
    listener callbacks pointing at entities being finalised."""
    executor.shutdown()
    for n in nodes:
        n.destroy_node()


def _start_gait(node, timeout_s=10.0) -> None:
    from std_srvs.srv import Trigger
    cli = node.create_client(Trigger, topics.GAIT_START)
    if not cli.wait_for_service(timeout_sec=timeout_s):
        raise RuntimeError("gait/start service did not appear")
    fut = cli.call_async(Trigger.Request())
    return cli, fut


def run(args) -> int:
    params_file = args.params_file or default_params_file()
    if not getattr(args, "run_token", ""):
        import secrets
        args.run_token = "run-" + secrets.token_hex(8)  # this run's: another run's messages are foreign
    try:
        namespace = check_namespace(getattr(args, "namespace", "") or "")
    except ValueError as exc:
        print(f"orthosis bringup: {exc}", file=sys.stderr)
        return 2
    ns_args = ["-r", f"__ns:={namespace}"] if namespace else []
    record = getattr(args, "record", None)
    if record and Path(record).exists():
        raise FileExistsError(f"--record: {record} exists; give a new bag folder")
    try:
        ov = overrides(args)
    except ValueError as exc:  # a cadence schedule that does not parse, an estimator blind
        print(f"orthosis bringup: {exc}" if str(exc).startswith("--")
              else f"orthosis bringup: --cadence-schedule: {exc}", file=sys.stderr)
        return 2
    # before rclpy is imported and before any node process: a bad file is one line, status 2
    check_configuration(params_file, ov, args.mode)
    loop_file = None
    if args.mode == "loop":
        # the loop plays the clock on the plant: no estimator, no wearer. Asked for one: one
        # line, status 2; on the defaults: the paper's playback, said in one line
        fallback = False
        if not paper_clock(args):
            if getattr(args, "phase_explicit", False):
                print("orthosis bringup: --mode loop runs no phase estimator or wearer "
                      "(--estimator, --cadence-schedule); use --mode single or multi for "
                      "them, or --paper-clock", file=sys.stderr)
                return 2
            args.estimator, args.cadence_schedule = "clock", NO_WEARER
            fallback = True
        ov = overrides(args)  # without the phase source's parameters (--mode loop)
        check_configuration(params_file, ov)
        import tempfile
        try:
            loop_file = loop_params_file(params_file, ov, os.path.join(
                tempfile.mkdtemp(prefix="orthosis_loop_"), "control_loop.yaml"))
        except ValueError as exc:  # sections that disagree, an estimator or wearer in the file
            print(f"orthosis bringup: --mode loop: {params_file}: {exc}", file=sys.stderr)
            return 2
        if fallback:
            print("orthosis bringup: --mode loop plays the paper's clock (--paper-clock): the "
                  "loop runs no phase estimator or wearer yet", file=sys.stderr)

    # real-time scheduling: each node process takes it once set up ($ORTHOSIS_RT_PRIORITY),
    # this one before the gait starts (orthosis_ros.ros.realtime)
    from ..ros.realtime import DEFAULT_PRIORITY, PRIORITY_ENV
    prio = DEFAULT_PRIORITY if getattr(args, "rt_priority", None) is None else args.rt_priority
    if not 0 <= prio <= 99:
        print(f"orthosis bringup: --rt-priority: must be 0 (off) or in [1, 99], got {prio}",
              file=sys.stderr)
        return 2
    os.environ[PRIORITY_ENV] = str(prio)
    if args.mode == "single":  # a rate its one thread cannot hold in real time: say so, why
        from ..ros.realtime import single_mode_warning
        warning = single_mode_warning(args.rate_hz, prio)
        if warning:
            print(f"orthosis bringup: warning: {warning}", file=sys.stderr, flush=True)

    # DDS on this machine only, for this process and the node processes (before rclpy.init;
    # a profile of the user's own is left alone: orthosis_ros.ros.transport)
    from ..ros.transport import loopback_environment
    os.environ.update(loopback_environment())

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions

    from ..ros.spin import install_stop_handlers

    expected = int(round(args.cycles * args.cycle_time_s * args.rate_hz))
    procs: list[subprocess.Popen] = []
    # Ctrl-C as a flag checked between spins (no KeyboardInterrupt inside a callback)
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    install_stop_handlers()
    rclpy.init(args=["--ros-args", *ns_args, "--params-file", params_file],
               signal_handler_options=SignalHandlerOptions.NO)
    executor = make_executor(getattr(args, "executor", "events"))
    nodes = []
    bag_recorder = None
    live = None
    rec = None
    status = 0
    try:
        if args.mode == "single":
            from ..nodes.dynamics_node import DynamicsNode
            from ..nodes.gait_phase import GaitPhasePublisher
            from ..nodes.safety_monitor import SafetyMonitor
            from ..nodes.sim_driver import SimDriver
            for cls, name in ((SafetyMonitor, "safety_monitor"), (SimDriver, "sim_driver"),
                              (DynamicsNode, "dynamics"), (GaitPhasePublisher, "gait_phase")):
                nodes.append(cls(parameter_overrides=[Parameter(k, value=v)
                                                      for k, v in ov[name].items()]))
        elif args.mode == "loop":
            env = dict(os.environ)
            env.setdefault("ORTHOSIS_EXECUTOR", getattr(args, "executor", "events"))
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "orthosis_ros.nodes.control_loop", "--ros-args",
                 *ns_args, "--params-file", loop_file], env=env, start_new_session=True))
        else:
            env = dict(os.environ)
            # each node process's executor (nodes._common.run_node): --executor unless
            # $ORTHOSIS_EXECUTOR says otherwise
            env.setdefault("ORTHOSIS_EXECUTOR", getattr(args, "executor", "events"))
            for name, module in NODE_MODULES.items():
                cmd = [sys.executable, "-m", module, "--ros-args", *ns_args, "--params-file",
                       params_file]
                for k, v in ov[name].items():
                    cmd += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
                procs.append(subprocess.Popen(cmd, env=env, start_new_session=True))
        if record:
            # In this process in both modes: here the wait below can see every recorded topic's
            # subscription matched to its publisher before the gait starts (a separate recorder
            # process cannot tell this one), so the bag holds the run from its first tick.
            from ..nodes.recorder import Recorder as BagRecorder
            from ..recording.run_config import run_custom_data
            bag_recorder = BagRecorder(custom_data=run_custom_data(
                config_files(params_file), ov, params_file), parameter_overrides=[
                Parameter(k, value=v) for k, v in recorder_parameters(record, namespace).items()])
            nodes.append(bag_recorder.node)
        if args.rerun:
            from ..recording.rerun_export import LiveStream
            if len(args.rerun) > 2:
                raise ValueError("--rerun takes MODE and at most one TARGET")
            live = LiveStream(args.rerun[0], args.rerun[1] if len(args.rerun) > 1 else None)
            if live.uri:
                print(f"orthosis bringup: rerun server on {live.uri} (loopback only)")
        rec = Recorder(live, capacity=expected + 1)
        rec.cadence_change_t_s = cadence_change_time(getattr(args, "cadence_schedule", None))
        for n in nodes + [rec.node]:
            executor.add_node(n)
        subs = list(rec.subscriptions)
        if bag_recorder is not None:
            subs += [sub for sub in bag_recorder.subscriptions
                     if without_namespace(sub.topic_name, namespace)
                     not in RECORDED_INPUTS]  # inputs: no publisher
        # the gait starts once every hop of the pipeline and every recorded topic is matched,
        # so the first tick reaches every node (and the bag)
        _wait_connected(executor, rec.node, subs,
                        {n.get_name(): n for n in nodes if n.get_name() in NODE_MODULES},
                        procs=dict(zip(("control_loop",) if args.mode == "loop"
                                       else NODE_MODULES, procs)),
                        loop_mode=args.mode == "loop", namespace=namespace)
        from ..ros.spin import freeze_startup_heap
        freeze_startup_heap()  # no 17 ms collection over the start-up heap mid-run
        # and once the monitor knows the driver (its heartbeat no longer says awaiting_driver),
        # so the first tick's assist does not depend on which came first (the loop's monitor
        # and driver share a process: its first heartbeat is the known state)
        wait_end = time.monotonic() + 10.0
        while time.monotonic() < wait_end and rec.last_state_text in (
                None, "STOP_ASSIST:awaiting_driver"):
            _spin_once(executor, 0.01)
        from ..ros.realtime import go_realtime
        # no CPU budget for this process (orthosis_ros.ros.realtime.MAX_CPU_SHARE)
        print(f"orthosis bringup: {go_realtime(prio, budget=None)}", flush=True)
        from ..ros.realtime import CpuMeter
        meter = CpuMeter()  # this process's share of a core over the gait (near the budget?)
        cli, fut = _start_gait(rec.node)
        rec.last_reference = time.monotonic()
        deadline = time.monotonic() + args.cycles * args.cycle_time_s * 2.0 + 20.0
        while time.monotonic() < deadline:
            _spin_once(executor, 0.01)
            if rec.n_reference >= expected:
                break
            if rec.n_reference and time.monotonic() - rec.last_reference > 2.0:
                break
        # before the stopped gait reads as stale; the loop does not go stale when the gait
        # ends, so there the last tick's observations get longer to arrive
        end = time.monotonic() + (0.5 if args.mode == "loop" else 0.05)
        while time.monotonic() < end:
            _spin_once(executor, 0.01)
        note = meter.note("the four nodes and the recorders" if args.mode == "single"
                          else "the recorders, observation only")
        if note:
            print(f"orthosis bringup: {note}", file=sys.stderr, flush=True)
        summary = rec.summary(expected)
        if bag_recorder is not None and args.mode == "multi":
            _drain(executor, rec)
        _print_summary(summary, args.mode)
        if summary["reference_ticks"] < expected:
            print("orthosis bringup: the run ended early", file=sys.stderr)
            status = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        print("orthosis bringup: interrupted, stopping", file=sys.stderr)
        status = 130
    except (RuntimeError, ValueError) as exc:  # the nodes did not connect or start
        print(f"orthosis bringup: {exc}", file=sys.stderr)
        status = 1
    finally:
        stop_process_groups(procs)
        if bag_recorder is not None:
            bag_recorder.close()
            print(f"orthosis bringup: recorded {bag_recorder.writer.message_count} messages "
                  f"to {bag_recorder.bag_path}")
        if live is not None:
            live.close()
        _tear_down(executor, nodes + ([rec.node] if rec is not None else []))
        rclpy.try_shutdown()
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    return status


def main(argv: list[str] | None = None) -> int:
    """The ``bringup`` console script: as ``orthosis bringup``; a configuration error is one
    line on stderr and exit status 2."""
    from ..ros.param_file import EXIT_STATUS, ConfigError
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except (ConfigError, FileExistsError) as exc:
        print(f"orthosis bringup: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return EXIT_STATUS


if __name__ == "__main__":
    sys.exit(main())


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """For ``orthosis bringup`` (orthosis_ros.commands.cli)."""
    build_parser(parser)
