"""Profile one control-loop tick part by part, and the observation publisher per row.

Run: ``source scripts/env.sh; .venv/bin/python benchmarks/bench_loop_tick.py [--rate 1000]
[--ticks 20000] [--profile]``, or ``... --alone [--seconds 10] [--priority 10] [--compare REF
--rounds 3]``.

The loop is the ``control_loop`` node's own (configured through its lifecycle on bringup's
parameters for ``--mode loop``, in a leased ROS domain, no thread started): this process calls
:meth:`orthosis_ros.control.loop.ControlLoop.step` back to back, as the loop thread does on each
deadline, so what is measured is the tick's work without the sleep. Figures:

- the whole tick: CPU time of this thread per tick (``time.thread_time``: what the loop thread
  costs a core at the rate), and the wall-clock p50/p99 of one tick;
- per part (each method wrapped by a timer, ~0.2 us of its own per call): gait clock, the
  guard's inputs (heartbeat, reference), assist controller, command, drive step (guard step,
  plant, thermal model, guard measured, sensors), safety evaluation (measured ZMP/DBM,
  conditions, update), driver status, the observation hand-off (ring put); the remainder is
  the loop's own code (the row tuple, bookkeeping);
- the publisher (the node's executor thread, not the loop's): CPU per row of
  ``ControlLoopNode.publish`` with no subscriber matched in the leased domain (topics nobody
  subscribes to are skipped) and, with ``--recorder``, with a recorder process subscribed to
  every topic (serialisation and the rcl/DDS publish of each message).

``--alone``: the node's own loop thread in situ, with nothing else in the process. The node
is configured and activated as bringup runs it (the observer process started, the ring in
shared memory), but this process's main thread only sleeps: no executor spins, so no timer,
service or publisher of the node runs beside the loop thread. The loop thread sleeps to its
deadlines at the rate (SCHED_FIFO ``--priority`` if given) for ``--seconds``; measured: its
CPU per tick run (``/proc/self/task/<tid>/schedstat``, ns), the process's CPU as a share of a
core, ticks run and missed periods. That is the cost of a tick after a sleep (cold caches and
branch predictors), which back-to-back ticks do not show. A bare sleep loop at the same
rate and priority runs in the same process first (its CPU per wake-up: the floor).

``--compare REF``: the same ``--alone`` measurement on the package at ``REF`` (a checkout of
the reference commit, such as ``git archive main | tar -x -C REF``) and on this tree,
interleaved for ``--rounds`` rounds, one process each; prints each pair and the ratio
this / reference (CPU per tick), with the load average of each run.

The machine is shared: medians are printed beside the means, and the load average.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _code_root(argv) -> Path:
    """The package measured: ``--repo PATH`` (the reference of ``--compare``) or this tree."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--repo" in argv:
        return Path(argv[argv.index("--repo") + 1]).resolve()
    return REPO


CODE = _code_root(None)
sys.path.insert(0, str(CODE))
sys.path.insert(0, str(CODE / "benchmarks"))


def _wrap(store: dict, label: str, obj, name: str):
    """Replace ``obj.name`` (a bound method or callable attribute) by a timed call; returns
    the restore."""
    own = name in vars(obj)
    inner = getattr(obj, name)
    times = store.setdefault(label, [])
    perf = time.perf_counter_ns

    def timed(*a, **kw):
        t0 = perf()
        out = inner(*a, **kw)
        times.append(perf() - t0)
        return out
    setattr(obj, name, timed)
    return (lambda: setattr(obj, name, inner)) if own else (lambda: delattr(obj, name))


def make_node(rate_hz: float, observer: str = "thread"):
    """The configured (not activated) control_loop node on bringup's loop parameters (its
    rows published by its own executor thread unless ``observer`` is ``process``)."""
    import rclpy

    import bench_nodes
    from orthosis_ros.commands.bringup_config import loop_params_file
    tmp = tempfile.mkdtemp(prefix="bench_loop_tick_")
    path = loop_params_file(bench_nodes.PARAMS, bench_nodes.node_overrides(rate_hz, "loop"),
                            os.path.join(tmp, "control_loop.yaml"))
    rclpy.init(args=["--ros-args", "--params-file", path, "-p", "autostart:=false",
                     "-p", f"observer:={observer}"])
    from orthosis_ros.nodes.control_loop import ControlLoopNode
    node = ControlLoopNode()
    node.trigger_configure()
    node.loop.clock.start()
    return node


def run_ticks(loop, n: int) -> tuple[float, np.ndarray]:
    """(CPU s per tick of this thread, wall ns of each tick) over ``n`` ticks."""
    wall = time.time_ns
    perf = time.perf_counter_ns
    out = np.empty(n)
    c0 = time.thread_time()
    for i in range(n):
        t0 = perf()
        loop.step(wall(), 0.0, 0)
        out[i] = perf() - t0
    return (time.thread_time() - c0) / n, out


def part_table(node, n: int) -> dict[str, np.ndarray]:
    loop = node.loop
    drive, guard = loop.drive, loop.drive.guard
    store: dict[str, list] = {}
    parts = [("gait clock", loop.clock, "tick"),
             ("guard heartbeat", guard, "heartbeat"),
             ("guard reference", guard, "reference"),
             ("assist controller", loop.controller, "tick"),
             ("drive command", drive, "command"),
             ("drive step", drive, "step"),
             ("  guard step", guard, "step"),
             ("  plant", drive.plant, "step"),
             ("  thermal", drive, "thermal"),
             ("  guard measured", guard, "measured"),
             ("  sensors read", drive.sensors, "read"),
             ("  sensors send", drive.sensors, "send"),
             ("safety evaluation", loop, "_evaluate"),
             ("  measured ZMP/DBM", loop, "balance"),
             ("  conditions", loop.safety, "conditions"),
             ("  update and level", loop, "_update"),
             ("driver status", drive, "status"),
             ("observation hand-off", loop.ring, "put")]
    restore = [_wrap(store, label, obj, name) for label, obj, name in parts]
    _, total = run_ticks(loop, n)
    for undo in reversed(restore):
        undo()
    out = {k: np.array(v, dtype=float) for k, v in store.items()}
    out["(tick, wrapped)"] = total
    return out


def publisher_cost(node, rows: int) -> float:
    """CPU us per row of ``node.publish`` (the executor thread's work for the loop's rows)."""
    loop, ring = node.loop, node.ring
    node.rows_per_publish = 1 << 30
    run_ticks(loop, rows)  # rows in the ring
    ring.tail = ring.head - rows
    c0 = time.thread_time()
    node.publish()
    return (time.thread_time() - c0) / rows * 1e6


def start_recorder(node):
    """A recorder process subscribed to every topic the loop node publishes, matched."""
    import json
    import subprocess

    from orthosis_ros.ros.run_graph import RECORD_TOPICS
    from orthosis_ros.ros.topics import DESIGN_TOPIC
    topics = [t for t in RECORD_TOPICS if t != "/" + DESIGN_TOPIC]
    bag = os.path.join(tempfile.mkdtemp(prefix="bench_loop_tick_"), "bag")
    proc = subprocess.Popen([sys.executable, "-m", "orthosis_ros.nodes.recorder", "--ros-args",
                             "-p", f"bag_path:={bag}", "-p", f"topics:={json.dumps(topics)}",
                             "-p", f"types:={json.dumps([RECORD_TOPICS[t] for t in topics])}"],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    end = time.monotonic() + 60.0
    while time.monotonic() < end and not all(p.get_subscription_count() > 0
                                             for p in node.pubs):
        time.sleep(0.1)
    return proc


def _task_cpu_ns(tid: int) -> int:
    """CPU time (ns) of thread ``tid`` of this process so far (its schedstat)."""
    with open(f"/proc/self/task/{tid}/schedstat") as f:
        return int(f.read().split()[0])


def _process_cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def bare_sleep_loop(rate_hz: float, seconds: float) -> dict:
    """A bare Python loop sleeping to absolute deadlines in this thread: CPU per wake-up."""
    period = 1.0 / rate_hz
    n = int(rate_hz * seconds)
    mono = time.monotonic
    c0, t0 = time.thread_time_ns(), mono()
    late = 0
    for k in range(n):
        deadline = t0 + (k + 1) * period
        wait = deadline - mono()
        if wait > 0:
            time.sleep(wait)
        if mono() - deadline > period:
            late += 1
    return {"cpu_us_per_wake": (time.thread_time_ns() - c0) / n / 1e3,
            "missed_pct": 100.0 * late / n}


PARTS = [("gait clock", "loop.clock", "tick"),
         ("guard heartbeat", "guard", "heartbeat"),
         ("assist controller", "loop.controller", "tick"),
         ("drive step", "drive", "step"),
         ("  guard step", "guard", "step"),
         ("  plant", "drive.plant", "step"),
         ("  thermal", "drive", "thermal"),
         ("  sensors read", "drive.sensors", "read"),
         ("safety evaluation", "loop", "_evaluate"),
         ("  measured ZMP/DBM", "loop", "balance"),
         ("  conditions", "loop.safety", "conditions"),
         ("  update and level", "loop", "_update"),
         ("driver status", "drive", "status"),
         ("observation hand-off", "loop.ring", "put"),
         ("whole step", "loop", "step")]


def _parts_of(node) -> list:
    loop = node.loop
    objs = {"loop": loop, "loop.clock": loop.clock, "loop.controller": loop.controller,
            "drive": loop.drive, "guard": loop.drive.guard, "drive.plant": loop.drive.plant,
            "drive.sensors": loop.drive.sensors, "loop.safety": loop.safety,
            "loop.ring": loop.ring}
    return [(label, objs[o], name) for label, o, name in PARTS]


def alone(rate_hz: float, seconds: float, priority: int, observer: str,
          parts: bool = False) -> dict:
    """The node's loop thread at ``rate_hz`` with nothing else running in this process (see
    the module notes): CPU per tick run, process CPU share, missed periods."""
    if priority > 0:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    try:
        floor = bare_sleep_loop(rate_hz, min(seconds, 5.0))
    finally:
        if priority > 0:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    node = make_node(rate_hz, observer)
    node.p["loop"]["realtime_priority"] = priority
    from orthosis_ros.nodes.control_loop import LOOP_THREAD_NAME
    store: dict[str, list] = {}
    restore = [_wrap(store, *part) for part in _parts_of(node)] if parts else []
    try:
        node.trigger_activate()
        time.sleep(1.0)  # warm-up
        tid = next(int(t) for t in os.listdir("/proc/self/task")
                   if open(f"/proc/self/task/{t}/comm").read().strip() == LOOP_THREAD_NAME)
        w0, c0, p0, n0 = time.monotonic(), _task_cpu_ns(tid), _process_cpu_s(), node.n_timed
        m0 = node.timer.missed
        time.sleep(seconds)
        w1, c1, p1, n1 = time.monotonic(), _task_cpu_ns(tid), _process_cpu_s(), node.n_timed
        m1 = node.timer.missed
        node.trigger_deactivate()
    finally:
        for undo in reversed(restore):
            undo()
        node.destroy_node()
    ticks = n1 - n0
    return {"code": str(CODE), "rate_hz": rate_hz, "priority": priority, "observer": observer,
            "ticks": ticks, "ticks_per_s": ticks / (w1 - w0),
            "thread_us_per_tick": (c1 - c0) / max(ticks, 1) / 1e3,
            "thread_cores": (c1 - c0) / 1e9 / (w1 - w0),
            "process_cores": (p1 - p0) / (w1 - w0),
            "missed_pct": 100.0 * (m1 - m0) / max(ticks + m1 - m0, 1),
            "overrun_faults": node.loop.overrun_faults if node.loop else -1,
            "bare_us_per_wake": floor["cpu_us_per_wake"],
            "bare_missed_pct": floor["missed_pct"],
            "load": os.getloadavg()[0],
            "parts_us": {k: [float(np.median(v)) / 1e3, float(np.mean(v)) / 1e3]
                         for k, v in store.items()}}


def _alone_line(r: dict) -> str:
    return (f"load {r['load']:5.2f} | loop thread {r['thread_us_per_tick']:6.1f} us/tick "
            f"({r['thread_cores']:.3f} core), process {r['process_cores']:.3f} core, "
            f"{r['ticks_per_s']:.0f} ticks/s, missed {r['missed_pct']:.2f} % | bare sleep "
            f"loop {r['bare_us_per_wake']:.1f} us/wake, missed {r['bare_missed_pct']:.2f} %")


def compare(args) -> int:
    """``--alone`` on the reference and on this tree, interleaved, one process each."""
    import json
    import subprocess
    ref = Path(args.compare).resolve()
    print(f"bench_loop_tick --alone --compare: {args.rate:g} Hz, {args.seconds:g} s per run, "
          f"priority {args.priority}, observer {args.observer}, {args.rounds} rounds; "
          f"reference {ref}, this tree {REPO}; load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    rows = []
    for rnd in range(args.rounds):
        pair = {}
        for label, root in (("reference", ref), ("this", REPO)):
            env = dict(os.environ)
            env["PYTHONPATH"] = str(root) + (":" + env["PYTHONPATH"] if env.get("PYTHONPATH")
                                             else "")
            cmd = [sys.executable, str(Path(__file__).resolve()), "--alone", "--json",
                   "--repo", str(root), "--rate", str(args.rate), "--seconds",
                   str(args.seconds), "--priority", str(args.priority), "--observer",
                   args.observer]
            out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=root)
            line = [x for x in out.stdout.splitlines() if x.startswith("{")]
            if out.returncode != 0 or not line:
                print(f"round {rnd + 1} {label}: failed (status {out.returncode}): "
                      f"{out.stderr.strip().splitlines()[-1:]}")
                return 1
            pair[label] = json.loads(line[-1])
            print(f"round {rnd + 1} {label:9s} {_alone_line(pair[label])}")
        ratio = pair["this"]["thread_us_per_tick"] / pair["reference"]["thread_us_per_tick"]
        pratio = pair["this"]["process_cores"] / pair["reference"]["process_cores"]
        print(f"round {rnd + 1} this / reference: loop thread CPU per tick {ratio:.2f}x, "
              f"process CPU {pratio:.2f}x")
        rows.append((ratio, pratio))
    r = np.array(rows)
    print(f"median this / reference over {len(rows)} rounds: loop thread CPU per tick "
          f"{np.median(r[:, 0]):.2f}x, process CPU {np.median(r[:, 1]):.2f}x; load average at "
          f"end {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=1000.0, help="loop rate (Hz)")
    ap.add_argument("--ticks", type=int, default=20000, help="ticks per measurement")
    ap.add_argument("--profile", action="store_true", help="also print cProfile's top 30")
    ap.add_argument("--recorder", action="store_true",
                    help="also measure the publisher with a recorder process subscribed to "
                         "every topic (orthosis_ros.nodes.recorder, as bench_nodes runs it)")
    ap.add_argument("--alone", action="store_true",
                    help="the node's loop thread sleeping to its deadlines with nothing else "
                         "in the process: CPU per tick in situ")
    ap.add_argument("--seconds", type=float, default=10.0, help="--alone: measured seconds")
    ap.add_argument("--priority", type=int, default=0,
                    help="--alone: SCHED_FIFO priority of the loop thread (0: normal)")
    ap.add_argument("--observer", choices=("process", "thread"), default="process",
                    help="--alone: the node's observer parameter (default: as bringup)")
    ap.add_argument("--parts", action="store_true",
                    help="--alone: also time each part in situ (wall clock; each wrapped)")
    ap.add_argument("--compare", metavar="REF",
                    help="--alone on the package at REF and on this tree, interleaved")
    ap.add_argument("--rounds", type=int, default=3, help="--compare: rounds")
    ap.add_argument("--repo", help=argparse.SUPPRESS)  # the package measured (--compare)
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.compare:
        return compare(args)
    from orthosis_ros.ros.domain_leases import lease_domain
    domain, lock = lease_domain()
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    import rclpy
    if args.alone:
        try:
            r = alone(args.rate, args.seconds, args.priority, args.observer, args.parts)
        finally:
            rclpy.try_shutdown()
            lock.close()
        if args.json:
            import json
            print(json.dumps(r))
        else:
            print(f"bench_loop_tick --alone: {args.rate:g} Hz, {args.seconds:g} s, priority "
                  f"{args.priority}, observer {args.observer}, {os.cpu_count()} CPUs")
            print(_alone_line(r))
            for label, (p50, mean) in r["parts_us"].items():
                print(f"  {label:24s} wall p50 {p50:7.2f} us, mean {mean:7.2f} us (in situ)")
        return 0
    print(f"bench_loop_tick: {os.cpu_count()} CPUs, load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}; {args.rate:g} Hz, "
          f"{args.ticks} ticks per measurement")
    node = make_node(args.rate)
    try:
        loop = node.loop
        run_ticks(loop, min(2000, args.ticks))  # warm-up
        cpu, wall = run_ticks(loop, args.ticks)
        node.ring.tail = node.ring.head
        print(f"tick: CPU {cpu * 1e6:.1f} us per tick ({cpu * args.rate:.3f} of a core at "
              f"{args.rate:g} Hz); wall p50 {np.median(wall) / 1e3:.1f} us, p99 "
              f"{np.percentile(wall, 99) / 1e3:.1f} us")
        parts = part_table(node, args.ticks)
        node.ring.tail = node.ring.head
        total = parts.pop("(tick, wrapped)")
        print(f"{'part':24s} {'p50 us':>8s} {'mean us':>8s} {'p99 us':>8s} {'calls/tick':>10s}")
        top = 0.0
        for label, t in parts.items():
            mean = t.sum() / args.ticks / 1e3
            if not label.startswith(" "):
                top += mean
            print(f"{label:24s} {np.median(t) / 1e3:8.2f} {mean:8.2f} "
                  f"{np.percentile(t, 99) / 1e3:8.2f} {t.size / args.ticks:10.2f}")
        print(f"{'the loop own (rest)':24s} {'':8s} {total.mean() / 1e3 - top:8.2f}")
        print(f"{'tick (timers on)':24s} {np.median(total) / 1e3:8.2f} "
              f"{total.mean() / 1e3:8.2f} {np.percentile(total, 99) / 1e3:8.2f}")
        rows = min(args.ticks, node.ring.capacity // 2)
        pub = publisher_cost(node, rows)
        print(f"publisher (executor thread): CPU {pub:.1f} us per row with no subscriber "
              f"({pub * args.rate / 1e6:.3f} of a core at {args.rate:g} Hz)")
        if args.recorder:
            rec = start_recorder(node)
            try:
                pub = publisher_cost(node, rows)
                print(f"  with a recorder subscribed to every topic: {pub:.1f} us per row "
                      f"({pub * args.rate / 1e6:.3f} of a core at {args.rate:g} Hz)")
            finally:
                rec.send_signal(2)
                rec.wait(30)
        if args.profile:
            pr = cProfile.Profile()
            pr.enable()
            run_ticks(loop, args.ticks)
            pr.disable()
            pstats.Stats(pr).sort_stats("tottime").print_stats(30)
        print(f"load average at end {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        lock.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
