"""Profile one control-loop tick part by part, and the observation publisher per row.

Run: ``source scripts/env.sh; .venv/bin/python benchmarks/bench_loop_tick.py [--rate 1000]
[--ticks 20000] [--profile]``.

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
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=1000.0, help="loop rate (Hz)")
    ap.add_argument("--ticks", type=int, default=20000, help="ticks per measurement")
    ap.add_argument("--profile", action="store_true", help="also print cProfile's top 30")
    ap.add_argument("--recorder", action="store_true",
                    help="also measure the publisher with a recorder process subscribed to "
                         "every topic (orthosis_ros.nodes.recorder, as bench_nodes runs it)")
    args = ap.parse_args(argv)
    from orthosis_ros.ros.domain_leases import lease_domain
    domain, lock = lease_domain()
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    import rclpy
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
