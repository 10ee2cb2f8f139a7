"""Real-time scheduling of the controller's processes (issue 15, item 8).

The stale-input limits (15 periods and never under 20 ms, :func:`orthosis_ros.control.
driver_guard.stale_limit_s`) are what a control loop scheduled ahead of ordinary work holds;
on a loaded machine, time-shared processes are descheduled for longer. Measured here (2 cores,
load average 10-15 from other sessions, ``bringup --mode multi --rate-hz 100``, 16 s): under the
default time-sharing policy the driver saw commands 195-330 ms old (limit 150 ms) and tripped,
also at ``nice -10``; under ``SCHED_FIFO`` the largest input age was 18 ms. So ``orthosis
bringup`` puts itself and the node processes it starts (``$ORTHOSIS_RT_PRIORITY``, read by
:func:`orthosis_ros.ros.spin.run_node`) under ``SCHED_FIFO`` at a low real-time priority once
they are set up, as a deployed controller's control threads are.
The kernel's real-time throttling (``sched_rt_runtime_us``, 95 % of each second by default)
still leaves the rest of the machine its share if a node runs away.

That throttling is also the limit of a real-time configuration (issue 15 item 8, issue 12 item
6; measured with ``benchmarks/stall_probe.py``): the kernel counts the CPU time of every
real-time thread on a CPU, of every process, and once they have used 950 ms of a second there
it stops them all for the rest of that second. The signature, seen on this 2-core machine: every
real-time thread on one CPU runnable and waiting for 50-55 ms at once, about once a second,
while time-shared processes (the hog) run. ``bringup --mode single`` at 500 Hz carries the four
nodes, their DDS hops and bringup's recorder in one thread, 0.75-1.0 of a core (its 1 s
windows, the paper's clock, no hog); it is stopped that way and trips the 30 ms stale limits
(:func:`single_mode_warning`). ``--mode multi --record`` at 500 Hz needed 1.75 cores of
real-time CPU over its five processes and was stopped on both CPUs. The control loop at
500 Hz (``--mode loop``) used 0.28 of a core and its observer 0.15, and held. The rule kept:
when CPU is the limit, work is taken out of the tick (:func:`orthosis_ros.ros.cdr.cdr_length`
for the recorder), not the scheduler tuned around it.
"""

from __future__ import annotations

import os
import sys
import threading
import time

__all__ = ["DEFAULT_PRIORITY", "MAX_CPU_SHARE", "PRIORITY_ENV", "SINGLE_MODE_CPU_PER_TICK_S",
           "set_realtime_priority", "priority_from_environment", "go_realtime",
           "start_cpu_budget", "rt_runtime_share", "single_mode_warning", "CpuMeter"]

#: low in the 1-99 range: above every time-shared process, below the kernel's own threads
DEFAULT_PRIORITY = 10
#: a node process under real-time scheduling using more than this share of one core over a
#: window drops back to time-sharing (:func:`start_cpu_budget`): one that cannot keep up must
#: not starve the machine (seen: the dynamics and driver processes under ``PYTHONMALLOC=debug``
#: at 95 % each, both cores taken). The node processes of ``--mode multi`` use 1-30 % of a
#: core. ``bringup`` itself runs without a budget: in ``--mode single`` it carries all four
#: nodes at about 80 % of a core at 500 Hz, and one Python thread (the GIL) cannot take more
#: than about one core of the two.
MAX_CPU_SHARE = 0.6
#: the priority ``orthosis bringup`` gives its node processes (read by ``run_node``)
PRIORITY_ENV = "ORTHOSIS_RT_PRIORITY"
#: CPU time per tick of ``orthosis bringup --mode single`` (the four nodes, eleven publishes and
#: about twenty DDS takes a tick, bringup's recorder), measured here at 500 Hz on the paper's
#: clock: 0.75-0.98 of a core in the median 1 s window of three runs (load 8-13; the wearer adds
#: to it). The start-up warning's estimate (:func:`single_mode_warning`)
SINGLE_MODE_CPU_PER_TICK_S = 1.7e-3


def set_realtime_priority(priority: int) -> str:
    """Put every thread of this process under ``SCHED_FIFO`` at ``priority`` (1-99; 0 leaves
    it alone); threads started later inherit it.

    Returns one line saying what was done: the policy set, or why not (no permission: it needs
    ``CAP_SYS_NICE`` or an ``rtprio`` limit of at least ``priority``); never raises for that.
    """
    if priority == 0:
        return "time-shared scheduling (real-time priority 0)"
    if not 1 <= priority <= 99:
        raise ValueError(f"real-time priority must be 0 (off) or in [1, 99], got {priority}")
    try:
        # sched_setscheduler acts on one thread: the executor's, the DDS threads, the workers
        for tid in sorted(int(x) for x in os.listdir("/proc/self/task")):
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            except ProcessLookupError:  # a thread that has ended since
                pass
    except (PermissionError, OSError) as exc:
        return (f"SCHED_FIFO {priority} not permitted ({exc.strerror or exc}): time-shared "
                "scheduling, the stale-input limits may trip on a loaded machine (allow it "
                "with CAP_SYS_NICE or 'ulimit -r')")
    return f"SCHED_FIFO priority {priority}"


def priority_from_environment() -> int:
    """``$ORTHOSIS_RT_PRIORITY`` (set by ``orthosis bringup`` for its node processes), 0 when
    unset or not an integer."""
    try:
        return int(os.environ.get(PRIORITY_ENV, "0"))
    except ValueError:
        return 0


def go_realtime(priority: int, budget: float | None = MAX_CPU_SHARE) -> str:
    """:func:`set_realtime_priority` and, when it took and ``budget`` is not None,
    :func:`start_cpu_budget` with it. Called once a
    process is set up (imports and configuration are not real-time work, and a start-up at
    full CPU would otherwise trip the budget or starve the machine)."""
    msg = set_realtime_priority(priority)
    if msg.startswith("SCHED_FIFO priority") and budget is not None:
        start_cpu_budget(budget)
    return msg


def start_cpu_budget(max_share: float = MAX_CPU_SHARE, window_s: float = 2.0) -> bool:
    """If this process is under ``SCHED_FIFO``/``SCHED_RR``: a daemon thread that drops it (all
    its threads) back to time-sharing, once, when its CPU time over ``window_s`` exceeds
    ``max_share`` of one core, and says so on stderr. Returns whether the thread was started."""
    if os.sched_getscheduler(0) not in (os.SCHED_FIFO, os.SCHED_RR):
        return False

    def watch() -> None:
        t_cpu, t_wall = time.process_time(), time.monotonic()
        while True:
            time.sleep(window_s)
            c, w = time.process_time(), time.monotonic()
            share = (c - t_cpu) / max(w - t_wall, 1e-9)
            t_cpu, t_wall = c, w
            if share > max_share:
                for tid in (int(x) for x in os.listdir("/proc/self/task")):
                    try:
                        os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
                    except OSError:
                        pass
                print(f"{os.path.basename(sys.argv[0])} [{os.getpid()}]: {100 * share:.0f} % "
                      f"of a core over {window_s:g} s under real-time scheduling (budget "
                      f"{100 * max_share:.0f} %): back to time-shared scheduling",
                      file=sys.stderr, flush=True)
                return

    threading.Thread(target=watch, name="cpu_budget", daemon=True).start()
    return True


def rt_runtime_share() -> float | None:
    """The share of each CPU's time the kernel lets real-time threads use
    (``sched_rt_runtime_us`` / ``sched_rt_period_us``: 0.95 by default), None when it is
    unlimited (-1) or cannot be read."""
    try:
        with open("/proc/sys/kernel/sched_rt_runtime_us") as f:
            runtime = int(f.read())
        with open("/proc/sys/kernel/sched_rt_period_us") as f:
            period = int(f.read())
    except (OSError, ValueError):
        return None
    return None if runtime < 0 or period <= 0 else runtime / period


def single_mode_warning(rate_hz: float, priority: int) -> str | None:
    """One line for ``orthosis bringup --mode single`` at a rate its one thread cannot hold
    in real time: when :data:`SINGLE_MODE_CPU_PER_TICK_S` at ``rate_hz`` exceeds
    :data:`MAX_CPU_SHARE` of a core (from about 350 Hz). None below that.

    A warning, not a refusal: a trip is the safe side (the driver holds the knee and ramps off),
    and the mode is still what a quicker machine or a test of the node graph may want; the
    measured share at the end of the run says how close it came (:class:`CpuMeter`).
    """
    need = SINGLE_MODE_CPU_PER_TICK_S * float(rate_hz)
    if need <= MAX_CPU_SHARE:
        return None
    budget = rt_runtime_share()
    why = (f"under SCHED_FIFO the kernel stops real-time threads that have used "
           f"{100 * budget:.0f} % of a CPU for the rest of each second (sched_rt_runtime_us), "
           "up to 50 ms, which trips the stale-input limits" if priority and budget
           else "time-shared, a loaded machine delays it past the stale-input limits")
    return (f"--mode single at {rate_hz:g} Hz runs the four nodes in one thread: about "
            f"{need:.2f} of a core here ({1e3 * SINGLE_MODE_CPU_PER_TICK_S:.1f} ms of CPU per "
            f"{1e3 / rate_hz:.1f} ms period); {why}. --mode loop holds 500 Hz at about 0.3 of "
            "a core (README, 'Which mode when')")


class CpuMeter:
    """This process's CPU time against the wall clock from :meth:`start`: its share of one
    core (``orthosis bringup`` reports it when it is near the real-time budget)."""

    def __init__(self) -> None:
        self.start()

    def start(self) -> None:
        self.t_cpu, self.t_wall = time.process_time(), time.monotonic()

    def share(self) -> float:
        """CPU seconds per wall second since :meth:`start` (all threads of the process)."""
        return (time.process_time() - self.t_cpu) / max(time.monotonic() - self.t_wall, 1e-9)

    def note(self, what: str, limit: float = MAX_CPU_SHARE) -> str | None:
        """One line when the share exceeds ``limit``: what it is near (the real-time budget
        under SCHED_FIFO), ``what`` naming the work this process carried. None below."""
        share = self.share()
        if share <= limit:
            return None
        realtime = os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR)
        budget = rt_runtime_share()
        near = (f"against the kernel's real-time budget of {budget:.2f} of each CPU "
                "(beyond it real-time threads stop for up to 50 ms a second)"
                if realtime and budget else "time-shared")
        return f"this process ({what}) used {share:.2f} of a core over the gait, {near}"
