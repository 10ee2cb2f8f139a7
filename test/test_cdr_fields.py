"""orthosis_ros.ros.cdr_fields reads stamps, times, names and arrays from CDR bytes.

References: the messages themselves, serialized by rclpy (rmw_fastrtps_cpp, little endian) and
by the independent ``rosbags`` serializer in both byte orders. Field lengths are varied so every
alignment case occurs: odd and even string lengths (UTF-8 included), empty arrays before and
after double arrays, no frame_id.
"""

import itertools

import numpy as np
import pytest

pytest.importorskip('rclpy')
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from rosbags.typesys import get_typestore, Stores  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from orthosis_ros.ros.cdr import serialize_cdr  # noqa: E402
from orthosis_ros.ros.cdr_fields import (Float64ArrayWriter, JointStateWriter, joint_state_fields,
                                         reference_fields)
from orthosis_ros.ros.msg_conv import float_array  # noqa: E402

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
RNG = np.random.default_rng(7)
FRAMES = ['', 'w', 'base', 'pelvis_é']  # 0, 1, 4 and 9 bytes: every remainder mod 4 but 2
NAMES = [[], ['right_knee'], ['a', 'bb', 'ccc'], ['hip_é', 'knee', 'ankle', 'mtp', 'toe5']]


def _trajectories():
    for frame, names, n_fields, sec in itertools.product(FRAMES, NAMES, range(5), (0, 7)):
        n = len(names) or 1
        m = JointTrajectory()
        m.header.stamp.sec, m.header.stamp.nanosec = 1_700_000_000 + sec, 123_456_789 + sec
        m.header.frame_id = frame
        m.joint_names = names
        p = JointTrajectoryPoint()
        # the first n_fields of positions/velocities/accelerations/effort filled, the rest empty
        for field in ('positions', 'velocities', 'accelerations', 'effort')[:n_fields]:
            setattr(p, field, RNG.normal(size=n).tolist())
        p.time_from_start.sec, p.time_from_start.nanosec = sec, 40_000_000 * (sec + 1)
        m.points = [p, JointTrajectoryPoint()]  # a second point is ignored
        yield m


def _joint_states():
    for frame, names, empty in itertools.product(FRAMES, NAMES, range(8)):
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = 1_700_000_123, 999_999_999
        m.header.frame_id = frame
        m.name = names
        for bit, field in enumerate(('position', 'velocity', 'effort')):
            if not empty & (1 << bit):
                setattr(m, field, RNG.normal(size=len(names)).tolist())
        yield m


def _rosbags_bytes(msg, typename, little_endian):
    # exact bytes: rclpy's may carry trailing padding the strict rosbags reader refuses
    rb = TYPESTORE.deserialize_cdr(serialize_cdr(msg), typename)
    return bytes(TYPESTORE.serialize_cdr(rb, typename, little_endian=little_endian))


@pytest.mark.parametrize('serializer', ['rclpy', 'rosbags_le', 'rosbags_be'])
def test_reference_fields_equal_the_message(serializer):
    for m in _trajectories():
        if serializer == 'rclpy':
            buf = serialize_message(m)
        else:
            buf = _rosbags_bytes(m, 'trajectory_msgs/msg/JointTrajectory',
                                 serializer == 'rosbags_le')
        f = reference_fields(buf)
        t = m.points[0].time_from_start
        assert (f.stamp_sec, f.stamp_nanosec) == (m.header.stamp.sec, m.header.stamp.nanosec)
        assert f.t_cycle_s == t.sec + t.nanosec * 1e-9  # the same arithmetic as msg_conv


@pytest.mark.parametrize('serializer', ['rclpy', 'rosbags_le', 'rosbags_be'])
def test_joint_state_fields_equal_the_message(serializer):
    for m in _joint_states():
        if serializer == 'rclpy':
            buf = serialize_message(m)
        else:
            buf = _rosbags_bytes(m, 'sensor_msgs/msg/JointState', serializer == 'rosbags_le')
        f = joint_state_fields(buf)
        assert (f.stamp_sec, f.stamp_nanosec) == (m.header.stamp.sec, m.header.stamp.nanosec)
        assert f.name == list(m.name)
        for field in ('position', 'velocity', 'effort'):
            assert list(getattr(f, field)) == list(getattr(m, field)), field  # bit-exact


def test_bad_bytes_are_refused_with_the_reason():
    m = next(_trajectories())
    buf = bytes(serialize_message(m))
    with pytest.raises(ValueError, match='not plain CDR'):
        reference_fields(b'\x00\x07' + buf[2:])  # an XCDR2 representation id
    with pytest.raises(ValueError, match='end early'):
        reference_fields(buf[:30])
    no_points = JointTrajectory(joint_names=['a'])
    with pytest.raises(ValueError, match='no points'):
        reference_fields(serialize_message(no_points))
    js = bytes(serialize_message(JointState(name=['a', 'b'], position=[1.0, 2.0])))
    with pytest.raises(ValueError, match='end early'):
        joint_state_fields(js[:-9])


@pytest.mark.parametrize('fields', [('position', 'velocity', 'effort'), ('velocity', 'effort'),
                                    ('effort',)])
def test_joint_state_writer_bytes_are_the_serializers(fields):
    """Byte-equal to the exact CDR of the same message (orthosis_ros.recording.bag.serialize_cdr, itself
    checked against rosbags), and read back by rclpy and the strict rosbags reader."""
    for names in NAMES:
        w = JointStateWriter(names, fields)
        values = {f: RNG.normal(size=len(names)).tolist() for f in fields}
        buf = w.write(1_700_000_000, 5, **values)
        m = JointState(name=names, **values)
        m.header.stamp.sec, m.header.stamp.nanosec = 1_700_000_000, 5
        assert buf == serialize_cdr(m), (names, fields)
        back = deserialize_message(buf, JointState)
        assert list(back.name) == names
        for f in ('position', 'velocity', 'effort'):
            assert list(getattr(back, f)) == values.get(f, []), f
        rb = TYPESTORE.deserialize_cdr(buf, 'sensor_msgs/msg/JointState')
        assert list(rb.effort) == values.get('effort', [])
    with pytest.raises(ValueError, match='unknown fields'):
        JointStateWriter(['a'], ('torque',))


@pytest.mark.parametrize('labels', [['a'], ['t_s', 'cycle'], ['x_é', 'yy', 'zzz', 'w'] * 4])
def test_float64_array_writer_bytes_are_the_serializers(labels):
    """Byte-equal to the exact CDR of msg_conv.float_array with the same labels, and read back
    by rclpy and the strict rosbags reader."""
    values = RNG.normal(size=len(labels)).tolist()
    buf = Float64ArrayWriter(labels, 'status').write(values)
    assert buf == serialize_cdr(float_array(values, labels, 'status'))
    rb = TYPESTORE.deserialize_cdr(buf, 'std_msgs/msg/Float64MultiArray')
    # one label per dimension (MultiArrayLayout): the one dimension's name, not the values'
    assert list(rb.data) == values and [d.label for d in rb.layout.dim] == ['status']
    assert rb.layout.dim[0].size == rb.layout.dim[0].stride == len(labels)
    assert list(deserialize_message(buf, Float64MultiArray).data) == values
    with pytest.raises(ValueError, match='one label per value'):
        Float64ArrayWriter([])


def _float_arrays():
    from std_msgs.msg import MultiArrayDimension
    for dims, n in itertools.product(([], ['values'], ['', 'abc', 'rows_é']), (0, 1, 13)):
        m = Float64MultiArray()
        m.layout.dim = [MultiArrayDimension(label=d, size=n, stride=n) for d in dims]
        m.layout.data_offset = 3 if dims else 0
        m.data = RNG.normal(size=n).tolist()
        yield m


@pytest.mark.parametrize('serializer', ['rclpy', 'rosbags_le', 'rosbags_be'])
def test_float64_array_values_and_float64_equal_the_message(serializer):
    from std_msgs.msg import Float64

    from orthosis_ros.ros.cdr_fields import float64_array_values, float64_value

    def raw(m, typename):
        if serializer == 'rclpy':
            return serialize_message(m)
        return _rosbags_bytes(m, typename, serializer == 'rosbags_le')

    for m in _float_arrays():
        got = float64_array_values(raw(m, 'std_msgs/msg/Float64MultiArray'))
        assert list(got) == list(m.data)  # bit-exact
    w = Float64ArrayWriter([f'c{i}' for i in range(13)])  # the dynamics output's layout
    row = RNG.normal(size=13).tolist()
    assert list(float64_array_values(w.write(row))) == row
    for x in (0.0, -0.0312, 1e300):
        assert float64_value(raw(Float64(data=x), 'std_msgs/msg/Float64')) == x
    with pytest.raises(ValueError, match='end early'):
        float64_array_values(w.write(row)[:-9])
    with pytest.raises(ValueError, match='not plain CDR'):
        float64_value(b'\x00\x07\x00\x00' + bytes(8))
