"""The few fields the control path reads, straight from a message's CDR bytes (no rclpy).

Turning a taken message into its Python object is most of a node's work per tick here: for a
``JointTrajectory`` with 8 joints, the generated ``convert_to_py`` builds a header, a time,
eight strings, a point with four arrays and a duration (about a quarter of the safety monitor's
CPU at 1 kHz, profiled with py-spy). A raw subscription (``create_subscription(...,
raw=True)``, public rclpy API) hands over the serialized bytes instead, and the nodes read what
they use: the stamp and the in-cycle time of a reference, the stamp, names and arrays of a joint
state. Plain CDR (XCDR1, as rmw_fastrtps_cpp writes it), either byte order; anything else is a
``ValueError`` naming what it found.

Layout (OMG CDR): a 4-byte encapsulation header (representation id ``00 00`` big endian,
``00 01`` little endian, then 2 option bytes); every primitive aligned to its size relative to
the end of that header; a string is a uint32 length counting its NUL terminator, then the
bytes; a sequence is a uint32 count, then its elements.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

__all__ = ["ReferenceFields", "JointStateFields", "reference_fields", "joint_state_fields",
           "float64_array_values", "float64_value", "JointStateWriter", "Float64ArrayWriter",
           "frame_id_of"]

_ORDER = {b"\x00\x00": ">", b"\x00\x01": "<"}
# per byte order: one uint32, (int32 sec, uint32 nanosec)
_U32 = {e: struct.Struct(e + "I") for e in "<>"}
_TIME = {e: struct.Struct(e + "iI") for e in "<>"}


class ReferenceFields(NamedTuple):
    """Of a ``trajectory_msgs/JointTrajectory``: header stamp and the first point's
    ``time_from_start`` (the in-cycle phase time, s)."""

    stamp_sec: int
    stamp_nanosec: int
    t_cycle_s: float


class JointStateFields(NamedTuple):
    """Of a ``sensor_msgs/JointState``: header stamp, names and the three arrays (tuples of
    floats; an array may be empty, as the message allows)."""

    stamp_sec: int
    stamp_nanosec: int
    name: list[str]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


def frame_id_of(buf: bytes) -> str:
    """``header.frame_id`` of a serialized message that starts with a ``std_msgs/Header``
    (JointState, JointTrajectory): the writer's run token on the control topics.

    Raises
    ------
    ValueError
        If ``buf`` is not plain CDR or ends early.
    """
    order = _order(buf, "Header")
    try:
        n = _U32[order].unpack_from(buf, 12)[0]
    except struct.error as exc:
        raise ValueError(f"Header: {len(buf)} bytes end early ({exc})") from None
    if n < 1 or 16 + n > len(buf):
        raise ValueError(f"Header: frame_id of {n} bytes does not fit {len(buf)} bytes")
    return bytes(buf[16:16 + n - 1]).decode("utf-8", errors="replace")


def _order(buf: bytes, type_name: str) -> str:
    order = _ORDER.get(bytes(buf[:2]))
    if order is None:
        raise ValueError(f"{type_name}: not plain CDR (encapsulation {bytes(buf[:4]).hex()}; "
                         "expected 0000 or 0001)")
    return order


def _doubles(order: str, u32, buf, pos: int) -> tuple[tuple[float, ...], int]:
    n = u32.unpack_from(buf, pos)[0]
    pos += 4
    if not n:
        return (), pos
    pos += (pos - 4) & 4
    return struct.unpack_from(f"{order}{n}d", buf, pos), pos + 8 * n


def _a4(pos: int) -> int:
    return pos + (-pos & 3)


def reference_fields(buf: bytes) -> ReferenceFields:
    """Stamp and first point's time of a serialized ``JointTrajectory``.

    One flat function (no helper calls): it runs once per tick in three processes, mostly
    with cold caches, where each Python call costs far more than in a loop.

    Raises
    ------
    ValueError
        If ``buf`` is not plain CDR, holds no point, or ends early.
    """
    order = _ORDER.get(bytes(buf[:2]))
    if order is None:
        _order(buf, "JointTrajectory")  # raises, naming what it found
    u32 = _U32[order].unpack_from
    time_ = _TIME[order].unpack_from
    try:
        sec, nsec = time_(buf, 4)
        pos = 16 + u32(buf, 12)[0]  # past header.frame_id
        pos += -pos & 3
        n_names = u32(buf, pos)[0]
        pos += 4
        for _ in range(n_names):
            pos += -pos & 3
            pos += 4 + u32(buf, pos)[0]
        pos += -pos & 3
        if u32(buf, pos)[0] < 1:
            raise ValueError("JointTrajectory: no points (the reference is its first point)")
        pos += 4
        for _ in range(4):  # positions, velocities, accelerations, effort: sequence<float64>
            pos += -pos & 3
            n = u32(buf, pos)[0]
            pos += 4
            if n:
                pos += (pos - 4) & 4  # 8-byte alignment from the origin at offset 4
                pos += 8 * n
        pos += -pos & 3
        t_sec, t_nsec = time_(buf, pos)  # time_from_start
    except struct.error as exc:
        raise ValueError(f"JointTrajectory: {len(buf)} bytes end early ({exc})") from None
    return ReferenceFields(sec, nsec, t_sec + t_nsec * 1e-9)


def joint_state_fields(buf: bytes) -> JointStateFields:
    """Stamp, names, positions, velocities and efforts of a serialized ``JointState``.

    Raises
    ------
    ValueError
        If ``buf`` is not plain CDR or ends early.
    """
    try:
        order = _order(buf, "JointState")
        u32 = _U32[order]
        sec, nsec = _TIME[order].unpack_from(buf, 4)
        pos = 12 + u32.unpack_from(buf, 12)[0] + 4  # header.frame_id
        pos = _a4(pos)
        n_names = u32.unpack_from(buf, pos)[0]
        pos += 4
        names = []
        for _ in range(n_names):
            pos = _a4(pos)
            n = u32.unpack_from(buf, pos)[0]
            names.append(bytes(buf[pos + 4:pos + 3 + n]).decode("utf-8"))
            pos += 4 + n
        position, pos = _doubles(order, u32, buf, _a4(pos))
        velocity, pos = _doubles(order, u32, buf, _a4(pos))
        effort, pos = _doubles(order, u32, buf, _a4(pos))
    except struct.error as exc:
        raise ValueError(f"JointState: {len(buf)} bytes end early ({exc})") from None
    if pos > len(buf):
        raise ValueError(f"JointState: {len(buf)} bytes end early (need {pos})")
    return JointStateFields(sec, nsec, names, position, velocity, effort)


def float64_array_values(buf: bytes) -> tuple[float, ...]:
    """The ``data`` of a serialized ``std_msgs/Float64MultiArray`` (its layout skipped).

    Raises
    ------
    ValueError
        If ``buf`` is not plain CDR or ends early.
    """
    order = _order(buf, "Float64MultiArray")
    u32 = _U32[order]
    try:
        n_dim = u32.unpack_from(buf, 4)[0]
        pos = 8
        for _ in range(n_dim):  # label (string), size, stride (uint32)
            pos = _a4(pos)
            pos += 4 + u32.unpack_from(buf, pos)[0]
            pos = _a4(pos) + 8
        data, pos = _doubles(order, u32, buf, _a4(pos) + 4)  # past data_offset
    except struct.error as exc:
        raise ValueError(f"Float64MultiArray: {len(buf)} bytes end early ({exc})") from None
    if pos > len(buf):
        raise ValueError(f"Float64MultiArray: {len(buf)} bytes end early (need {pos})")
    return data


def float64_value(buf: bytes) -> float:
    """The ``data`` of a serialized ``std_msgs/Float64``.

    Raises
    ------
    ValueError
        If ``buf`` is not plain CDR or ends early.
    """
    order = _order(buf, "Float64")
    try:
        return struct.unpack_from(order + "d", buf, 4)[0]
    except struct.error as exc:
        raise ValueError(f"Float64: {len(buf)} bytes end early ({exc})") from None


class JointStateWriter:
    """Serialized ``sensor_msgs/JointState`` messages with fixed names, for ``publish(bytes)``.

    The names, the ``frame_id`` (empty unless given: the run token) and which arrays are filled are laid out once; a message
    is then the stamp and the doubles packed into a copy of that layout (plain CDR, little
    endian, exactly the bytes rmw_fastrtps_cpp would write, no trailing padding). rclpy's
    ``Publisher.publish`` sends bytes as they are, so the per-tick message object and its
    conversion to C are skipped.

    Parameters
    ----------
    names
        Joint names, one value per name in every filled array.
    fields
        Which of ``"position"``, ``"velocity"``, ``"effort"`` are filled; the others are sent
        empty.
    """

    FIELDS = ("position", "velocity", "effort")

    def __init__(self, names, fields=FIELDS, frame_id: str = "") -> None:
        unknown = set(fields) - set(self.FIELDS)
        if unknown:
            raise ValueError(f"JointStateWriter: unknown fields {sorted(unknown)}")
        self.names, self.fields = list(names), tuple(f for f in self.FIELDS if f in fields)
        n = len(self.names)
        out = bytearray(b"\x00\x01\x00\x00") + bytes(8)  # encapsulation, stamp
        raw_frame = frame_id.encode("utf-8") + b"\x00"
        out += struct.pack("<I", len(raw_frame)) + raw_frame  # header.frame_id

        def pad(k):
            out.extend(bytes(-(len(out) - 4) % k))
        pad(4)
        out += struct.pack("<I", n)
        for name in self.names:
            pad(4)
            raw = name.encode("utf-8") + b"\x00"
            out += struct.pack("<I", len(raw)) + raw
        self._offsets = {}
        for field in self.FIELDS:
            pad(4)
            filled = field in self.fields and n > 0
            out += struct.pack("<I", n if field in self.fields else 0)
            if filled:
                pad(8)
                self._offsets[field] = len(out)
                out += bytes(8 * n)
        self._template = bytes(out)
        self._doubles = struct.Struct(f"<{n}d")
        self._stamp = struct.Struct("<iI")

    def write(self, stamp_sec: int, stamp_nanosec: int, position=None, velocity=None,
              effort=None) -> bytes:
        """The message's bytes; each filled field takes ``len(names)`` floats."""
        buf = bytearray(self._template)
        self._stamp.pack_into(buf, 4, stamp_sec, stamp_nanosec)
        for field, values in (("position", position), ("velocity", velocity),
                              ("effort", effort)):
            off = self._offsets.get(field)
            if off is not None:
                self._doubles.pack_into(buf, off, *values)
        return bytes(buf)


class Float64ArrayWriter:
    """Serialized ``std_msgs/Float64MultiArray`` messages of ``len(labels)`` doubles, for
    ``publish(bytes)``: the layout of :func:`orthosis_ros.ros.msg_conv.float_array` (one
    dimension, labelled ``dim`` as MultiArrayLayout has one label per dimension, size and
    stride the length, data_offset 0), laid out once; a message packs the doubles into a copy
    of it. ``labels`` name the values, in order (the topic's documented field order).
    """

    def __init__(self, labels, dim: str = "values") -> None:
        labels = list(labels)
        if not labels:
            raise ValueError("Float64ArrayWriter: needs one label per value")
        n = len(labels)
        out = bytearray(b"\x00\x01\x00\x00")
        raw = dim.encode("utf-8") + b"\x00"
        out += struct.pack("<II", 1, len(raw)) + raw  # one dim; its label
        out.extend(bytes(-(len(out) - 4) % 4))
        out += struct.pack("<II", n, n)  # size, stride
        out += struct.pack("<II", 0, n)  # data_offset, data count
        out.extend(bytes(-(len(out) - 4) % 8))
        self.offset = len(out)
        self._template = bytes(out + bytes(8 * n))
        self._doubles = struct.Struct(f"<{n}d")

    def write(self, values) -> bytes:
        buf = bytearray(self._template)
        self._doubles.pack_into(buf, self.offset, *values)
        return bytes(buf)
