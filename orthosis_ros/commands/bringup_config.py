"""``orthosis bringup``'s configuration: its options as each node's parameters
(:func:`overrides`), and the checks that run before anything starts: the params file and those
values against every node's parameter table (:func:`check_configuration`, and for the launch
file's arguments :func:`check_launch_arguments`), the namespace, the phase source; the control
loop's params file for ``--mode loop`` (:func:`loop_params_file`).

Light to import (no numpy, no rclpy at module level): bringup and the launch file refuse a bad
file in one line before either is loaded.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..ros.run_graph import LOOP_MODULE, NODE_MODULES, record_topics, with_namespace

__all__ = ["ESTIMATOR_CHOICES", "DEFAULT_ESTIMATOR", "DEFAULT_CADENCE_SCHEDULE", "NO_WEARER",
           "PHASE_PARAMETERS", "check_namespace", "overrides", "without_phase_parameters",
           "paper_clock", "default_params_file", "config_files", "node_spec_tables",
           "check_configuration", "check_launch_arguments", "loop_params_file",
           "recorder_parameters", "cadence_change_time", "DRIVE_LIMIT_PARAMETERS",
           "check_drive_limits"]

#: the gait-phase sources (orthosis_ros.control.phase.ESTIMATORS, named here so that the CLI
#: needs no numpy import to build its parser)
ESTIMATOR_CHOICES = ("clock", "phase_portrait", "ekf", "adaptive_oscillator")

#: the default run: the wearer walks one stride at the nominal cadence, then 15 % faster, and
#: the EKF (the estimator that meets issue 11's targets in benchmarks/bench_phase.py) follows.
#: 15 %, not 25 % (the crouch gait's): on the upright gait with the paper four-bar the pinion
#: turns at up to ~124 rpm at the nominal cadence, so 25 % faster is past the motor's 151.5 rpm
#: (README, "The motor's speed"); the default step stays one the motor follows
DEFAULT_ESTIMATOR = "ekf"
DEFAULT_CADENCE_SCHEDULE = "step:1.0,1.15@8s"
#: --cadence-schedule none: no wearer (the driver's plant follows the reference)
NO_WEARER = "none"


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
    gait = getattr(args, "gait", None)
    if gait:
        # one gait for every node (the loop refuses sections that disagree on it)
        if not Path(gait).is_file():
            raise ValueError(f"--gait {gait}: no such file")
        for values in out.values():
            values["gait_file"] = str(Path(gait).resolve())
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


def recorder_parameters(bag_path: str, namespace: str = "", args=None) -> dict:
    """Parameters of the recorder node for ``--record`` (the topics in ``namespace``): those
    :func:`orthosis_ros.ros.run_graph.record_topics` gives for the run ``args`` ask for (the
    wearer's with a cadence schedule, the estimator's with an estimator; none: neither)."""
    wearer = str(getattr(args, "cadence_schedule", NO_WEARER)).lower() != NO_WEARER
    estimator = str(getattr(args, "estimator", "clock")) != "clock"
    recorded = record_topics(wearer=wearer, estimator=estimator)
    return {"bag_path": str(bag_path),
            "topics": [with_namespace(t, namespace) for t in recorded],
            "types": list(recorded.values()), "flush_interval_s": 1.0}


def default_params_file() -> str:
    from ..ros.params import config_path
    return config_path("controller.yaml")


def config_files(params_file: str, ov: dict[str, dict] | None = None) -> dict[str, str]:
    """body/gait/mechanism/device file the nodes load: the dynamics node's *_file (the
    overrides ``ov``, then the params file), or config/'s. The device may be ``none``."""
    import yaml

    from ..ros.paths import config_path
    from ..recording.run_config import CONFIG_FILES, DEVICE_FILE
    data = yaml.safe_load(Path(params_file).read_text(encoding="utf-8")) or {}
    dyn = dict((data.get("dynamics") or {}).get("ros__parameters") or {})
    dyn.update((ov or {}).get("dynamics") or {})
    return {key: dyn.get(f"{key}_file") or str(config_path(name))
            for key, name in dict(CONFIG_FILES, device=DEVICE_FILE).items()}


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
    values = check_system([params_file], tables, ov,
                          override_source="orthosis bringup options")
    check_drive_limits(params_file, values)
    return values


#: the driver's limits that the dynamics node refuses published designs with as well
#: (orthosis_ros.core.drive_limits): both nodes must have the same values
DRIVE_LIMIT_PARAMETERS = ("torque_limit_nm", "current_limit_a", "torque_constant_nm_per_a")


def check_drive_limits(params_file: str, values: dict[str, dict]) -> None:
    """The dynamics node's copy of the driver's limits (:data:`DRIVE_LIMIT_PARAMETERS`) equal
    to the driver's: with different values one node could take up a design the other refuses,
    which is worse than either.

    Raises
    ------
    orthosis_ros.ros.param_file.ConfigError
        One line naming both values.
    """
    from ..ros.param_file import ConfigError
    dyn, drv = values.get("dynamics") or {}, values.get("sim_driver") or {}
    for name in DRIVE_LIMIT_PARAMETERS:
        if name in dyn and name in drv and dyn[name] != drv[name]:
            raise ConfigError(
                f"{params_file}: dynamics.{name} = {dyn[name]!r} differs from "
                f"sim_driver.{name} = {drv[name]!r}; allowed: the same value in both (the "
                "dynamics node refuses published designs under the driver's limits)")


def check_launch_arguments(params_file: str, cycles: str, rate_hz: str, cycle_time_s: str,
                           assist_level: str, estimator: str = "ekf",
                           cadence_schedule: str = DEFAULT_CADENCE_SCHEDULE, stride_cv: str = "0.0",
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
