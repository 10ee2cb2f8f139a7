"""Find what stalls a bringup's driver tick (issue 15 item 8, issue 12 item 6).

Run: ``source scripts/env.sh; .venv/bin/python benchmarks/stall_probe.py [--seconds 120]
[--mode single|multi|loop] [--rate-hz 500] [--hog] [--priority 20] [--perf] [--py-spy]
[--out DIR] [-- BRINGUP_ARGS...]`` (e.g. ``-- --paper-clock --record /tmp/bag``).

``orthosis bringup`` runs as a child of this process. In the process that runs the driver's
guard (bringup itself in ``--mode single``, the sim_driver node in ``multi``, the control loop
in ``loop``), a ``sitecustomize`` module put on its path wraps ``DriverGuard.watchdog`` (called
once a driver period: the driver's timer, or the loop's step) so that it writes its time
(CLOCK_MONOTONIC) into a shared page; no file of the project is changed. This process samples
every ``--sample-ms`` the scheduler statistics of every thread of bringup's process tree and of
the hogs (``/proc/<pid>/task/<tid>/schedstat``: CPU time, time runnable but waiting for a CPU,
times scheduled) and the per-CPU times (``/proc/stat``). When the tick is more than
``--stall-ms`` late it prints, for the window from the last tick to the next one:

* per thread: the CPU time it ran and the time it waited runnable, and its state, CPU,
  policy and kernel wait channel when the stall was seen (a thread blocked on a futex holds no
  CPU: the GIL or a lock; a runnable one waiting is held off by the scheduler: every real-time
  thread of a CPU waiting 50 ms at once, about once a second, is the kernel's real-time
  throttling, ``sched_rt_runtime_us``);
* per CPU: user / system / idle / steal time;
* the real-time threads of other processes that were runnable then;
* with ``--py-spy``, a ``py-spy dump --native`` of the process at the moment of detection;
* with ``--perf``, a ``perf record`` flight recorder of the scheduler's switch, wake-up and
  migration events, written out around each stall (``perf sched timehist -i FILE``).

At the end: each process's CPU share over the 1 s windows of the gait, the real-time CPU of the
machine's other processes, and, from the guard's process, the late ticks and the cyclic
collector's passes over 1 ms (``gc.callbacks``).

``--priority`` (default 0) runs this sampler under SCHED_FIFO at that priority, above
bringup's 10, so that it sees the stall while it happens; 0 runs it time-shared at nice -20,
outside the real-time budget it measures (but starved while real-time threads take both CPUs).
"""

from __future__ import annotations

import argparse
import json
import math
import mmap
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

HOG = "while True: pass"
TICK = struct.Struct("dq")  # the driver tick's monotonic time (s) and count


#: put on the PYTHONPATH of bringup (through a ``sitecustomize`` module in ``--out``): in the
#: process that runs the driver's guard (bringup in ``--mode single``, the sim_driver node in
#: ``multi``, the control loop in ``loop``), each call of ``DriverGuard.watchdog`` (once a
#: driver period: the driver's timer, or the loop's step) writes its time into the shared page
SITECUSTOMIZE = """
import os, sys
_page = os.environ.get("STALL_PROBE_PAGE")
_argv = " ".join(getattr(sys, "orig_argv", []))
if _page and os.environ.get("STALL_PROBE_TARGET", "-") in _argv:
    import atexit, gc, json, mmap, struct, time
    _tick = struct.Struct("dq")
    _file = open(_page, "r+b")
    _shared = mmap.mmap(_file.fileno(), _tick.size)
    _gc, _late, _t0, _last, _first = [], [], [0.0], [None, 0], []

    def _on_gc(phase, info):
        if phase == "start":
            _t0[0] = time.monotonic()
        elif time.monotonic() - _t0[0] > 1e-3:
            _gc.append((_t0[0], info["generation"], time.monotonic() - _t0[0]))

    gc.callbacks.append(_on_gc)
    from orthosis_ros.control import driver_guard as _dg
    _orig = _dg.DriverGuard.watchdog

    def _watchdog(self, now_s):
        now = time.monotonic()
        if _last[0] is not None and now - _last[0] > 3.0 / self.config.rate_hz:
            _late.append((_last[0], now - _last[0]))
        _last[0] = now
        _last[1] += 1
        if not _first:
            _first.append(now)
        _tick.pack_into(_shared, 0, now, _last[1])
        return _orig(self, now_s)

    _dg.DriverGuard.watchdog = _watchdog

    @atexit.register
    def _report():
        print("STALL_PROBE_CHILD " + json.dumps({"gc": _gc, "late": _late,
                                                 "first_tick": _first[0] if _first else None}),
              flush=True)
"""
TARGETS = {"single": "orthosis_ros.commands.cli", "multi": "orthosis_ros.nodes.sim_driver",
           "loop": "orthosis_ros.nodes.control_loop"}


def read_schedstat(fd: int) -> tuple[int, int, int]:
    try:
        a, b, c = os.pread(fd, 128, 0).split()[:3]
        return int(a), int(b), int(c)
    except (OSError, ValueError):
        return (-1, -1, -1)


def cpu_times() -> list[list[int]]:
    """Per CPU: user, nice, system, idle, iowait, irq, softirq, steal (clock ticks)."""
    out = []
    with open("/proc/stat") as f:
        for line in f:
            if line.startswith("cpu") and line[3].isdigit():
                out.append([int(x) for x in line.split()[1:9]])
    return out


class Threads:
    """Open schedstat descriptors of every thread of some processes, refreshed on demand."""

    def __init__(self) -> None:
        self.fds: dict[tuple[int, int], int] = {}
        self.names: dict[tuple[int, int], str] = {}

    def refresh(self, pids: list[int]) -> None:
        seen = set()
        for pid in pids:
            try:
                tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
            except OSError:
                continue
            for tid in tids:
                key = (pid, tid)
                seen.add(key)
                if key in self.fds:
                    continue
                try:
                    self.fds[key] = os.open(f"/proc/{pid}/task/{tid}/schedstat", os.O_RDONLY)
                    self.names[key] = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
                except OSError:
                    pass
        for key in [k for k in self.fds if k not in seen]:
            os.close(self.fds.pop(key))

    def sample(self) -> dict[tuple[int, int], tuple[int, int, int]]:
        return {k: read_schedstat(fd) for k, fd in self.fds.items()}


def thread_state(pid: int, tid: int) -> str:
    try:
        stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        fields = stat[stat.rindex(")") + 2:].split()
        state, cpu, policy = fields[0], fields[36], fields[38]
        wchan = Path(f"/proc/{pid}/task/{tid}/wchan").read_text().strip() or "-"
        return f"{state} cpu{cpu} pol{policy} {wchan}"
    except (OSError, IndexError, ValueError):
        return "gone"


def group_pids(root: int) -> list[int]:
    """``root`` and its descendants (bringup's node processes have sessions of their own)."""
    parent = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
                parent[int(d)] = int(stat[stat.rindex(")") + 2:].split()[1])
            except (OSError, ValueError, IndexError):
                pass
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo += [c for c, p in parent.items() if p == pid]
    return out


def realtime_threads() -> dict[tuple[int, int], tuple[int, str, str]]:
    """Every SCHED_FIFO/SCHED_RR thread of the machine: (pid, tid) -> (CPU time ns, state,
    process name)."""
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            tids = os.listdir(f"/proc/{d}/task")
        except OSError:
            continue
        for t in tids:
            try:
                stat = Path(f"/proc/{d}/task/{t}/stat").read_text()
                f = stat[stat.rindex(")") + 2:].split()
                if f[38] not in ("1", "2"):
                    continue
                ns = int(Path(f"/proc/{d}/task/{t}/schedstat").read_text().split()[0])
                out[(int(d), int(t))] = (ns, f[0], stat[stat.index("(") + 1:stat.rindex(")")])
            except (OSError, ValueError, IndexError):
                pass
    return out


def process_name(pid: int) -> str:
    """``bringup``, a node module's last part, or the command's first word."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return str(pid)
    words = [a.decode(errors="replace") for a in argv if a]
    if "bringup" in words:
        return "bringup"
    if "-m" in words and words.index("-m") + 1 < len(words):
        return words[words.index("-m") + 1].rsplit(".", 1)[-1]
    return Path(words[0]).name if words else str(pid)


def describe(window, names, states, hogs, cpus0, cpus1, t_last, t_next) -> list[str]:
    """The stall window: per thread CPU and run-queue wait deltas (ms)."""
    first, last = window[0][1], window[-1][1]
    lines = [f"  window {1e3 * (window[-1][0] - window[0][0]):.1f} ms sampled; tick gap "
             f"{1e3 * (t_next - t_last):.1f} ms"]
    rows = []
    for key, (c1, w1, n1) in last.items():
        c0, w0, n0 = first.get(key, (c1, w1, n1))
        if c0 < 0 or c1 < 0:
            continue
        dc, dw, dn = (c1 - c0) / 1e6, (w1 - w0) / 1e6, n1 - n0
        if dc > 0.2 or dw > 0.2 or key in states:
            rows.append((dc + dw, key, dc, dw, dn))
    for _, key, dc, dw, dn in sorted(rows, reverse=True)[:14]:
        who = "hog" if key[0] in hogs else names.get(key, "?")
        lines.append(f"    {key[0]}/{key[1]} {who:<16} ran {dc:7.2f} ms, waited {dw:7.2f} ms "
                     f"runnable, {dn:3d} slices; at detection: {states.get(key, '')}")
    hz = os.sysconf("SC_CLK_TCK")
    for i, (a, b) in enumerate(zip(cpus0, cpus1)):
        d = [(y - x) * 1e3 / hz for x, y in zip(a, b)]
        lines.append(f"    cpu{i}: user {d[0] + d[1]:.0f} ms, system {d[2] + d[5] + d[6]:.0f}, "
                     f"idle {d[3] + d[4]:.0f}, steal {d[7]:.0f}")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=120.0, help="gait time (whole cycles)")
    ap.add_argument("--mode", choices=("single", "loop", "multi"), default="single")
    ap.add_argument("--rate-hz", type=float, default=500.0)
    ap.add_argument("--cycle-time-s", type=float, default=8.0)
    ap.add_argument("--hog", action="store_true", help="one CPU hog per core beside it")
    ap.add_argument("--stall-ms", type=float, default=25.0)
    ap.add_argument("--sample-ms", type=float, default=5.0)
    ap.add_argument("--priority", type=int, default=0,
                    help="this sampler's SCHED_FIFO priority (default 0: time-shared at nice "
                         "-20, so that its own CPU is not counted in the real-time budget)")
    ap.add_argument("--perf", action="store_true", help="perf sched flight recorder")
    ap.add_argument("--py-spy", action="store_true", help="py-spy dump on a stall")
    ap.add_argument("--max-reports", type=int, default=12)
    ap.add_argument("--out", default="/tmp/stall_probe", help="folder for perf/py-spy files")
    ap.add_argument("--repo", default=str(REPO),
                    help="the checkout whose orthosis_ros runs (default this one; another "
                         "checkout gives a before/after pair on the same machine)")
    ap.add_argument("bringup_args", nargs="*", help="more bringup arguments (after --)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from orthosis_ros.ros.domain_leases import lease_domain
    domain, lock = lease_domain()
    page_path = out / "tick.page"
    page_path.write_bytes(b"\0" * TICK.size)
    page = open(page_path, "r+b")
    shared = mmap.mmap(page.fileno(), TICK.size)
    cycles = max(1, math.ceil((args.seconds + 2.0) / args.cycle_time_s))
    site = out / "site"
    site.mkdir(exist_ok=True)
    (site / "sitecustomize.py").write_text(SITECUSTOMIZE)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), STALL_PROBE_PAGE=str(page_path),
               STALL_PROBE_TARGET=TARGETS[args.mode],
               PYTHONPATH=os.pathsep.join([str(site), str(Path(args.repo).resolve()),
                                           os.environ.get("PYTHONPATH", "")]))
    hogs = [subprocess.Popen([sys.executable, "-c", HOG], start_new_session=True)
            for _ in range(os.cpu_count() or 1)] if args.hog else []
    perf = None
    if args.perf:
        perf = subprocess.Popen(
            ["perf", "record", "-q", "-a", "--overwrite", "-m", "4M", "--switch-output=signal",
             "-e", "sched:sched_switch", "-e", "sched:sched_wakeup", "-e",
             "sched:sched_migrate_task", "-o", str(out / "perf.data")],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    load0 = os.getloadavg()
    cmd = [sys.executable, "-m", "orthosis_ros.commands.cli", "bringup", "--mode", args.mode,
           "--rate-hz", f"{args.rate_hz:g}", "--cycle-time-s", f"{args.cycle_time_s:g}",
           "--cycles", str(cycles), *args.bringup_args]
    bringup = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True, start_new_session=True, cwd=args.repo)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(bringup.stdout), daemon=True)
    reader.start()
    try:
        if args.priority:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.priority))
        else:  # out of the real-time budget that the kernel throttles (sched_rt_runtime_us)
            os.setpriority(os.PRIO_PROCESS, 0, -20)
    except OSError as exc:
        print(f"stall_probe: sampler priority not set ({exc})")
    threads = Threads()
    hog_pids = {p.pid for p in hogs}
    ring: list = []
    reports = 0
    stalls: list[tuple[float, float]] = []
    next_refresh = 0.0
    dt = args.sample_ms / 1e3
    t_start = time.monotonic()
    names: dict[int, str] = {}
    shares: dict[int, list[float]] = {}  # pid -> its CPU share over each 1 s of the gait
    prev_cpu = None
    rt_prev, rt_shares = None, []  # real-time CPU of the machine outside bringup, per 1 s
    try:
        while bringup.poll() is None:
            now = time.monotonic()
            if now >= next_refresh:
                if ring:
                    cpu: dict[int, int] = {}
                    for k, v in ring[-1][1].items():
                        if v[0] >= 0:
                            cpu[k[0]] = cpu.get(k[0], 0) + v[0]
                    if prev_cpu is not None and TICK.unpack_from(shared, 0)[1]:
                        for pid, c in cpu.items():
                            if pid in prev_cpu[1]:
                                shares.setdefault(pid, []).append(
                                    (c - prev_cpu[1][pid]) / 1e9 / (now - prev_cpu[0]))
                    prev_cpu = (now, cpu)
                pids = group_pids(bringup.pid)
                mine = set(pids) | {os.getpid()}
                t_rt = {k: v[0] for k, v in realtime_threads().items() if k[0] not in mine}
                if rt_prev is not None and TICK.unpack_from(shared, 0)[1]:
                    rt_shares.append(sum(c - rt_prev[1][k] for k, c in t_rt.items()
                                         if k in rt_prev[1]) / 1e9 / (now - rt_prev[0]))
                rt_prev = (now, t_rt)
                for pid in pids:
                    if pid not in names:
                        names[pid] = process_name(pid)
                for pid in hog_pids:
                    names[pid] = "a hog"
                threads.refresh(pids + sorted(hog_pids))
                next_refresh = now + 1.0
            ring.append((now, threads.sample(), cpu_times()))
            del ring[:-int(2.0 / dt)]
            t_tick, n_tick = TICK.unpack_from(shared, 0)
            if n_tick and t_tick > 0 and now - t_tick > args.stall_ms / 1e3:
                # stalled: what every thread is doing now, then wait for the next tick
                states = {k: thread_state(*k) for k in threads.fds
                          if k[0] not in hog_pids}
                mine = set(group_pids(bringup.pid)) | {os.getpid()}
                others_rt = sorted({f"{v[2]}[{k[0]}]" for k, v in realtime_threads().items()
                                    if v[1] == "R" and k[0] not in mine})
                spy = None
                if args.py_spy and reports < args.max_reports:
                    spy = subprocess.Popen(
                        [str(Path(sys.executable).parent / "py-spy"), "dump", "--native",
                         "--pid", str(bringup.pid)], stdout=subprocess.PIPE,
                        stderr=subprocess.STDOUT, text=True)
                while bringup.poll() is None:
                    t2, n2 = TICK.unpack_from(shared, 0)
                    if n2 != n_tick:
                        break
                    time.sleep(dt)
                    ring.append((time.monotonic(), threads.sample(), cpu_times()))
                    if time.monotonic() - t_tick > 5.0:
                        break
                t_next, _ = TICK.unpack_from(shared, 0)
                stalls.append((t_tick - t_start, t_next - t_tick))
                if perf is not None and reports < args.max_reports:
                    time.sleep(0.05)
                    perf.send_signal(signal.SIGUSR2)
                if reports < args.max_reports:
                    window = [r for r in ring if r[0] >= t_tick - dt]
                    print(f"stall {len(stalls)} at {t_tick - t_start:.1f} s: "
                          f"{1e3 * (t_next - t_tick):.1f} ms without a driver tick")
                    for x in describe([(t, s) for t, s, _ in window], threads.names, states,
                                      hog_pids, window[0][2], window[-1][2], t_tick, t_next):
                        print(x)
                    print(f"    other real-time threads runnable then: {others_rt or 'none'}")
                    if spy is not None:
                        text = spy.communicate(timeout=30)[0]
                        print("    py-spy: " + "\n    ".join(text.splitlines()[:60]))
                    sys.stdout.flush()
                    reports += 1
                ring.clear()
            time.sleep(max(0.0, dt - (time.monotonic() - now)))
    finally:
        if args.priority:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        if bringup.poll() is None:
            os.killpg(bringup.pid, signal.SIGINT)
        rc = bringup.wait(timeout=60)
        reader.join(timeout=10)
        for p in hogs:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        if perf is not None:
            perf.send_signal(signal.SIGINT)
            perf.wait(timeout=30)
        lock.close()
    text = "".join(lines)
    summary = [x for x in text.splitlines() if not x.startswith("STALL_PROBE_CHILD")]
    print(f"bringup exit {rc}; load {load0[0]:.2f} -> {os.getloadavg()[0]:.2f}")
    print("  " + "\n  ".join(summary[-14:]))
    for x in text.splitlines():
        if x.startswith("STALL_PROBE_CHILD "):
            got = json.loads(x.split(" ", 1)[1])
            print(f"child: {len(got['late'])} driver ticks over 3 periods late; longest "
                  + ", ".join(f"{1e3 * g:.1f} ms at {t - t_start:.1f} s" for t, g in
                              sorted(got["late"], key=lambda x: -x[1])[:8]))
            first = got.get("first_tick") or math.inf
            for label, passes in (("before the guard's first tick", [x for x in got["gc"]
                                                             if x[0] < first]),
                                  ("from the guard's first tick on", [x for x in got["gc"]
                                                              if x[0] >= first])):
                print(f"child: {len(passes)} collector passes over 1 ms {label}; longest "
                      + ", ".join(f"gen{g} {1e3 * d:.1f} ms at {t - t_start:.1f} s"
                                  for t, g, d in sorted(passes, key=lambda x: -x[2])[:5]))
    for pid, got in shares.items():
        v = sorted(got[1:-2]) or [math.nan]
        print(f"CPU of {names.get(pid, pid)} over 1 s windows of the gait (cores): median "
              f"{v[len(v) // 2]:.2f}, max {v[-1]:.2f}, min {v[0]:.2f} ({len(v)} windows)")
    if rt_shares:
        v = sorted(rt_shares)
        print(f"real-time CPU of other processes of the machine over 1 s windows (cores): "
              f"median {v[len(v) // 2]:.2f}, max {v[-1]:.2f}")
    print(f"this sampler's own CPU: {time.process_time() / (time.monotonic() - t_start):.2f} "
          f"of a core ({'SCHED_FIFO ' + str(args.priority) if args.priority else 'time-shared'}"
          "; under SCHED_FIFO it counts against the same real-time budget)")
    print(f"sampler: {len(stalls)} stalls over {args.stall_ms:g} ms: "
          + ", ".join(f"{1e3 * g:.0f} ms at {t:.0f} s" for t, g in stalls[:30]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
