"""``orthosis reprocess BAG``: torques, power and ZMP/DBM recomputed from a bag's joint states.

No DDS and no nodes: the bag is scanned once, the measured knee states are paired with the gait
phase, and the whole run goes through the vectorised core in one call
(:func:`reprocess_states`). Results go to a new rosbag2-compatible bag and a CSV.

Pairing: ``joint_states`` carry the stamp of the ``gait/reference`` sample they answer (the
simulated driver and a real device driver do so), so each joint state takes the in-cycle phase
time ``time_from_start`` of the reference with the same stamp. Joint states without a reference
are dropped and counted.

The state of each sample is the reference gait at that phase time (double support closed, as in
the controller's table) with both knees' angle and rate replaced by the measured ones, the knee
accelerations staying the reference ones (as
:func:`orthosis_ros.core.knee_dynamics.core_knee_torque`).
The model (body, gait, mechanism) is the bag's own copy when ``orthosis bringup --record`` stored
one (:mod:`orthosis_ros.recording.run_config`), else config/'s.

Output topics (the input's log times and stamps): ``/reprocess/joint_states`` (all 8 joints:
angle, rate, joint torque as effort) and ``/reprocess/output`` (Float64MultiArray, one row of
:data:`COLUMNS`, labels in the layout: power, pinion torque and speed, motor power, ZMP, support
polygon, DBM). Two topics, not one per quantity: writing is most of the time.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
import struct
import time

import numpy as np
from numpy.typing import NDArray

from . import bag
from ..core import fourbar as fb
from ..core.analysis import COPPER_LOSS_K_W_PER_NM2, KNEE_COLUMNS
from ..core.body import BodyModel
from ..core.closure import close_double_support
from ..core.dynamics import inverse_dynamics
from ..core.gait import GaitSpec, evaluate_gait
from ..core.kinematics import JOINTS, forward_kinematics
from ..core.zmp import dynamic_balance_margin, support_polygon, zmp_x

__all__ = ["COLUMNS", "MeasuredStates", "Reprocessed", "read_states", "reprocess_states",
           "reprocess_bag"]

_KNEES = np.array([KNEE_COLUMNS["right"], KNEE_COLUMNS["left"]])

#: Columns of the CSV and of ``/reprocess/output`` (after ``t_s``, the log time from the start).
COLUMNS: tuple[str, ...] = (
    "t_cycle_s", "knee_q_right_rad", "knee_q_left_rad", "knee_qd_right_rad_s",
    "knee_qd_left_rad_s",
    *(f"tau_{j}_nm" for j in JOINTS), *(f"power_{j}_w" for j in JOINTS),
    "pinion_torque_right_nm", "pinion_torque_left_nm", "pinion_speed_right_rad_s",
    "pinion_speed_left_rad_s", "motor_electrical_right_w", "motor_electrical_left_w",
    "zmp_x_m", "support_min_x_m", "support_max_x_m", "dbm_m",
)


@dataclass(frozen=True)
class MeasuredStates:
    """Measured knee states of a bag paired with the gait phase; arrays over N samples."""

    log_time_ns: NDArray[np.int64]  # (N,) bag log time of each joint state
    stamp_ns: NDArray[np.int64]  # (N,) header stamp (= the reference's)
    t_cycle_s: NDArray[np.float64]  # (N,) in-cycle phase time
    knee_q_rad: NDArray[np.float64]  # (N, 2) [right, left]
    knee_qd_rad_s: NDArray[np.float64]  # (N, 2)
    unpaired: int  # joint states with no reference of the same stamp (dropped)


@dataclass(frozen=True)
class Reprocessed:
    """The core's results on measured states; ``table`` is (N, len(COLUMNS))."""

    states: MeasuredStates
    q: NDArray[np.float64]  # (N, 8) the full state used
    qd: NDArray[np.float64]
    qdd: NDArray[np.float64]
    torque_nm: NDArray[np.float64]  # (N, 8)
    table: NDArray[np.float64]
    points: dict[str, NDArray[np.float64]] | None = None  # world points (N, 2) of the body


# ---------------------------------------------------------------- reading (CDR, no rclpy)

_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")


def _skip_string(data: bytes, pos: int) -> int:
    pos += -pos & 3
    (n,) = _U32.unpack_from(data, pos)
    return pos + 4 + n


def _doubles(data: bytes, pos: int) -> tuple[NDArray, int]:
    pos += -pos & 3
    (n,) = _U32.unpack_from(data, pos)
    pos += 4
    if n:
        pos += -pos & 7
    return np.frombuffer(data, "<f8", n, pos) if n else np.empty(0), pos + 8 * n


def _header(data: bytes) -> tuple[int, int]:
    """(stamp ns, position after the header) of a little-endian CDR message with a Header."""
    if data[1] != 1:
        raise ValueError("only little-endian CDR is read")
    sec, nsec = _STAMP.unpack_from(data, 4)
    # positions are relative to the data start (after the 4-byte encapsulation header)
    return sec * 1_000_000_000 + nsec, _skip_string(data[4:], 8)


def _joint_state(data: bytes) -> tuple[int, list[str], NDArray, NDArray]:
    """(stamp ns, names, position, velocity) of a sensor_msgs/JointState's CDR bytes."""
    stamp, pos = _header(data)
    body = data[4:]
    pos += -pos & 3
    (n,) = _U32.unpack_from(body, pos)
    pos += 4
    names = []
    for _ in range(n):
        pos += -pos & 3
        (k,) = _U32.unpack_from(body, pos)
        names.append(body[pos + 4:pos + 3 + k].decode("utf-8"))
        pos += 4 + k
    position, pos = _doubles(body, pos)
    velocity, pos = _doubles(body, pos)
    return stamp, names, position, velocity


def _reference_time(data: bytes) -> tuple[int, float]:
    """(stamp ns, time_from_start s of the first point) of a JointTrajectory's CDR bytes."""
    stamp, pos = _header(data)
    body = data[4:]
    pos += -pos & 3
    (n,) = _U32.unpack_from(body, pos)
    pos += 4
    for _ in range(n):  # joint names
        pos = _skip_string(body, pos)
    pos += -pos & 3
    (npts,) = _U32.unpack_from(body, pos)
    pos += 4
    if npts < 1:
        raise ValueError("gait/reference message without a point")
    for _ in range(4):  # positions, velocities, accelerations, effort
        _, pos = _doubles(body, pos)
    pos += -pos & 3
    sec, nsec = _STAMP.unpack_from(body, pos)
    return stamp, sec + nsec * 1e-9


class _Layout:
    """Offsets in one little-endian CDR message, and the byte spans that fix its layout.

    The spans (encapsulation header, string lengths and bytes, sequence counts) decide where
    every later field lies: messages of the same length whose span bytes equal the first's have
    all their fields at the first's offsets, so a whole topic is read with numpy slicing.
    """

    def __init__(self, data: bytes) -> None:
        if data[1] != 1:
            raise ValueError("only little-endian CDR is read")
        self.data, self.pos, self.spans = data, 4, [(0, 4)]  # pos in the full message

    def align(self, n: int) -> None:
        self.pos += -(self.pos - 4) & (n - 1)

    def u32(self) -> int:
        self.align(4)
        (v,) = _U32.unpack_from(self.data, self.pos)
        self.spans.append((self.pos, self.pos + 4))
        self.pos += 4
        return v

    def string(self) -> str:
        n = self.u32()
        self.spans.append((self.pos, self.pos + n))
        self.pos += n
        return self.data[self.pos - n:self.pos - 1].decode("utf-8")

    def doubles(self) -> tuple[int, int]:
        """(offset, count) of a float64 sequence."""
        n = self.u32()
        if n:
            self.align(8)
        self.pos += 8 * n
        return self.pos - 8 * n, n

    def stamp(self) -> int:
        """Offset of a builtin_interfaces/Time (int32 sec, uint32 nanosec)."""
        self.align(4)
        self.pos += 8
        return self.pos - 8

    def same_layout(self, rows: NDArray[np.uint8]) -> bool:
        cols = np.concatenate([np.arange(a, b) for a, b in self.spans])
        return bool((rows[:, cols] == rows[0, cols]).all())


def _stack(datas: list[bytes]) -> NDArray[np.uint8] | None:
    """The messages as an (N, L) uint8 array, or None when their lengths differ."""
    size = len(datas[0])
    if any(len(d) != size for d in datas):
        return None
    return np.frombuffer(b"".join(datas), np.uint8).reshape(len(datas), size)


def _time_ns(rows: NDArray[np.uint8], offset: int) -> NDArray[np.int64]:
    sec = rows[:, offset:offset + 4].copy().view("<i4")[:, 0].astype(np.int64)
    nsec = rows[:, offset + 4:offset + 8].copy().view("<u4")[:, 0].astype(np.int64)
    return sec * 1_000_000_000 + nsec


def _f8(rows: NDArray[np.uint8], offset: int, n: int) -> NDArray[np.float64]:
    return rows[:, offset:offset + 8 * n].copy().view("<f8")


def _joint_states_at_once(datas: list[bytes], knee_names: tuple[str, str]):
    """(stamp ns, knee angles, knee rates) of all joint states, if they share one layout with
    all rates present; else None (then they are read one at a time)."""
    rows = _stack(datas)
    if rows is None:
        return None
    lay = _Layout(datas[0])
    stamp_at = lay.stamp()
    lay.string()  # frame_id
    names = [lay.string() for _ in range(lay.u32())]
    position, n_pos = lay.doubles()
    velocity, n_vel = lay.doubles()
    lay.doubles()  # effort: its count is in the spans
    if n_pos != len(names) or n_vel != len(names) or not lay.same_layout(rows):
        return None
    index = [names.index(k) for k in knee_names]
    return (_time_ns(rows, stamp_at), _f8(rows, position, n_pos)[:, index],
            _f8(rows, velocity, n_vel)[:, index])


def _reference_times_at_once(datas: list[bytes]):
    """(stamp ns, time_from_start s of the first point) of all references, if they share one
    layout; else None."""
    rows = _stack(datas)
    if rows is None:
        return None
    lay = _Layout(datas[0])
    stamp_at = lay.stamp()
    lay.string()
    for _ in range(lay.u32()):
        lay.string()
    if lay.u32() < 1:
        return None  # no point: the one-at-a-time reader names the message
    for _ in range(4):  # positions, velocities, accelerations, effort
        lay.doubles()
    t_at = lay.stamp()
    if not lay.same_layout(rows):
        return None
    t = rows[:, t_at:t_at + 8].copy()
    return (_time_ns(rows, stamp_at),
            t[:, :4].view("<i4")[:, 0] + t[:, 4:].view("<u4")[:, 0] * 1e-9)


def read_states(path, joint_states_topic: str = "/joint_states",
                reference_topic: str = "/gait/reference",
                knee_names: tuple[str, str] = ("right_knee", "left_knee")) -> MeasuredStates:
    """Scan a bag once for its measured knees and the phase of each (see the module notes).

    Each topic is decoded with numpy at once when all its messages share one layout (the same
    names, array lengths: what a driver publishes), else message by message.

    Raises
    ------
    BagError
        The bag is truncated or corrupt (the message names the byte offset).
    ValueError
        The bag has no joint states, or none of them pairs with a reference.
    """
    raw_js: list[bytes] = []
    js_log: list[int] = []
    raw_ref: list[bytes] = []
    ref_log: list[int] = []
    reader = bag.BagReader(path, [joint_states_topic, reference_topic])
    for topic, _type, raw in reader.raw():
        if topic == reference_topic:
            raw_ref.append(raw.data)
            ref_log.append(raw.log_time)
        else:
            raw_js.append(raw.data)
            js_log.append(raw.log_time)
    try:
        fast_js = _joint_states_at_once(raw_js, knee_names) if raw_js else None
        fast_ref = _reference_times_at_once(raw_ref) if raw_ref else None
    except (struct.error, ValueError, IndexError, UnicodeDecodeError):
        fast_js = fast_ref = None  # the one-at-a-time reader names the bad message

    def bad(topic: str, log_time: int, exc: Exception) -> ValueError:
        return ValueError(f"{reader.path}: {topic} message logged at {log_time} ns "
                          f"does not decode ({exc})")

    if fast_ref is not None:
        phase = dict(zip(fast_ref[0].tolist(), fast_ref[1].tolist()))
    else:
        phase = {}
        for log_time, data in zip(ref_log, raw_ref):
            try:
                stamp, t_cycle = _reference_time(data)
            except (struct.error, ValueError, IndexError, UnicodeDecodeError) as exc:
                raise bad(reference_topic, log_time, exc) from None
            phase[stamp] = t_cycle
    if fast_js is not None:
        log_all = np.array(js_log, dtype=np.int64)
        stamp_all, q_all, qd_all = fast_js
    else:
        rows, index, names_seen = [], None, None
        for log_time, data in zip(js_log, raw_js):
            try:
                stamp, names, position, velocity = _joint_state(data)
                if names != names_seen:
                    names_seen = names
                    index = [names.index(k) for k in knee_names]
                if len(position) != len(names) or len(velocity) != len(names):
                    continue  # no rate measured: nothing to compute the dynamics on
                rows.append((log_time, stamp, position[index], velocity[index]))
            except (struct.error, ValueError, IndexError, UnicodeDecodeError) as exc:
                raise bad(joint_states_topic, log_time, exc) from None
        log_all = np.array([r[0] for r in rows], dtype=np.int64)
        stamp_all = np.array([r[1] for r in rows], dtype=np.int64)
        q_all = np.array([r[2] for r in rows]).reshape(-1, 2)
        qd_all = np.array([r[3] for r in rows]).reshape(-1, 2)
    if not log_all.size:
        raise ValueError(f"{reader.path}: no {joint_states_topic} messages with "
                         f"{', '.join(knee_names)} angles and rates")
    paired = np.fromiter((s in phase for s in stamp_all.tolist()), bool, stamp_all.size)
    if not paired.any():
        raise ValueError(f"{reader.path}: no {joint_states_topic} stamp matches a "
                         f"{reference_topic} stamp, so the gait phase is unknown")
    stamp = stamp_all[paired]
    return MeasuredStates(log_all[paired], stamp, np.array([phase[s] for s in stamp.tolist()]),
                          q_all[paired], qd_all[paired], int(stamp_all.size - paired.sum()))


# ---------------------------------------------------------------- the core on measured states

def reprocess_states(body: BodyModel, gait: GaitSpec, mechanism: fb.FourBarDesign,
                     states: MeasuredStates,
                     copper_loss_k_w_per_nm2: float = COPPER_LOSS_K_W_PER_NM2) -> Reprocessed:
    """Joint torques, power, pinion torque/speed, motor power, ZMP and DBM of every sample.

    Notes
    -----
    Paper eq. 8 (inverse dynamics of the 9-link model, :func:`.core.dynamics.inverse_dynamics`)
    on ``q = q_ref(t)`` with the knees measured, joint power ``tau q'``, pinion torque by
    virtual work through the four-bar (eq. 11), motor electrical power ``tau_p w_p + K tau_p^2``
    (eq. 10), ZMP (eq. 12) and DBM against the support polygon (eq. 13).
    """
    g = close_double_support(body, evaluate_gait(gait, states.t_cycle_s))
    q, qd = g.q.copy(), g.qd.copy()
    q[:, _KNEES] = states.knee_q_rad
    qd[:, _KNEES] = states.knee_qd_rad_s
    kin = forward_kinematics(body, q, qd, g.qdd, g.stance_right, g.root)
    tau = inverse_dynamics(body, kin, g.stance_right, g.double_support).torque_nm
    z = zmp_x(body, kin)
    lo, hi = support_polygon(body, g.contact, g.root[:, 0], g.front_root[:, 0])
    dbm = dynamic_balance_margin(z, lo, hi)
    pin_tau = np.empty((q.shape[0], 2))
    pin_speed = np.empty_like(pin_tau)
    for i, col in enumerate(_KNEES):
        m = fb.analyze(mechanism, q[:, col], qd[:, col], g.qdd[:, col], tau[:, col])
        pin_tau[:, i], pin_speed[:, i] = m.pinion_torque_nm, m.pinion_speed_rad_s
    electrical = pin_tau * pin_speed + copper_loss_k_w_per_nm2 * pin_tau**2
    table = np.column_stack([states.t_cycle_s, states.knee_q_rad, states.knee_qd_rad_s, tau,
                             tau * qd, pin_tau, pin_speed, electrical, z, lo, hi, dbm])
    return Reprocessed(states, q, qd, g.qdd, tau, table, kin.points)


# ---------------------------------------------------------------- writing

class _Cdr:
    """A little-endian XCDR1 writer for the two fixed-layout output types (no rclpy needed)."""

    def __init__(self) -> None:
        self.buf = bytearray(b"\x00\x01\x00\x00")

    def _align(self, n: int) -> None:
        self.buf += bytes(-(len(self.buf) - 4) % n)

    def u32(self, v: int) -> None:
        self._align(4)
        self.buf += _U32.pack(v)

    def string(self, text: str) -> None:
        raw = text.encode("utf-8") + b"\x00"
        self.u32(len(raw))
        self.buf += raw

    def doubles(self, n: int) -> tuple[int, int]:
        """A float64 sequence of ``n`` zeros; returns its byte slice (start, end)."""
        self.u32(n)
        self._align(8)
        start = len(self.buf)
        self.buf += bytes(8 * n)
        return start, len(self.buf)


class _FixedLayout:
    """CDR bytes of a fixed-shape message with a new stamp and new float64 arrays.

    Every message of an output topic has the same names, labels and array lengths, so only the
    stamp and the doubles change: they are written into a copy of one template at offsets
    fixed once, instead of building and serialising a message per row.
    """

    def __init__(self, cdr: _Cdr, slots: list[tuple[int, int]], header: bool) -> None:
        self.template, self.slots, self.header = cdr.buf, slots, header

    @classmethod
    def joint_state(cls, names: list[str], frame_id: str = "world") -> "_FixedLayout":
        c = _Cdr()
        c.buf += bytes(8)  # header.stamp
        c.string(frame_id)  # header.frame_id
        c.u32(len(names))
        for name in names:
            c.string(name)
        return cls(c, [c.doubles(len(names)) for _ in range(3)], True)

    @classmethod
    def float_array(cls, labels: tuple[str, ...], dim: str = "values") -> "_FixedLayout":
        """One dimension of ``len(labels)`` values, labelled ``dim`` (one label a dimension)."""
        c = _Cdr()
        c.u32(1)  # layout.dim: one MultiArrayDimension
        c.string(dim)
        c.u32(len(labels))  # size
        c.u32(len(labels))  # stride
        c.u32(0)  # layout.data_offset
        return cls(c, [c.doubles(len(labels))], False)

    def pack_rows(self, stamp_ns: NDArray[np.int64], values: NDArray) -> NDArray[np.uint8]:
        """The CDR bytes of N messages at once: row k is ``pack(stamp_ns[k], values[k])``."""
        values = np.ascontiguousarray(values, dtype="<f8")
        n = values.shape[0]
        rows = np.empty((n, len(self.template)), np.uint8)
        rows[:] = np.frombuffer(bytes(self.template), np.uint8)
        if self.header:
            sec, nsec = np.divmod(np.asarray(stamp_ns, dtype=np.int64), 1_000_000_000)
            stamp = np.empty(n, dtype=[("sec", "<i4"), ("nanosec", "<u4")])
            stamp["sec"], stamp["nanosec"] = sec, nsec
            rows[:, 4:12] = stamp.view(np.uint8).reshape(n, 8)
        pos = 0
        for start, end in self.slots:
            k = (end - start) // 8
            rows[:, start:end] = values[:, pos:pos + k].view(np.uint8)
            pos += k
        return rows

    def pack(self, stamp_ns: int, values: NDArray) -> bytes:
        out = self.template
        if self.header:
            out[4:12] = _STAMP.pack(*divmod(int(stamp_ns), 1_000_000_000))
        pos = 0
        for start, end in self.slots:
            n = (end - start) // 8
            out[start:end] = values[pos:pos + n].tobytes()
            pos += n
        return bytes(out)


def write_outputs(result: Reprocessed, out_path, custom_data: dict[str, str] | None = None
                  ) -> int:
    """The results as a bag at ``out_path``; returns the number of messages written."""
    s = result.states
    layouts = {
        "/reprocess/joint_states": (_FixedLayout.joint_state(list(JOINTS)),
                                    np.column_stack([result.q, result.qd, result.torque_nm]),
                                    "sensor_msgs/msg/JointState"),
        "/reprocess/output": (_FixedLayout.float_array(COLUMNS, "reprocess_output"), result.table,
                              "std_msgs/msg/Float64MultiArray"),
    }
    with bag.BagWriter(out_path, flush_interval_s=10.0, custom_data=custom_data) as writer:
        for topic, (_, _, type_name) in layouts.items():
            writer.add_topic(topic, type_name)
        for topic, (layout, rows, _) in layouts.items():
            writer.write_cdr_block(topic, layout.pack_rows(s.stamp_ns, rows), s.log_time_ns)
        return writer.message_count


def write_csv(result: Reprocessed, path) -> None:
    t = (result.states.log_time_ns - result.states.log_time_ns[0]) * 1e-9
    # repr gives the shortest text that reads back to the same double, twice as fast as
    # savetxt's per-value "%.17g"; the repr of the whole nested list is one C call, and its
    # brackets and ", " become the CSV's line breaks and commas
    body = repr(np.column_stack([t, result.table]).tolist())
    body = body[2:-2].replace("], [", "\n").replace(", ", ",")
    Path(path).write_text(",".join(("t_s",) + COLUMNS) + "\n" + body + "\n",
                          encoding="utf-8")


def reprocess_bag(bag_path, out_path, csv_path=None) -> tuple[Reprocessed, dict]:
    """Read, recompute and write; returns the result and timings (s) per stage."""
    from .run_config import load_run_config

    timing = {}
    t0 = time.perf_counter()
    states = read_states(bag_path)
    t1 = time.perf_counter()
    config = load_run_config(bag_path)
    body, gait, mech = config.models()
    t2 = time.perf_counter()
    result = reprocess_states(body, gait, mech, states)
    t3 = time.perf_counter()
    custom = {"orthosis/reprocessed_from": str(bag_path),
              "orthosis/model_from": "bag" if config.from_bag else "config/"}
    custom.update({f"orthosis/{k}.yaml": v for k, v in config.texts.items()})
    write_outputs(result, out_path, custom)
    t4 = time.perf_counter()
    if csv_path is not None:
        write_csv(result, csv_path)
    t5 = time.perf_counter()
    timing.update(read=t1 - t0, models=t2 - t1, compute=t3 - t2, write_bag=t4 - t3,
                  write_csv=t5 - t4, total=t5 - t0, from_bag=config.from_bag,
                  device_note=config.device_note)
    return result, timing
