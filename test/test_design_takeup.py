"""Live take-up of a published design off the control path (issue 12 item 6).

The build of a design's tables runs in ros/takeup.py's worker process (the nodes) or on its
take-up thread (a closure build); the proof here is by construction, not by timing: the
take-up is held (a file the worker waits on, or an event on the node's finish) while the test
keeps ticking, so every tick in that window is answered, with the old design, before the
take-up ends; the swap then happens at a tick boundary, on the control thread, with the new
design's numbers (the core's fb.analyze as reference) at 100, 500 and 1000 Hz. From outside
the node (``/proc``, signals): the worker process has no rclpy in it, runs time-shared (out of
the real-time class), and is gone after ``destroy_node``, SIGTERM or SIGKILL of the node's
process.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose

from orthosis_ros.ros import takeup_worker
from orthosis_ros.ros.takeup import DesignTakeUp

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
import takeup_builds  # noqa: E402  (module-level builds a worker process imports by name)


def _wait(cond, timeout_s: float = 30.0, step_s: float = 0.01) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step_s)
    return cond()


def _proc_state(pid: int) -> str | None:
    """The state letter in ``/proc/<pid>/stat`` (``Z``: exited, not reaped), None if gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return text.rsplit(")", 1)[1].split()[0]


def _ended(pid: int) -> bool:
    return _proc_state(pid) in (None, "Z")


def _nice_of(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[16])


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out += [int(x) for x in (task / "children").read_text().split()]
        except (FileNotFoundError, ProcessLookupError):
            pass
    return out


def test_worker_builds_the_latest_and_refuses_with_a_reason() -> None:
    release = threading.Event()
    built_on = []

    built = []

    def build(design):
        built_on.append(threading.current_thread().name)
        built.append(design)
        if design == "bad":
            raise ValueError("does not assemble")
        release.wait(10)
        return design.upper()

    t = DesignTakeUp(build, "unit")
    try:
        t.submit("a")           # returns while the build is held: it does not run here
        t.submit("b")
        t.submit("c")           # supersedes b, which never builds
        assert t.poll() is None and t.busy
        release.set()
        for _ in range(500):
            if not t.busy:
                break
            threading.Event().wait(0.01)
        # a and then the latest, c, were built (b never), on the worker; the swap sees c
        assert built == ["a", "c"]
        assert t.poll().built == "C" and t.poll() is None
        assert built_on == ["unit-takeup_0", "unit-takeup_0"]
        assert threading.current_thread().name not in built_on
        t.submit("bad")
        for _ in range(200):
            r = t.poll()
            if r is not None:
                break
            threading.Event().wait(0.01)
        assert r.built is None and r.error == "does not assemble"
        assert t.swapped == 1
    finally:
        release.set()
        t.shutdown()


def test_what_a_swap_replaced_is_freed_and_logged_on_the_takeup_thread() -> None:
    """``defer`` from the control thread: the old rows (lists, directly or in a tuple) are
    emptied, and the log line called, on the take-up thread, after a running build; the
    caller returns at once. After shutdown it is done in the caller."""
    release = threading.Event()
    t = DesignTakeUp(lambda d: release.wait(10) and d, "unit")
    try:
        rows = [[float(i)] * 8 for i in range(2000)]
        table = [[1.0, 2.0]] * 3
        logged = []
        t.submit("a")                                       # the take-up thread is busy
        t.defer(lambda: logged.append(threading.current_thread().name), ("m", rows), table)
        assert rows and logged == []                        # nothing done in the caller
        release.set()
        assert _wait(lambda: logged == ["unit-takeup_0"])
        assert rows == [] and table == []
    finally:
        release.set()
        t.shutdown()
    late = [[0.0]]
    t.defer(lambda: logged.append(threading.current_thread().name), late)
    assert late == [] and logged[-1] == threading.current_thread().name


def test_a_build_quicker_than_the_submit_returns_does_not_hang_the_caller() -> None:
    """A design built (or refused) before ``submit`` has returned must not block it.

    Found in the dynamics node at 25 Hz (a 200-tick table builds in milliseconds): the
    executor hung for good in ``submit`` on a transient-local design. Many instant builds, each
    submitted from a caller thread that must come back within 20 s, reproduced it on the old
    done-callback chaining on the first submit here.
    """
    def build(design):
        if design % 3 == 0:
            raise ValueError(f"{design} refused")
        return design

    t = DesignTakeUp(build, "quick")
    results = []

    def caller():
        for i in range(300):
            t.submit(i, str(i))
            if i % 2:                # now and then a second one while the first may run
                t.submit(i + 10_000, str(i))
            while t.busy:
                threading.Event().wait(0)
            results.append(t.poll())

    worker = threading.Thread(target=caller, daemon=True)
    try:
        worker.start()
        worker.join(20)
        assert not worker.is_alive(), f"submit hung after {len(results)} designs"
        assert len(results) == 300 and all(r is not None for r in results)
        for r in results:    # each build is the latest submitted design's, or its refusal
            assert (r.built is None) == (r.error is not None)
            if r.error is not None:
                assert r.error.endswith("refused")
    finally:
        t.shutdown()


@pytest.fixture
def rclpy_context(leased_domain):
    import rclpy

    rclpy.init()
    try:
        yield
    finally:
        rclpy.try_shutdown()


@pytest.mark.parametrize("rate_hz", [100.0, 500.0, 1000.0])
def test_dynamics_node_keeps_ticking_while_the_design_builds(rclpy_context,
                                                              rate_hz: float) -> None:
    from rclpy.parameter import Parameter
    from std_msgs.msg import String

    from orthosis_ros.core import fourbar as fb
    from orthosis_ros.core.analysis import analyze_gait
    from orthosis_ros.core.body import load_body
    from orthosis_ros.core.device import dressed_body, load_device
    from orthosis_ros.core.gait import evaluate_gait, load_gait
    from orthosis_ros.core.kinematics import JOINTS
    from orthosis_ros.nodes.dynamics_node import DynamicsNode
    from orthosis_ros.ros.cdr import serialize_cdr
    from orthosis_ros.ros.msg_conv import reference_msg

    # the crouch gait by name (the probe below is the paper-contact core's, evaluate_gait)
    node = DynamicsNode(parameter_overrides=[
        Parameter("rate_hz", value=rate_hz),
        Parameter("gait_file", value=str(REPO / "config/gait_reduced.yaml"))])
    published = []
    node.pub_out.publish = published.append          # dynamics/output: CDR bytes per tick
    from orthosis_ros.nodes.dynamics_node import OUTPUT_LABELS
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray

    try:
        body = load_body(REPO / "config/body.yaml")
        device = load_device(REPO / "config/device.yaml")
        gait = load_gait(REPO / "config/gait_reduced.yaml")
        mapping = yaml.safe_load((REPO / "config/mechanism_paper.yaml").read_text())
        mapping["mounting_angle_deg"] = 37.0
        new = fb.from_mapping(mapping)
        old = fb.load_mechanism(REPO / "config/mechanism_paper.yaml")
        k_probe = int(0.4 * rate_hz)                   # right stance
        t_probe = k_probe / rate_hz
        g = evaluate_gait(gait, t_probe)
        ref = serialize_cdr(reference_msg(JOINTS, t_probe, g.q[0], g.qd[0], g.qdd[0]))

        def pinion(design):
            # the leg wears the start-up design's brace (the node's default); the design
            # changes the transmission
            a = analyze_gait(dressed_body(body, device, old), gait, design,
                             t=np.array([t_probe]))
            return [a.knees[s].mechanism.pinion_torque_nm[0] for s in ("right", "left")]

        def tick():
            node._on_reference(ref)
            out = deserialize_message(published[-1], Float64MultiArray).data
            i = OUTPUT_LABELS.index("pinion_right_nm")
            return np.array(out[i:i + 2])

        assert node.takeup.worker == "process"
        hold = threading.Event()
        finish = node.takeup._finish
        built_on = []

        def held(design, columns):   # after the worker process built the columns
            built_on.append(threading.current_thread())
            hold.wait(30)
            return finish(design, columns)

        node.takeup._finish = held
        results = []
        poll = node.takeup.poll

        def polled():
            r = poll()
            if r is not None:
                results.append(r)
            return r

        node.takeup.poll = polled
        old_rows = node.ctl._rows
        node._on_design_yaml(String(data=yaml.safe_dump(mapping)))
        # the build is held: the control path answers every tick with the old design
        during = [tick() for _ in range(50)]
        for got in during:
            assert_allclose(got, pinion(old), rtol=1e-9)
        assert node.takeup.busy
        hold.set()
        for _ in range(3000):
            got = tick()
            if not np.allclose(got, pinion(old), rtol=1e-9):
                break
            threading.Event().wait(0.002)
        assert_allclose(got, pinion(new), rtol=1e-9)  # swapped at a tick, whole
        # the old rows were freed on the take-up thread, not in the swap
        assert _wait(lambda: old_rows == []) and len(node.ctl._rows) == int(8 * rate_hz)
        assert built_on and built_on[0] is not threading.main_thread()
        # built in the worker process, not in this one
        assert results[0].build_thread == f"process {node.takeup.worker_info()['pid']}"
        assert node.takeup.worker_info()["pid"] != os.getpid()
        assert node.takeup.swapped == 1
        assert node.ctl.mechanism is not old and node.ctl.table.valid.all()
        # a design that does not assemble is refused on the worker; the new one stays
        mapping["mounting_angle_deg"] = 60.0
        node._on_design_yaml(String(data=yaml.safe_dump(mapping)))
        for _ in range(3000):
            if not node.takeup.busy:
                break
            threading.Event().wait(0.002)
        for _ in range(5):
            assert_allclose(tick(), pinion(new), rtol=1e-9)
        assert node.takeup.swapped == 1
        assert results[-1].error == "the four-bar does not assemble over the whole gait cycle"
    finally:
        node.destroy_node()


def test_process_worker_builds_the_latest_and_refuses_with_a_reason(tmp_path: Path) -> None:
    """As the thread case above, in a worker process: held by a file it waits on."""
    hold = tmp_path / "hold"
    hold.touch()
    t = DesignTakeUp(takeup_builds.held_upper, "unit", inputs=str(hold))
    try:
        assert t.worker == "process"
        t.submit("a")           # returns while the build is held in the worker
        t.submit("b")
        t.submit("c")           # supersedes b, which never builds
        assert t.poll() is None and t.busy
        hold.unlink()
        assert _wait(lambda: not t.busy)
        assert (tmp_path / "hold.log").read_text().split() == ["a", "c"]
        r = t.poll()
        upper, pid = r.built
        assert upper == "C" and t.poll() is None
        assert pid != os.getpid() and r.build_thread == f"process {pid}"
        assert t.worker_info()["pid"] == pid and t.worker_info()["ppid"] == os.getpid()
        t.submit("bad")
        assert _wait(lambda: not t.busy)
        r = t.poll()
        assert r.built is None and r.error == "does not assemble"
        assert t.swapped == 1
    finally:
        t.shutdown()
    assert _ended(pid)


def test_a_quick_process_build_does_not_hang_the_caller() -> None:
    """The done-callback deadlock (the thread case above) with builds in a worker process."""
    t = DesignTakeUp(takeup_builds.quick, "quick", inputs=None)
    results = []

    def caller():
        for i in range(60):
            t.submit(i, str(i))
            if i % 2:
                t.submit(i + 10_000, str(i))
            while t.busy:
                threading.Event().wait(0)
            results.append(t.poll())

    worker = threading.Thread(target=caller, daemon=True)
    try:
        worker.start()
        worker.join(60)
        assert not worker.is_alive(), f"submit hung after {len(results)} designs"
        assert len(results) == 60 and all(r is not None for r in results)
        for r in results:
            assert (r.built is None) == (r.error is not None)
            if r.error is not None:
                assert r.error.endswith("refused")
    finally:
        t.shutdown()


def test_a_closure_build_needs_the_thread_worker_and_a_bad_worker_is_named() -> None:
    with pytest.raises(ValueError, match="needs inputs="):
        DesignTakeUp(lambda d: d, "unit", worker="process")
    with pytest.raises(ValueError, match=r"module-level function"):
        DesignTakeUp(lambda inputs, d: d, "unit", inputs=None)
    with pytest.raises(ValueError, match=r"'fiber' .*ORTHOSIS_TAKEUP_WORKER.* process, thread"):
        DesignTakeUp(takeup_builds.quick, "unit", inputs=None, worker="fiber")


def test_the_worker_process_leaves_the_realtime_class() -> None:
    """A lifecycle node configures under bringup's SCHED_FIFO: its worker must not build at
    the control threads' real-time priority (read from outside, /proc and sched_getscheduler)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except PermissionError:
        pytest.skip("SCHED_FIFO not permitted here")
    try:
        t = DesignTakeUp(takeup_builds.quick, "rt", inputs=None)
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    try:
        pid = t.worker_info()["pid"]
        assert os.sched_getscheduler(pid) == os.SCHED_OTHER
        assert _nice_of(pid) >= _nice_of(os.getpid()) + takeup_worker.WORKER_NICE
    finally:
        t.shutdown()


def test_the_dynamics_nodes_worker_has_no_rclpy_and_ends_with_the_node(rclpy_context) -> None:
    from rclpy.parameter import Parameter

    from orthosis_ros.nodes.dynamics_node import DynamicsNode

    node = DynamicsNode(parameter_overrides=[Parameter("rate_hz", value=100.0)])
    try:
        info = node.takeup.worker_info()
        pid = info["pid"]
        assert pid in _children(os.getpid())
        # nothing of rclpy or of the node in the worker: its own report and its memory map
        assert not info["rclpy"] and info["nodes"] == []
        assert "rclpy" not in Path(f"/proc/{pid}/maps").read_text()
        assert b"multiprocessing" in Path(f"/proc/{pid}/cmdline").read_bytes()
    finally:
        node.destroy_node()
    assert _ended(pid)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_no_worker_is_left_after_the_node_process_ends(leased_domain, sig) -> None:
    """The dynamics node as its own process (``python -m``: a node module is its
    ``__main__``): its worker process maps no rclpy, and is gone once the node's process has
    ended, by SIGTERM (the node shuts its pool down) or SIGKILL (the worker sees
    its parent go)."""
    proc = subprocess.Popen([sys.executable, "-m", "orthosis_ros.nodes.dynamics_node",
                             "--ros-args", "-p", "rate_hz:=100.0"], cwd=REPO,
                            env=dict(os.environ, ORTHOSIS_EXECUTOR="single"),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)
    try:
        def worker():
            for c in _children(proc.pid):
                try:
                    if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes():
                        return c
                except FileNotFoundError:
                    pass
            return None

        assert _wait(lambda: worker() is not None, 60.0, 0.05), "no worker process started"
        child = worker()
        helpers = _children(proc.pid)  # the worker and multiprocessing's resource tracker
        # the node process runs a node module as __main__ (with rclpy); its worker, once it
        # has loaded its build and inputs (numpy mapped), has neither
        assert _wait(lambda: "numpy" in Path(f"/proc/{child}/maps").read_text(), 60.0, 0.05)
        time.sleep(0.5)
        assert "rclpy" in Path(f"/proc/{proc.pid}/maps").read_text()
        assert "rclpy" not in Path(f"/proc/{child}/maps").read_text()
        os.kill(proc.pid, sig)
        out, _ = proc.communicate(timeout=30)
        assert _wait(lambda: all(_ended(c) for c in helpers), 15.0), \
            f"left: {[(c, _proc_state(c)) for c in helpers]}"
        if sig == signal.SIGTERM:
            assert proc.returncode == 0, out.decode(errors="replace")[-2000:]
            assert b"Traceback" not in out, out.decode(errors="replace")[-2000:]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_takeup_cost_counts_ticks_with_and_without_takeup_work() -> None:
    """:class:`TakeUpCost` by hand: 1 ms period; take-up work in the node's process from
    t = 2.5 ms to the step ending at t = 3.1 ms; ticks start every 1 ms and last 0.2 ms, except
    one long tick outside the window and a late start inside it."""
    from orthosis_ros.ros.takeup import TakeUpCost

    ms = 1e-3
    c2 = TakeUpCost(1e-3)
    c2.tick(0.0, 0.2 * ms)              # without (the first: no gap)
    c2.tick(1.0 * ms, 2.3 * ms)         # without, 1.3 ms long: over one period
    c2._busy_from = 2.5 * ms            # what busy() stores (its perf_counter) at 2.5 ms
    c2.tick(2.4 * ms, 2.6 * ms)         # with: work running at its end
    c2.stepped(3.0 * ms, 3.1 * ms)      # the step: 100 us on the control thread
    c2.tick(3.8 * ms, 4.0 * ms)         # with: the step ended after the previous start
    c2.tick(4.9 * ms, 5.0 * ms)         # without: the step ended before 3.8 ms
    c2.tick(6.2 * ms, 6.4 * ms)         # without, a 1.3 ms gap
    s = c2.summary()
    assert (s["ticks_without"], s["ticks_with"]) == (4, 2)
    assert (s["over_period_without"], s["over_period_with"]) == (1, 0)
    # gaps: 1.0, 1.4 (with), 1.4 (with), 1.1, 1.3 ms: none over 2 periods (a period missed)
    assert (s["stalls_without"], s["stalls_with"]) == (0, 0)
    c2.tick(8.3 * ms, 8.4 * ms)         # without, 2.1 ms after the last start: a stall
    c2.stepped(8.5 * ms, 9.0 * ms, held_s=20e-6)   # a swap under the lock: 20 us held
    c2.tick(10.6 * ms, 10.7 * ms)       # with (the step ended after 8.3 ms), a stall
    s = c2.summary()
    assert (s["stalls_without"], s["stalls_with"]) == (1, 1)
    assert (s["ticks_without"], s["ticks_with"]) == (5, 3)
    assert s["steps"] == 2 and s["step_us_total"] == pytest.approx(120.0, abs=1e-6)
    assert s["step_us_max"] == pytest.approx(100.0, abs=1e-6)
    assert s["gap_us_max_with"] == pytest.approx(2300.0, abs=1e-6)
    assert s["tick_us_max_without"] == pytest.approx(1300.0, abs=1e-6)
    assert "2 steps" in c2.line() and "0 of 3 with take-up work" in c2.line()


def test_the_phase_estimate_controller_takes_up_a_design_off_the_control_thread(
        rclpy_context, monkeypatch) -> None:
    """With ``phase_source: estimate`` (the default bringup's, the wearer's EKF) the
    dynamics node's phase controller took the design up on the control thread:
    ``TimeScaledAssist.set_mechanism`` there ran the four-bar over its 4000-phase table
    (13-17 ms of CPU, more than a period at 100 Hz). Now its columns come from the worker
    process too: no four-bar analysis runs in the node's process at all during a take-up (any
    thread; ``fb.analyze`` patched here, not in the worker), and after the swap the node's
    commands equal a ``TimeScaledAssist`` built on the new design (its own ``set_mechanism``)
    at the same phase and cadence."""
    from rclpy.parameter import Parameter
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray, String

    from orthosis_ros.control.phase_assist import TimeScaledAssist
    from orthosis_ros.core import fourbar as fb
    from orthosis_ros.core.analysis import gait_samples
    from orthosis_ros.core.gait import load_gait
    from orthosis_ros.core.kinematics import JOINTS
    from orthosis_ros.nodes.dynamics_node import OUTPUT_LABELS, DynamicsNode
    from orthosis_ros.ros.cdr import serialize_cdr
    from orthosis_ros.ros.msg_conv import reference_msg

    rate_hz = 100.0
    # the crouch gait by name: its over-limit design below (half the gear ratio) is over the
    # driver's pinion cap on it (32 N m), not on the upright run gait (13.5 N m)
    crouch = REPO / "config/gait_reduced.yaml"
    node = DynamicsNode(parameter_overrides=[Parameter("rate_hz", value=rate_hz),
                                             Parameter("phase_source", value="estimate"),
                                             Parameter("gait_file", value=str(crouch))])
    published = []
    node.pub_out.publish = published.append
    try:
        assert node.phase_ctl is not None and node.takeup.worker == "process"
        gait = load_gait(crouch)
        mapping = yaml.safe_load((REPO / "config/mechanism_paper.yaml").read_text())
        mapping["mounting_angle_deg"] = 37.0
        new = fb.from_mapping(mapping)
        # the controller takes the design up in place (TimeScaledAssist.prepared_for in the
        # finish, apply_mechanism in the swap): the old design's commands come from a
        # controller of its own, built here as the node built its own
        ctl = node.phase_ctl
        old_mech = ctl.mechanism
        old_ctl = TimeScaledAssist(node.ctl.body, gait, old_mech, node._config(node.p))
        reference = TimeScaledAssist(node.ctl.body, gait, new, node._config(node.p))
        i = OUTPUT_LABELS.index("pinion_right_nm")
        probes = [int(f * rate_hz * 8.0) for f in (0.1, 0.4, 0.55, 0.9)]

        def tick(k):
            t = k / rate_hz
            g = gait_samples(node.ctl.body, gait, t, close=False)  # either contact model
            node._on_reference(serialize_cdr(reference_msg(JOINTS, t, g.q[0], g.qd[0],
                                                           g.qdd[0])))
            return np.array(deserialize_message(published[-1], Float64MultiArray).data[i:i + 2])

        def expected(ctl, k):
            phase = (k / rate_hz) / 8.0
            return np.array(ctl.tick(phase, node.est_rate_hz)[8:10])

        for k in probes:     # before: the start-up design
            assert_allclose(tick(k), expected(old_ctl, k), rtol=1e-12)
        calls = []
        real = fb.analyze
        monkeypatch.setattr(fb, "analyze", lambda *a, **kw: (
            calls.append(threading.current_thread().name), real(*a, **kw))[1])
        node._on_design_yaml(String(data=yaml.safe_dump(mapping)))
        k = 0
        while node.phase_ctl.mechanism is old_mech and k < 5000:
            tick(k % int(8 * rate_hz))
            k += 1
            threading.Event().wait(0.002)
        assert node.phase_ctl.mechanism is not old_mech, "not taken up"
        assert node.phase_ctl is ctl
        assert node.phase_ctl.mechanism.mounting_angle_rad == new.mounting_angle_rad
        assert calls == [], f"four-bar analysis in the node's process: {calls}"
        monkeypatch.setattr(fb, "analyze", real)
        for k in probes:     # after: the new design, as its own set_mechanism gives it
            assert_allclose(tick(k), expected(reference, k), rtol=1e-12)
        assert not np.allclose(expected(reference, probes[1]), expected(old_ctl, probes[1]))
        assert node.takeup.cost.steps == 1 and node.takeup.cost.ticks[1] >= 1
        # a design that does not assemble is refused (on the phase table too); no change
        mapping["mounting_angle_deg"] = 60.0
        swapped = node.phase_ctl.mechanism
        node._on_design_yaml(String(data=yaml.safe_dump(mapping)))
        assert _wait(lambda: not node.takeup.busy)
        tick(0)
        assert node.phase_ctl.mechanism is swapped and node.takeup.swapped == 1
        # a design the motor cannot drive (half the gear ratio: twice the pinion torque) is
        # refused on the phase path too, with the rule's reason; no change
        over = dict(mapping, mounting_angle_deg=37.0, gear_ratio=1.5)
        node._on_design_yaml(String(data=yaml.safe_dump(over)))
        assert _wait(lambda: not node.takeup.busy)
        refused = node.takeup.poll()
        assert refused is not None and refused.built is None
        assert refused.error.startswith("pinion torque ") and "19.00 N m" in refused.error
        for k in probes:
            assert_allclose(tick(k), expected(reference, k), rtol=1e-12)
        assert node.phase_ctl.mechanism is swapped and node.takeup.swapped == 1
    finally:
        node.destroy_node()


#: the rates each mode runs at, as the README's mode guide gives them ("Which mode when"): the
#: control loop to 2 kHz; the node graph (multi, single) holds 100 Hz, multi 500 Hz on the
#: edge of this 2-core machine, not 1 kHz (its reference runs trip with no design published);
#: single warns above about 350 Hz. test_takeup_live.py runs the real-time cases of this list
#: that the machine holds; here every rate's tables are built and swapped as the nodes do.
SUPPORTED_RATES_HZ = {"loop": (100.0, 500.0, 1000.0, 2000.0), "multi": (100.0, 500.0),
                      "single": (100.0,)}


@pytest.mark.parametrize("rate_hz", sorted({r for rs in SUPPORTED_RATES_HZ.values()
                                            for r in rs}))
def test_the_published_designs_are_accepted_at_every_supported_rate(rate_hz: float) -> None:
    """The live test's designs through the nodes' own take-up (the worker's
    ``build_pinion_columns`` on the rate's table, the controller's ``prepared_for``, the
    driver's ``with_pinion_columns``, the swap) at each rate a mode runs at, 2 kHz included:
    each good design is taken up and the controller's pinion torques then equal the core's
    ``analyze_gait`` of it at the ticks' phases (1e-9, on the worn body, as test_takeup_live
    checks a bag); the one that does not assemble is refused by name and changes nothing."""
    import live_takeup as lt

    from orthosis_ros.control.assist import AssistController
    from orthosis_ros.core import fourbar as fb
    from orthosis_ros.core.body import load_body
    from orthosis_ros.core.device import load_device
    from orthosis_ros.core.gait import load_gait
    from orthosis_ros.ros.takeup import (NOT_ASSEMBLED, build_pinion_columns, knee_inputs,
                                         with_pinion_columns)

    gait = load_gait(REPO / "config/gait_reduced.yaml")
    start = fb.load_mechanism(REPO / "config/mechanism_paper.yaml")
    ctl = AssistController(load_body(REPO / "config/body.yaml"), gait, start, rate_hz,
                           device=load_device(REPO / "config/device.yaml"))
    drive_table = ctl.table
    n = ctl.table.q.shape[0]
    assert n == int(round(8.0 * rate_hz))
    ks = np.unique(np.linspace(0, n - 1, 40).astype(int))
    t = ks / rate_hz
    t_up = DesignTakeUp(build_pinion_columns, f"rate{rate_hz:g}", inputs=knee_inputs(ctl.table),
                        finish=lambda d, c: (ctl.prepared_for(d, *c),
                                             with_pinion_columns(drive_table, c)),
                        period_s=1.0 / rate_hz)
    def swap(result):       # at a tick boundary, as the nodes' swap
        if result.error is None:
            t_up.defer(None, ctl.apply_mechanism(result.built[0]))

    try:
        _, published = lt.design_mappings()
        for label, mapping, assembles in published:
            before = [ctl.tick(x)[8:10] for x in t]
            t_up.submit(fb.from_mapping(mapping), label)
            assert _wait(lambda: not t_up.busy, 120.0)
            done = t_up.step(swap)
            assert done is not None, label
            if not assembles:
                assert done.error == NOT_ASSEMBLED and done.built is None, label
                assert [ctl.tick(x)[8:10] for x in t] == before, label
                continue
            assert done.error is None, (label, done.error)
            assert done.build_thread.startswith("process"), done.build_thread
            got = np.array([ctl.tick(x)[8:10] for x in t])
            assert_allclose(got, lt.pinion_at(mapping, t), rtol=1e-9, atol=1e-12)
            table = done.built[1]   # the driver's table: the same transmission
            assert table.valid.all() and table.q.shape[0] == n
            assert_allclose(table.dknee_dpinion, ctl.table.dknee_dpinion, rtol=0, atol=0)
        assert t_up.swapped == 3 and t_up.cost.steps == 4
    finally:
        t_up.shutdown()
