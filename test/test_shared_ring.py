"""The loop's shared-memory observation ring and its observer process (issue 13, item 2).

References: the in-process :class:`ObservationRing` (the same put/take sequence gives the same
rows and counters), exact integers (a stamp in ns that a double would round), and a reader in
a foreign process taking rows while this process writes as fast as it can (every row it gets is
whole: all of its columns from one put). The observer process is checked from outside: SIGKILL
of the loop's process ends it and removes the ring; one process writes ``safety/state``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from orthosis_ros.control.loop import ObservationRing  # noqa: E402
from orthosis_ros.control.shared_ring import SharedObservationRing  # noqa: E402
from test_control_loop import env  # noqa: E402,F401  (the fixture: PYTHONPATH, leased domain)


def test_same_rows_and_counters_as_the_in_process_ring(tmp_path):
    """put/take in the same order as test_control_loop's ring test: identical rows, and the
    same overwritten and decimated counts, as the in-process ring of one row less (a slot is
    the writer's: it may be writing the next row there)."""
    shared = SharedObservationRing(str(tmp_path / "ring"), 8, 3, int_cols=(0,), create=True,
                                   decimate_above=4)
    local = ObservationRing(7, decimate_above=4)
    reader = SharedObservationRing(str(tmp_path / "ring"), int_cols=(0,), decimate_above=4)
    for batch in (range(3), range(3, 10), range(10, 21)):
        for k in batch:
            row = (k, 0.5 * k, -k)
            shared.put(row)
            local.put(row)
        got, want = reader.take(), local.take()
        assert [tuple(r) for r in got] == [tuple(r) for r in want]
    # by hand: 21 written, 10 taken, 7 kept (4 lost), 7 behind > 4: every other one
    assert [r[0] for r in want] == [14, 16, 18, 20]
    assert (reader.overwritten, reader.decimated) == (local.overwritten, local.decimated) \
        == (4, 3 + 3)
    assert shared.head == reader.head == 21 and reader.tail == 21 and reader.take() == []
    shared.unlink()
    assert not (tmp_path / "ring").exists()


def test_integer_columns_are_exact(tmp_path):
    stamp = 1_797_422_168_048_147_161  # ns: a double rounds it to a multiple of 256
    assert int(float(stamp)) != stamp
    ring = SharedObservationRing(str(tmp_path / "ring"), 4, 3, int_cols=(0, 2), create=True)
    ring.put((7, 0.25, stamp))
    (row,) = SharedObservationRing(str(tmp_path / "ring"), int_cols=(0, 2)).take()
    assert row == [7, 0.25, stamp] and isinstance(row[2], int)


def test_a_file_of_another_layout_is_refused(tmp_path):
    bad = tmp_path / "ring"
    bad.write_bytes(b"\0" * 4096)
    with pytest.raises(ValueError, match="not an observation ring"):
        SharedObservationRing(str(bad))
    SharedObservationRing(str(tmp_path / "r2"), 4, 3, create=True)
    with pytest.raises(FileExistsError):  # the writer never takes over another's file
        SharedObservationRing(str(tmp_path / "r2"), 4, 3, create=True)


READER = textwrap.dedent("""
    import json, sys, time
    sys.path.insert(0, {repo!r})
    from orthosis_ros.control.shared_ring import SharedObservationRing
    ring = SharedObservationRing({path!r}, int_cols=(0, 5))
    got, torn, last, backwards = 0, 0, -1, 0
    while True:
        rows = ring.take()
        for r in rows:
            k = r[0]
            if any(x != float(k) for x in r[1:5]) or r[5] != 3 * k:
                torn += 1
            if k <= last:
                backwards += 1
            last = k
        got += len(rows)
        if ring.closed and ring.tail >= ring.head:
            break
        time.sleep(0.0005)
    print(json.dumps({{"got": got, "torn": torn, "backwards": backwards,
                      "over": ring.overwritten, "decim": ring.decimated}}))
""")


def test_a_reader_in_another_process_never_gets_a_torn_row(tmp_path):
    """This process writes 200000 rows into a 64-row ring as fast as it can (the reader laps
    and decimates); each row has k in every float column and 3k in an int column. Every row the
    foreign reader takes is whole and in order, and every row is accounted for."""
    path = str(tmp_path / "ring")
    ring = SharedObservationRing(path, 64, 6, int_cols=(0, 5), create=True)
    proc = subprocess.Popen([sys.executable, "-c", READER.format(repo=str(REPO_ROOT),
                                                                path=path)],
                            stdout=subprocess.PIPE, text=True)
    n = 200_000
    for k in range(n):
        ring.put((k, k, k, k, k, 3 * k))
    ring.close()
    out, _ = proc.communicate(timeout=120)
    r = json.loads(out)
    assert r["torn"] == 0 and r["backwards"] == 0, r
    assert r["got"] + r["over"] + r["decim"] == n, r
    assert r["got"] > 0


# --- the observer process, from outside -------------------------------------------------------

def _children(pid: int) -> list[int]:
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{task}/children") as f:
                out += [int(x) for x in f.read().split()]
        except FileNotFoundError:
            pass
    return out


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode()
    except FileNotFoundError:
        return ""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[1][0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.flaky(reruns=2)
def test_observer_is_the_one_writer_of_safety_state_and_ends_with_a_killed_loop(tmp_path, env):
    """The loop process (observer: process, the default) at 100 Hz: ``safety/state`` and the
    per-tick topics have one writer, the observer node, and its heartbeats arrive; SIGKILL of
    the loop's process (no clean-up runs there) ends the observer within 5 s, and the ring's
    directory is gone."""
    rclpy = pytest.importorskip("rclpy")
    import test_control_loop as tcl
    proc = tcl._loop_process(tmp_path, env, autostart="true")
    probe = tcl._Probe(rclpy)
    try:
        assert probe.call("gait/start").success
        assert probe.spin(lambda: len(probe.beats) >= 50, 30.0), proc.stderr
        node = probe.node
        for topic in ("/safety/state", "/joint_states", "/knee/command", "/gait/reference"):
            writers = [f"{i.node_namespace.rstrip('/')}/{i.node_name}"
                       for i in node.get_publishers_info_by_topic(topic)]
            assert writers == ["/control_loop_observer"], (topic, writers)
        seqs = [b[0] for b in probe.beats]
        assert all(b > a for a, b in zip(seqs, seqs[1:]))  # one writer: rising sequence
        kids = [p for p in _children(proc.pid) if "loop_observer" in _cmdline(p)]
        assert len(kids) == 1, [_cmdline(p) for p in _children(proc.pid)]
        observer = kids[0]
        ring_dir = next(a for a in _cmdline(observer).split() if a.endswith("observer.npz"))
        ring_dir = os.path.dirname(ring_dir)
        assert os.path.isdir(ring_dir)
        stats = json.loads(probe.call("/control_loop/loop_stats").message)
        assert stats["observer"] == "running"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        end = time.monotonic() + 5.0
        while _alive(observer) and time.monotonic() < end:
            time.sleep(0.05)
        assert not _alive(observer), "the observer outlived the killed loop process"
        assert not os.path.exists(ring_dir), f"{ring_dir} left behind"
    finally:
        tcl._stop(proc)
        probe.close()
