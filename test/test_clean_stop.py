"""Stopping a node process never raises inside a callback (issue 15, the heap corruption at
the end of a bringup run).

rclpy's SIGINT handler raised KeyboardInterrupt wherever the main thread was, which in a
node process is mostly a callback called by the EventsExecutor's C++ loop: every bringup run
ended with ``[FATAL] ... Exception in 'subscriptions' callback`` (or ``'timers'``) from the
node processes it stopped, the exception unwinding through C++ frames with DDS threads still
queueing events. Now SIGINT/SIGTERM set a flag the loop checks between spins
(:func:`orthosis_ros.ros.spin.install_stop_handlers`), and the executor is shut down before the
node is destroyed.
"""

import os
import signal
import subprocess
import sys
import time

import pytest

from orthosis_ros.ros import run_session
from test_loopback_transport import sockets_of

BAD = ("Exception in", "Traceback", "KeyboardInterrupt", "malloc", "Segmentation", "corrupt")


def test_bringup_multi_at_500_hz_stops_its_nodes_cleanly(leased_domain):
    res = subprocess.run([sys.executable, "-m", "orthosis_ros.commands.cli", "bringup",
                          "--mode", "multi", "--rate-hz", "500", "--cycle-time-s", "2",
                          # the clock: the simulated wearer's ~4 ms step cannot run at 500 Hz
                          "--cycles", "1", "--paper-clock"], capture_output=True, text=True,
                         timeout=180)
    out = res.stdout + res.stderr
    assert "phase ticks" in res.stdout, out
    for word in BAD:
        assert word not in out, out


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_busy_node_stops_on_a_signal_at_any_moment(leased_domain, sig):
    """The gait-phase node at 1 kHz (its timer runs most of the time on a loaded machine),
    signalled while it publishes, five times: exit 0, nothing raised."""
    for k in range(5):
        p = subprocess.Popen([sys.executable, "-m", "orthosis_ros.nodes.gait_phase",
                              "--ros-args", "-p", "rate_hz:=1000.0"], stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True, start_new_session=True)
        end = time.monotonic() + 60.0
        while not sockets_of(p.pid) and time.monotonic() < end:  # its participant is up
            time.sleep(0.05)
        time.sleep(1.5 + 0.137 * k)  # its node built, the timer running
        os.kill(p.pid, sig)
        out, _ = p.communicate(timeout=30)
        assert p.returncode == 0, out
        for word in BAD:
            assert word not in out, out


class _Recorded:
    def __init__(self, log, name):
        self.log, self.name = log, name

    def shutdown(self):
        self.log.append(("shutdown", self.name))

    def destroy_node(self):
        self.log.append(("destroy", self.name))


def test_bringup_shuts_the_executor_down_before_destroying_nodes():
    log = []
    run_session.tear_down(_Recorded(log, "executor"), [_Recorded(log, "a"), _Recorded(log, "b")])
    assert log == [("shutdown", "executor"), ("destroy", "a"), ("destroy", "b")]
