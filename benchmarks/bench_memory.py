"""Resident memory of ``orthosis bringup``'s own process over a long run, against a bare rclpy
process measured in the same run (issue 15 item 11: less than 5 MB growth in 5 min at 500 Hz).

Run: ``source scripts/env.sh; .venv/bin/python benchmarks/bench_memory.py [--seconds 300]
[--rate-hz 500] [--mode multi|single|loop] [--record] [--keep-bag DIR]``.

Two processes are started in one leased ROS domain: ``orthosis bringup`` on its defaults
(the simulated wearer and the EKF; ``--mode loop`` plays the paper's clock, it runs no
wearer) with enough gait cycles to outlast ``--seconds``, and the reference, a bare rclpy
process subscribed to the same topics with the same message types, depth and raw/decoded
delivery as bringup's summary recorder (:data:`SUMMARY_SUBSCRIPTIONS`; with ``--record`` also
the bag recorder's, every topic of ``RECORD_TOPICS`` raw), each callback doing nothing, spun
by rclpy's EventsExecutor like bringup and at its real-time priority (a time-shared reference
grew 27 MB in 5 min at load 13 while bringup, under SCHED_FIFO, grew 2.8 MB). Their VmRSS
(``/proc/<pid>/status``) is sampled every second; growth is the last sample of the window
less the first one after ``--warmup-s`` (start-up, connection wait and the heap freeze are
over by then). The script prints both
growths, their rates, and the difference (bringup's own growth above the floor of rclpy and
the DDS under the same message load), then lets bringup end on its own and prints its
summary. With ``--record`` bringup writes an MCAP bag (to a temporary folder, removed after,
unless ``--keep-bag``): its size, messages and the chunk indexes bringup's writer keeps in
memory until the bag is closed (the MCAP summary needs them) are printed, per minute. The
machine is shared: its load is printed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from orthosis_ros.ros import topics  # noqa: E402
from orthosis_ros.ros.domain_leases import lease_domain  # noqa: E402
from orthosis_ros.ros.realtime import DEFAULT_PRIORITY  # noqa: E402
from orthosis_ros.ros.run_graph import RECORD_TOPICS  # noqa: E402

#: (topic, type, raw) of bringup's summary recorder (orthosis_ros/nodes/summary_recorder.py,
#: without --rerun), depth 100 each
SUMMARY_SUBSCRIPTIONS = [
    (topics.KNEE_COMMAND, "sensor_msgs/msg/JointState", True),
    (topics.JOINT_STATES, "sensor_msgs/msg/JointState", True),
    (topics.GAIT_REFERENCE, "trajectory_msgs/msg/JointTrajectory", True),
    (topics.DYNAMICS_OUTPUT, "std_msgs/msg/Float64MultiArray", True),
    (topics.DBM, "std_msgs/msg/Float64", True),
    (topics.SAFETY_STATE, "diagnostic_msgs/msg/DiagnosticStatus", False),
    (topics.DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray", False),
    (topics.GAIT_ESTIMATE, "std_msgs/msg/Float64MultiArray", True),
    (topics.WEARER_TRUTH, "std_msgs/msg/Float64MultiArray", True),
]

BARE = r"""
import importlib
import json
import sys
import os
import rclpy
from rclpy.experimental import EventsExecutor
if int(sys.argv[2]):  # bringup's own scheduling: a time-shared reference falls behind under load
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(sys.argv[2])))
rclpy.init()

def cls(name):
    pkg, _, typ = name.split("/")
    return getattr(importlib.import_module(pkg + ".msg"), typ)

ex = EventsExecutor()
nodes, subs = [], []
for k, group in enumerate(json.loads(sys.argv[1])):  # one node per group, as bringup has
    nodes.append(rclpy.create_node(f"bare_reference_{k}"))
    subs += [nodes[-1].create_subscription(cls(t), name, lambda m: None, 100, raw=raw)
             for name, t, raw in group]
    ex.add_node(nodes[-1])
print("up", flush=True)
try:
    while rclpy.ok():
        ex.spin_once(timeout_sec=0.1)
except KeyboardInterrupt:
    pass
"""


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for {pid}")


def chunk_indexes(mcap: Path) -> tuple[int, int]:
    """(count, bytes) of the chunk index records in an MCAP file's summary: what the writer
    holds in memory until it closes the file, one per chunk."""
    with open(mcap, "rb") as f:
        f.seek(-(8 + 1 + 8 + 20), os.SEEK_END)  # footer record (opcode, length, body), magic
        op, _, summary_start, offsets_start, _ = struct.unpack("<BQQQI", f.read(29))
        if op != 0x02 or summary_start == 0:
            raise ValueError(f"{mcap}: no MCAP footer with a summary")
        f.seek(offsets_start)
        end = os.path.getsize(mcap) - 37
        groups = {}
        while f.tell() < end:
            rop, length = struct.unpack("<BQ", f.read(9))
            body = f.read(length)
            if rop == 0x0E:  # summary offset: group opcode, start, length
                g, start, glen = struct.unpack("<BQQ", body[:17])
                groups[g] = (start, glen)
        start, glen = groups.get(0x08, (0, 0))
        f.seek(start)
        count, at = 0, 0
        while at < glen:
            _, length = struct.unpack("<BQ", f.read(9))
            f.seek(length, os.SEEK_CUR)
            at += 9 + length
            count += 1
    return count, glen


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=300.0, help="measured window (s)")
    ap.add_argument("--rate-hz", type=float, default=500.0)
    ap.add_argument("--mode", choices=("single", "multi", "loop"), default="multi")
    ap.add_argument("--warmup-s", type=float, default=20.0)
    ap.add_argument("--cycle-time-s", type=float, default=8.0)
    ap.add_argument("--record", action="store_true",
                    help="bringup --record into a temporary bag folder (removed after)")
    ap.add_argument("--keep-bag", metavar="DIR", default=None,
                    help="with --record: the bag folder to write and keep (must not exist)")
    ap.add_argument("--rt-priority", type=int, default=DEFAULT_PRIORITY,
                    help="SCHED_FIFO priority of bringup (its --rt-priority) and of the "
                         f"reference (default {DEFAULT_PRIORITY}, bringup's; 0: time-shared)")
    args = ap.parse_args(argv)

    domain, lock = lease_domain()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    cycles = math.ceil((args.warmup_s + args.seconds + 10.0) / args.cycle_time_s)
    groups = [list(SUMMARY_SUBSCRIPTIONS)]
    bag = tmp = None
    if args.record or args.keep_bag:
        if args.keep_bag:
            bag = Path(args.keep_bag)
        else:
            tmp = Path(tempfile.mkdtemp(prefix="bench_memory_"))
            bag = tmp / "bag"
        # the bag recorder's node: every recorded topic raw, beside the summary's own
        groups.append([(name, t, True) for name, t in RECORD_TOPICS.items()])
    bare = subprocess.Popen([sys.executable, "-c", BARE, json.dumps(groups),
                             str(args.rt_priority)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            start_new_session=True)
    assert bare.stdout.readline().strip() == "up"
    bringup = subprocess.Popen(
        [sys.executable, "-m", "orthosis_ros.commands.cli", "bringup", "--mode", args.mode,
         "--rate-hz", str(args.rate_hz), "--cycle-time-s", str(args.cycle_time_s),
         "--cycles", str(cycles), "--rt-priority", str(args.rt_priority)]
        + (["--record", str(bag)] if bag else []), env=env,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    samples: list[tuple[float, float, float]] = []
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < args.warmup_s + args.seconds:
            if bringup.poll() is not None:
                break
            samples.append((time.monotonic() - t0, rss_mb(bringup.pid), rss_mb(bare.pid)))
            time.sleep(1.0)
        load = os.getloadavg()
        try:  # let the run end on its own (its summary), 10 s of gait are left
            out = bringup.communicate(timeout=cycles * args.cycle_time_s + 120.0)[0]
        except subprocess.TimeoutExpired:
            os.killpg(bringup.pid, signal.SIGINT)
            out = bringup.communicate(timeout=60)[0]
    finally:
        for p in (bringup, bare):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        bare.wait(timeout=30)
        lock.close()
    window = [s for s in samples if s[0] >= args.warmup_s]
    if len(window) < 2:
        print(out)
        print("bench_memory: bringup ended before the window", file=sys.stderr)
        return 1
    (ta, ba, ra), (tb, bb, rb) = window[0], window[-1]
    minutes = (tb - ta) / 60.0
    grow_b, grow_r = bb - ba, rb - ra
    print(f"bench_memory: bringup --mode {args.mode} at {args.rate_hz:g} Hz"
          + (" --record" if bag else "") + f", both at SCHED_FIFO {args.rt_priority}"
          f", {tb - ta:.0f} s window after {args.warmup_s:g} s"
          f" warm-up, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (1, 5, 15 min)")
    print(f"  bringup process RSS: {ba:.1f} -> {bb:.1f} MB, growth {grow_b:+.2f} MB "
          f"({grow_b / minutes:+.2f} MB/min)")
    print(f"  bare rclpy reference: {ra:.1f} -> {rb:.1f} MB, growth {grow_r:+.2f} MB "
          f"({grow_r / minutes:+.2f} MB/min)")
    print(f"  bringup above the reference: {grow_b - grow_r:+.2f} MB over the window")
    step = max(1, len(window) // 10)
    print("  t (s), bringup RSS (MB), reference RSS (MB): " + "; ".join(
        f"{t:.0f} {b:.1f} {r:.1f}" for t, b, r in window[::step]))
    lines = [line for line in out.splitlines() if line.strip()]
    first = next((i for i, line in enumerate(lines)
                  if line.startswith(f"orthosis bringup ({args.mode}):")), len(lines) - 9)
    print("  " + "\n  ".join(lines[max(first - 3, 0):]))
    if bag is not None:
        try:
            mcap = next(bag.glob("*.mcap"))
            size = mcap.stat().st_size
            count, nbytes = chunk_indexes(mcap)
            run_min = (cycles * args.cycle_time_s) / 60.0
            print(f"  bag {bag}: {size / 1e6:.1f} MB, {count} chunks; the chunk indexes kept "
                  f"in memory until close: {nbytes} B ({nbytes / 1e3 / run_min:.1f} kB per "
                  f"minute of run, {nbytes / max(count, 1):.0f} B each, plus ~41 B of Python "
                  "object each)")
        except (StopIteration, OSError, ValueError, struct.error) as exc:
            print(f"  bag {bag}: not read ({exc})")
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
