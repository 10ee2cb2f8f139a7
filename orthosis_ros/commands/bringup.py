"""``orthosis bringup``: all nodes against the simulated driver for N gait cycles, then a summary.

``--mode single`` runs every node in one process and one executor (no DDS hop on the control
path); ``--mode multi`` starts each node as its own process with the same params file;
``--mode loop`` starts the control-loop node (:mod:`orthosis_ros.nodes.control_loop`: the
four nodes' parts called in one real-time loop, topics for observation only) as one process,
its parameters mapped from the params file's four sections (:func:`loop_params_file`). Each
way this process records the topics and prints the knee tracking RMS error, peak torques, the
minimum DBM and the safety events. Ctrl-C stops everything.

``--record BAG`` writes every orthosis topic of the run
(:func:`orthosis_ros.ros.run_graph.record_topics`: the wearer's sensors and truth and the
estimator's output too when the run has them) to a rosbag2-compatible
MCAP bag through the recorder node (:mod:`orthosis_ros.nodes.recorder`), in this process's
executor; in multi mode the gait starts once every recorded topic is matched to its publisher.
The bag's custom_data holds the body, gait and mechanism YAML and the node parameters
(:mod:`orthosis_ros.recording.run_config`), so it can be recomputed after config/ has changed.
``--rerun connect [URL] | serve [PORT] | save PATH`` streams knee angle, torque, power, ZMP and
safety changes to rerun (:class:`orthosis_ros.recording.rerun_export.LiveStream`; serve binds
127.0.0.1).

The phase source (issue 11). By default a simulated wearer in the driver walks on
``--cadence-schedule`` (:data:`DEFAULT_CADENCE_SCHEDULE`: one stride at the nominal cadence,
then 15 % faster; :func:`orthosis_ros.sim.wearer.parse_cadence_schedule`), seen through the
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
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from ..control.run_summary import RECONVERGED_PCT
from ..ros.paths import CROUCH_GAIT_FILE, DEFAULT_GAIT_FILE, RUN_GAIT_FILE
from ..ros.run_graph import NODE_MODULES, RECORDED_INPUTS, without_namespace
from ..ros.run_session import (EXECUTORS, GRAPH_SETTLE_S, drain, make_executor, spin_once,
                               start_gait, stop_process_groups, tear_down, wait_connected)
from .bringup_config import (DEFAULT_CADENCE_SCHEDULE, DEFAULT_ESTIMATOR, ESTIMATOR_CHOICES,
                             NO_WEARER, cadence_change_time, check_configuration,
                             check_namespace, config_files, default_params_file,
                             loop_params_file, overrides, paper_clock, recorder_parameters)

__all__ = ["build_parser", "run", "main", "add_arguments"]

#: how often the in-process bag recorder takes what has arrived (s): a timer on its node, one
#: executor dispatch per period instead of one per message (eleven a tick); a topic's queue
#: (the recorder's ``depth``, 1000) holds 0.5 s of it at 2 kHz
BAG_POLL_PERIOD_S = 0.01

# Here: the parser, the run and the printed summary. The parts, by layer: the options as node
# parameters and the checks before start-up (commands.bringup_config); the run's node graph,
# what is recorded and what must be matched (ros.run_graph); the rclpy steps around the spin
# loop: executor, connection wait, gait start, drain, tear-down (ros.run_session); the
# summary's node (nodes.summary_recorder) over the ROS-free figures (control.run_summary).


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
    p.add_argument("--gait", metavar="YAML", default=None,
                   help="the gait every node runs (their gait_file); default: the params "
                        f"file's, else config/{RUN_GAIT_FILE} (README, 'The upright gait'); "
                        f"the others: config/{DEFAULT_GAIT_FILE} (upright), "
                        f"config/{CROUCH_GAIT_FILE} (the crouch)")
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
                        f"{DEFAULT_CADENCE_SCHEDULE!r}: 15 %% faster after one stride), e.g. "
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


def run(args) -> int:
    params_file = args.params_file or default_params_file()
    if not getattr(args, "run_token", ""):
        import secrets
        # this run's token: another run's messages are foreign
        args.run_token = "run-" + secrets.token_hex(8)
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

    # output nobody reads (a paused pager, a pipe read only at the end) must not stop this
    # process or the node processes, which inherit the relay (orthosis_ros.ros.output_relay)
    from ..ros.output_relay import start as relay_output
    relay_output()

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
    settle_until = time.monotonic() + GRAPH_SETTLE_S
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
                config_files(params_file, ov), ov, params_file),
                poll_timer_s=BAG_POLL_PERIOD_S, parameter_overrides=[
                Parameter(k, value=v) for k, v in recorder_parameters(record, namespace, args).items()])
            nodes.append(bag_recorder.node)
        if args.rerun:
            from ..recording.rerun_export import LiveStream
            if len(args.rerun) > 2:
                raise ValueError("--rerun takes MODE and at most one TARGET")
            live = LiveStream(args.rerun[0], args.rerun[1] if len(args.rerun) > 1 else None)
            if live.uri:
                print(f"orthosis bringup: rerun server on {live.uri} (loopback only)")
        from ..nodes.summary_recorder import SummaryRecorder
        rec = SummaryRecorder(live, capacity=expected + 1)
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
        wait_connected(executor, rec.node, subs,
                        {n.get_name(): n for n in nodes if n.get_name() in NODE_MODULES},
                        procs=dict(zip(("control_loop",) if args.mode == "loop"
                                       else NODE_MODULES, procs)),
                        loop_mode=args.mode == "loop", namespace=namespace,
                        settle_until=settle_until)
        from ..ros.spin import freeze_startup_heap
        freeze_startup_heap()  # no 17 ms collection over the start-up heap mid-run
        # and once the monitor knows the driver (its heartbeat no longer says awaiting_driver),
        # so the first tick's assist does not depend on which came first (the loop's monitor
        # and driver share a process: its first heartbeat is the known state)
        wait_end = time.monotonic() + 10.0
        while time.monotonic() < wait_end and rec.last_state_text in (
                None, "STOP_ASSIST:awaiting_driver"):
            spin_once(executor, 0.01)
        from ..ros.realtime import go_realtime
        # no CPU budget for this process (orthosis_ros.ros.realtime.MAX_CPU_SHARE)
        print(f"orthosis bringup: {go_realtime(prio, budget=None)}", flush=True)
        from ..ros.realtime import CpuMeter
        meter = CpuMeter()  # this process's share of a core over the gait (near the budget?)
        cli, fut = start_gait(rec.node)
        rec.last_reference = time.monotonic()
        deadline = time.monotonic() + args.cycles * args.cycle_time_s * 2.0 + 20.0
        while time.monotonic() < deadline:
            spin_once(executor, 0.01)
            if rec.n_reference >= expected:
                break
            if rec.n_reference and time.monotonic() - rec.last_reference > 2.0:
                break
            if rec.foreign_writer is not None:
                break  # the driver holds the knee and refuses resets for the rest of the run
        # before the stopped gait reads as stale; the loop does not go stale when the gait
        # ends, so there the last tick's observations get longer to arrive
        end = time.monotonic() + (0.5 if args.mode == "loop" else 0.05)
        while time.monotonic() < end:
            spin_once(executor, 0.01)
        note = meter.note("the four nodes and the recorders" if args.mode == "single"
                          else "the recorders, observation only")
        if note:
            print(f"orthosis bringup: {note}", file=sys.stderr, flush=True)
        summary = rec.summary(expected)
        if bag_recorder is not None and args.mode == "multi":
            drain(executor, rec)
        _print_summary(summary, args.mode)
        if rec.foreign_writer is not None:
            print("orthosis bringup: the driver found another writer on a control topic "
                  f"(foreign_writer: {rec.foreign_writer}) and latched; the run stopped. "
                  "Another orthosis system on this ROS_DOMAIN_ID and namespace? Give it another "
                  "ROS_DOMAIN_ID or --namespace", file=sys.stderr)
            status = 1
        elif summary["reference_ticks"] < expected:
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
        tear_down(executor, nodes + ([rec.node] if rec is not None else []))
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


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """For ``orthosis bringup`` (orthosis_ros.commands.cli)."""
    build_parser(parser)


if __name__ == "__main__":
    sys.exit(main())
