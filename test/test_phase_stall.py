"""A stalled driver process is no gait anomaly; a sample back in time on the IMU topic is one,
and so is an IMU that stops.

``orthosis bringup --mode multi`` on its defaults (the simulated wearer, the EKF with the
walk's known start, the monitor's ``min_phase_confidence`` 0.5) at 100 Hz, with outside
injectors only: this test's process SIGSTOPs the simulated driver's process for 60 ms twelve
times (a stall as a loaded machine gives one, well under the 150 ms stale limit), and at the
end publishes one foreign ``thigh/imu`` sample stamped 50 ms before the newest one it heard.

Before the fix of ``SimDriver._step_wearer`` a driver stall sent IMU samples stamped back in
time: after SIGCONT rclpy runs the driver's ready timer before its ready subscriptions, so the
timer stepped the wearer on the driver's clock and the references queued meanwhile stepped it
again at their older stamps. The estimator takes a stamp that does not advance as a sensor
fault (confidence 0 for its ``fault_recovery_s``): 4 of 11 such stalls were a
``phase_unconfident`` stop in a run like this one. The foreign sample is that fault for real
(a second writer whose clock is behind) and must still stop assist.

The gait-phase node alone, fed by a foreign IMU writer that then stops: the estimate is carried
forward for ``ESTIMATE_MAX_AGE_S`` and then published with confidence 0 (before, the last
sample's confidence was published for as long as the node ran, with the phase frozen 0.2 s
after the last sample: assist at a phase that no longer moved).
"""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from orthosis_ros.control.phase import ThighReference  # noqa: E402
from orthosis_ros.core.body import load_body  # noqa: E402
from orthosis_ros.core.gait import load_gait  # noqa: E402
from orthosis_ros.core.time_scaling import phase_table  # noqa: E402
from orthosis_ros.nodes.gait_phase import ESTIMATE_MAX_AGE_S  # noqa: E402
from orthosis_ros.ros.paths import RUN_GAIT_FILE  # noqa: E402
from orthosis_ros.ros.heartbeat import state_text  # noqa: E402
from orthosis_ros.ros.run_session import stop_process_groups  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
STOP_S = 0.06  # each stall of the driver's process
STALLS = 12
CONFIDENT = 0.5  # bringup's --min-phase-confidence


def _child(ppid: int, module: str) -> int | None:
    """The pid of ``ppid``'s child process running ``python -m module``, if any."""
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                parent = int(f.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{d}/cmdline", "rb") as f:
                cmd = f.read().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        if parent == ppid and module.encode() in cmd:
            return int(d)
    return None


class Listener:
    """This process's rclpy node: what the IMU, the estimate and the monitor say, with the
    receive time; and the foreign IMU writer."""

    def __init__(self) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("stall_probe", context=self.context)
        self.imu: list[tuple[float, Imu]] = []
        self.est: list[tuple[float, ...]] = []  # (receive time, tick time, phase, confidence)
        self.states: list[tuple[float, str]] = []
        n = self.node
        n.create_subscription(Imu, "thigh/imu", lambda m: self.imu.append((time.monotonic(), m)),
                              1000)
        n.create_subscription(Float64MultiArray, "gait/estimate", lambda m: self.est.append(
            (time.monotonic(), float(m.data[0]), float(m.data[1]), float(m.data[3]))), 1000)
        n.create_subscription(DiagnosticStatus, "safety/state", lambda m: self.states.append(
            (time.monotonic(), state_text(m))), 1000)
        self.foreign = n.create_publisher(Imu, "thigh/imu", 10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(n)
        self.stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while not self.stop:
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.stop = True
        self.thread.join(timeout=5)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def _stamp_s(m: Imu) -> float:
    return m.header.stamp.sec + m.header.stamp.nanosec * 1e-9


@pytest.fixture
def env(leased_domain):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


# a real-time run on a shared 2-core machine: a stall of over 0.15 s from the load itself is
# a stop of its own; rerun, as the other real-time runs are, rather than loosen the judging
@pytest.mark.flaky(reruns=2)
def test_driver_stalls_do_not_lower_confidence_a_sample_back_in_time_does(env):
    listener = Listener()
    bringup = subprocess.Popen(
        [sys.executable, "-m", "orthosis_ros.commands.cli", "bringup", "--mode", "multi",
         "--cycles", "3"], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True, cwd=str(REPO))
    out: list[str] = []
    reader = threading.Thread(target=lambda: out.extend(bringup.stdout), daemon=True)
    reader.start()
    stalls, foreign_at = [], None
    try:
        deadline = time.monotonic() + 120.0
        while not listener.est and time.monotonic() < deadline and bringup.poll() is None:
            time.sleep(0.05)  # the gait has started
        assert listener.est, "no gait/estimate: " + "".join(out)
        driver = _child(bringup.pid, "orthosis_ros.nodes.sim_driver")
        assert driver is not None, "no sim_driver process under bringup"
        time.sleep(1.0)
        for _ in range(STALLS):
            stalls.append(time.monotonic())
            os.kill(driver, signal.SIGSTOP)
            time.sleep(STOP_S)
            os.kill(driver, signal.SIGCONT)
            time.sleep(1.4)
        time.sleep(0.6)  # the last stall's 0.5 s of fault recovery, had it been a fault
        # a foreign writer whose clock is 50 ms behind: the same thigh, at an older stamp
        last = listener.imu[-1][1]
        t = _stamp_s(last) - 0.05
        fake = Imu()
        fake.header.frame_id = last.header.frame_id
        fake.header.stamp.sec, fake.header.stamp.nanosec = int(t), int((t % 1.0) * 1e9)
        fake.orientation, fake.angular_velocity = last.orientation, last.angular_velocity
        foreign_at = time.monotonic()
        listener.foreign.publish(fake)
        bringup.wait(timeout=120)
    finally:
        if bringup.poll() is None:
            stop_process_groups([bringup])
        reader.join(timeout=10)
        listener.close()
    text = "".join(out)
    assert bringup.returncode == 0, text
    assert len(stalls) == STALLS
    # the stalls were real: this process heard none of the driver's samples for over 50 ms
    # at each of them (their stamps show no gap when the queued references came first)
    ours = [(r, m) for r, m in listener.imu if m.header.frame_id == "right_thigh"]
    rx = np.array([r for r, _ in ours])
    stamps = np.array([_stamp_s(m) for _, m in ours])
    gaps = np.diff(rx)
    seen = [bool(np.any(gaps[(rx[1:] > s) & (rx[1:] < s + 0.5)] > 0.05)) for s in stalls]
    assert sum(seen) >= STALLS - 1, f"stalls seen in the IMU's arrival: {seen}"
    # through the stalls the estimate stays confident and the monitor OK
    est = np.array(listener.est)
    before = est[(est[:, 0] > stalls[0] - 0.5) & (est[:, 0] < foreign_at)]
    low = before[:, 3] < CONFIDENT
    assert not low.any(), (f"confidence below {CONFIDENT} during the driver's stalls, "
                           f"{int(np.sum(np.diff(low.astype(int)) == 1) + low[0])} times")
    states = [(r, s) for r, s in listener.states if stalls[0] - 0.5 < r < foreign_at]
    assert all(s.startswith("OK") for _, s in states), {s for _, s in states}
    # the driver's samples (before the foreign one): each stamp after the one before
    own = stamps[rx < foreign_at]
    assert np.all(np.diff(own) > 0), f"IMU stamps back in time: {np.diff(own).min():.4f} s"
    # the real anomaly: the foreign sample back in time stops assist, and only that
    after = est[est[:, 0] > foreign_at]
    assert after[:, 3].size and after[after[:, 0] < foreign_at + 0.3, 3].min() < CONFIDENT, \
        "a sample back in time did not lower the confidence"
    stops = {s for r, s in listener.states if r > foreign_at and not s.startswith("OK")}
    assert stops == {"STOP_ASSIST:phase_unconfident"}, stops


def _imu(t_s: float, angle_rad: float, rate_rad_s: float) -> Imu:
    """A thigh sample as the driver sends one: flexion a rotation about -y."""
    m = Imu()
    m.header.frame_id = "right_thigh"
    m.header.stamp.sec, m.header.stamp.nanosec = int(t_s), int((t_s % 1.0) * 1e9)
    m.orientation.y, m.orientation.w = np.sin(-0.5 * angle_rad), np.cos(-0.5 * angle_rad)
    m.angular_velocity.y = -rate_rad_s
    return m


# this process publishes at 100 Hz, not in real time: a gap of its own over 0.15 s under load is
# a sensor fault of the estimate (confidence 0 for 0.5 s); rerun rather than loosen the judging
@pytest.mark.flaky(reruns=2)
def test_an_imu_that_stops_is_not_confident_after_the_estimates_age_limit(env):
    gait = load_gait(REPO / "config" / RUN_GAIT_FILE, cycle_time_s=8.0)  # the node's default
    ref = ThighReference.from_table(phase_table(load_body(REPO / "config" / "body.yaml"), gait),
                                    gait)
    listener = Listener()
    node = subprocess.Popen(
        [sys.executable, "-m", "orthosis_ros.nodes.gait_phase", "--ros-args", "--params-file",
         str(REPO / "config" / "controller.yaml"), "-p", "estimator:=ekf", "-p",
         "known_start:=true"], env=env, start_new_session=True, cwd=str(REPO))
    try:
        deadline = time.monotonic() + 60.0
        while (not listener.est or listener.foreign.get_subscription_count() < 1) \
                and time.monotonic() < deadline:
            time.sleep(0.05)
        assert listener.est and listener.foreign.get_subscription_count() >= 1
        # the wearer walks the reference from its phase 0 (the known start) at the nominal
        # cadence, stamped on the clock, for 3 s, and then the IMU stops
        t0 = time.time()
        t = t0
        while t - t0 < 3.0:
            p = (t - t0) * ref.nominal_rate_hz
            listener.foreign.publish(_imu(t, ref.angle_at(p), ref.slope_at(p)
                                          * ref.nominal_rate_hz))
            last = t
            time.sleep(0.01)
            t = time.time()
        time.sleep(1.0)
        assert node.poll() is None
    finally:
        stop_process_groups([node])
        listener.close()
    est = np.array(listener.est)[:, 1:]  # tick time, phase, confidence
    fed = est[(est[:, 0] > t0 + 0.5) & (est[:, 0] <= last + 0.15)]
    assert fed.size and fed[:, 2].min() > 0.9, "not confident while fed"
    assert np.ptp(fed[:, 1]) > 0.2  # the phase moved (0.31 cycles in 2.5 s)
    gone = est[est[:, 0] > last + ESTIMATE_MAX_AGE_S + 0.02]
    assert gone.shape[0] >= 50, "too few ticks after the IMU stopped"
    assert gone[:, 2].max() == 0.0, "still confident after the IMU stopped"
    assert np.ptp(gone[:, 1]) < 1e-9, "the phase moved on without samples"
