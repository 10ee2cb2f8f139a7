"""``orthosis_ros.ros.cdr.cdr_length``: the CDR length of a serialized message read from its
bytes, without deserializing it (the recorder's cut of undeclared trailing bytes).

Reference: rclpy itself. For each message, rclpy's ``serialize_message`` gives the bytes
(possibly with trailing bytes past the message, the rmw_fastrtps_cpp trap); the length read from
them must equal :func:`cdr_size` of the message object, and rclpy's ``deserialize_message`` of
exactly that many bytes must give the message back, field for field. One byte fewer does not
hold the message: ValueError. Big-endian CDR (which rclpy never writes here) against a hand
count of the bytes.
"""

from __future__ import annotations

import struct

import pytest

pytest.importorskip("rclpy")

from builtin_interfaces.msg import Duration, Time  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from geometry_msgs.msg import Point, PointStamped  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402
from std_msgs.msg import (Bool, Float64, Float64MultiArray, Header, MultiArrayDimension,  # noqa: E402
                          MultiArrayLayout, String)
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from orthosis_ros.nodes.recorder import exact_cdr  # noqa: E402
from orthosis_ros.ros.cdr import cdr_length, cdr_size  # noqa: E402


def _messages():
    stamp = Time(sec=1_797_411_539, nanosec=166_130_755)
    yield Float64(data=-0.0312)
    yield Bool(data=False)  # one byte, and it is zero: the recorder's trailing-zero case
    for text in ("", "a", "abc", "abcd", "knee é ünïcode"):  # every length mod 4, UTF-8
        yield String(data=text)
    yield PointStamped(header=Header(stamp=stamp, frame_id="world"), point=Point(x=0.12))
    yield JointState(header=Header(stamp=stamp, frame_id="run-0123456789abcdef"),
                     name=["right_knee", "left_knee"], position=[0.3, -0.1],
                     velocity=[1.0, 2.0], effort=[0.0, 0.0])
    yield JointState()  # every sequence empty
    yield JointState(name=["m"], position=[], velocity=[1.5], effort=[])
    yield Float64MultiArray(layout=MultiArrayLayout(dim=[MultiArrayDimension(
        label="values", size=13, stride=13)], data_offset=0), data=[float(i) for i in range(13)])
    yield JointTrajectory(header=Header(stamp=stamp, frame_id="tok"),
                          joint_names=["right_knee", "left_knee", "hip"],
                          points=[JointTrajectoryPoint(positions=[0.1, 0.2, 0.3],
                                                       velocities=[0.0] * 3,
                                                       accelerations=[], effort=[],
                                                       time_from_start=Duration(sec=2,
                                                                                nanosec=5))
                                  for _ in range(2)])
    yield DiagnosticStatus(level=b"\x01", name="orthosis/sim_driver", message="ASSIST",
                           hardware_id="orthosis",
                           values=[KeyValue(key="latched", value=""),
                                   KeyValue(key="max_input_age_s",
                                            value="command=0.0123,heartbeat=0.004;limit=0.03")])
    yield DiagnosticArray(header=Header(stamp=stamp), status=[
        DiagnosticStatus(name="a", values=[KeyValue(key="k", value="v" * n)]) for n in range(5)])
    yield Imu(header=Header(stamp=stamp, frame_id="right_thigh"),  # fixed arrays: float64[9]
              orientation_covariance=[0.0] * 4 + [1e-4] + [0.0] * 4)


@pytest.mark.parametrize("msg", list(_messages()), ids=lambda m: type(m).__name__)
def test_the_length_read_from_the_bytes_is_the_messages(msg) -> None:
    data = serialize_message(msg)
    n = cdr_length(data, type(msg))
    assert n == cdr_size(msg)
    assert n <= len(data)
    assert deserialize_message(data[:n], type(msg)) == msg
    # with undeclared trailing zeros (as a multi-mode /diagnostics came), and cut by one byte
    assert cdr_length(data[:n] + b"\0\0\0", type(msg)) == n
    assert exact_cdr(data[:n] + b"\0\0\0", type(msg)) == data[:n]
    assert exact_cdr(data[:n] + b"\0\x01\0", type(msg)) == data[:n] + b"\0\x01\0"
    with pytest.raises(ValueError):
        cdr_length(data[:n - 1], type(msg))


def test_big_endian_cdr_against_a_hand_count() -> None:
    # std_msgs/String "ab", big endian: header 00 00 00 00, uint32 3 (with the NUL), 'ab\0'
    data = b"\0\0\0\0" + struct.pack(">I", 3) + b"ab\0" + b"\0"
    assert cdr_length(data, String) == 4 + 4 + 3
    # std_msgs/Float64MultiArray with no dims, offset 0, two doubles: the three uint32 end at
    # 12, the doubles align to 16 (4 padding bytes), 16 bytes of them: 4 + 12 + 4 + 16
    data = b"\0\0\0\0" + struct.pack(">III", 0, 0, 2) + bytes(4) + struct.pack(">2d", 1.0, 2.0)
    assert cdr_length(data, Float64MultiArray) == 4 + 12 + 4 + 16


def test_what_is_not_plain_cdr_is_refused() -> None:
    with pytest.raises(ValueError, match="not plain CDR"):
        cdr_length(b"\0\x07\0\0\0\0\0\0", Float64)  # PL_CDR (parameter list), not plain
    with pytest.raises(ValueError):
        cdr_length(b"\0\x01", Float64)
