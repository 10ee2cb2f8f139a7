"""The safety monitor's heartbeat on ``safety/state``: a ``diagnostic_msgs/DiagnosticStatus``.

``level`` is the diagnostic level (OK, WARN, ERROR for both stop levels), ``message`` the
monitor's level name (``OK``, ``WARN``, ``STOP_ASSIST``, ``DE_ENERGISE``), ``name``
:data:`orthosis_ros.ros.topics.MONITOR_DIAGNOSTICS_NAME`, and the key-values:

``seq``
    increases by one per heartbeat of one monitor (a restarted monitor starts at 0 again: the
    driver reads a sequence that does not increase as a fault);
``level``
    the level as an integer 0-3;
``reasons``
    comma-joined condition names (the latched ones while latched);
``latched``
    ``1`` while the monitor's latch holds;
``reset_count``
    resets the monitor has accepted: the driver clears its own latch only when it increases;
``token``
    the run token given at configure (``run_token``), so a writer that does not know it is
    refused.

A foreign ``OK`` can therefore never clear a latch: it needs the token, a sequence above the
last one, a higher reset count, and the driver's graph check to see one writer only.
"""

from __future__ import annotations

import struct

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from .topics import MONITOR_DIAGNOSTICS_NAME

__all__ = ["LEVEL_NAMES", "HEARTBEAT_KEYS", "Heartbeat", "HeartbeatWriter", "parse_heartbeat",
           "state_text"]

LEVEL_NAMES = ("OK", "WARN", "STOP_ASSIST", "DE_ENERGISE")
_DIAG = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR,
         DiagnosticStatus.ERROR)
HEARTBEAT_KEYS = ("seq", "level", "reasons", "latched", "reset_count", "token")


class Heartbeat(tuple):
    """(seq, level, reasons tuple, latched, reset_count, token) of one heartbeat."""

    __slots__ = ()

    def __new__(cls, seq, level, reasons, latched, reset_count, token):
        return super().__new__(cls, (seq, level, reasons, latched, reset_count, token))

    seq = property(lambda s: s[0])
    level = property(lambda s: s[1])
    reasons = property(lambda s: s[2])
    latched = property(lambda s: s[3])
    reset_count = property(lambda s: s[4])
    token = property(lambda s: s[5])


class HeartbeatWriter:
    """One reused DiagnosticStatus, filled per heartbeat (publish serialises it at once)."""

    def __init__(self, token: str = "") -> None:
        self.msg = DiagnosticStatus(name=MONITOR_DIAGNOSTICS_NAME, hardware_id="orthosis")
        self.msg.values = [KeyValue(key=k) for k in HEARTBEAT_KEYS]
        self.values = self.msg.values
        self.values[5].value = token
        self.seq = 0
        self._head = self._token = None  # write_cdr's fixed parts, laid out once
        self._parts: dict = {}  # state -> the bytes before and after the sequence

    def write(self, level: int, reasons, latched: bool, reset_count: int) -> DiagnosticStatus:
        self.seq += 1
        m, kv = self.msg, self.values
        m.level, m.message = _DIAG[level], LEVEL_NAMES[level]
        kv[0].value = str(self.seq)
        kv[1].value = str(int(level))
        kv[2].value = ",".join(reasons)
        kv[3].value = "1" if latched else "0"
        kv[4].value = str(int(reset_count))
        return m

    def write_cdr(self, level: int, reasons, latched: bool, reset_count: int) -> bytes:
        """:meth:`write`'s message as its CDR bytes (plain CDR, little endian, exactly what
        :func:`orthosis_ros.ros.cdr.serialize_cdr` gives), for ``publish(bytes)``: about a
        tenth of the cost of converting the message to C on each publish. Shares the sequence
        with :meth:`write`."""
        self.seq += 1
        key = (level, tuple(reasons), bool(latched), int(reset_count))
        parts = self._parts.get(key)
        if parts is None:  # laid out once per state (the monitor's states are few)
            if len(self._parts) > 256:
                self._parts.clear()
            parts = self._parts[key] = self._layout(*key)
        head, tail = parts
        return head + _cdr_kv("seq", str(self.seq)) + tail

    def _layout(self, level: int, reasons: tuple, latched: bool, reset_count: int
                ) -> tuple[bytes, bytes]:
        """The CDR bytes before the ``seq`` key-value and after it, for this state (every
        key-value is padded to 4 bytes, so the parts join at any ``seq``)."""
        if self._head is None:
            m = self.msg
            self._head = _cdr_string(m.name) + _cdr_string(m.hardware_id)
            # the last string: no padding after it
            self._token = _cdr_kv("token", m.values[5].value)[:_cdr_end("token",
                                                                         m.values[5].value)]
        out = bytearray(b"\x00\x01\x00\x00")
        out.append(_DIAG_BYTE[level])
        out += b"\x00\x00\x00"  # the name's length is aligned to 4
        # name, message, hardware_id: the message sits between the two fixed strings
        name_len = struct.unpack_from("<I", self._head)[0]
        name_end = 4 + name_len + (-name_len % 4)
        out += self._head[:name_end]
        out += _cdr_string(LEVEL_NAMES[level])
        out += self._head[name_end:]
        out += _COUNT_6
        tail = bytearray(_cdr_kv("level", str(int(level))))
        tail += _cdr_kv("reasons", ",".join(reasons))
        tail += _cdr_kv("latched", "1" if latched else "0")
        tail += _cdr_kv("reset_count", str(int(reset_count)))
        tail += self._token
        return bytes(out), bytes(tail)


_DIAG_BYTE = tuple(int.from_bytes(d, "little") if isinstance(d, bytes) else int(d)
                   for d in _DIAG)
_COUNT_6 = struct.pack("<I", len(HEARTBEAT_KEYS))


def _cdr_string(text: str) -> bytes:
    """A CDR string at a 4-aligned position, padded so the next one is aligned too."""
    raw = text.encode("utf-8") + b"\x00"
    return struct.pack("<I", len(raw)) + raw + bytes(-len(raw) % 4)


def _cdr_kv(key: str, value: str) -> bytes:
    return _cdr_string(key) + _cdr_string(value)


def _cdr_end(key: str, value: str) -> int:
    """Length of :func:`_cdr_kv` without the padding after its value."""
    return len(_cdr_string(key)) + 4 + len(value.encode("utf-8")) + 1


def parse_heartbeat(msg: DiagnosticStatus) -> Heartbeat:
    """The heartbeat's fields; ValueError naming what is missing or malformed."""
    kv = {v.key: v.value for v in msg.values}
    missing = [k for k in HEARTBEAT_KEYS if k not in kv]
    if missing:
        raise ValueError(f"safety/state: no {', '.join(missing)} key-value")
    try:
        seq, level, reset_count = int(kv["seq"]), int(kv["level"]), int(kv["reset_count"])
    except ValueError:
        raise ValueError(f"safety/state: seq {kv['seq']!r}, level {kv['level']!r}, "
                         f"reset_count {kv['reset_count']!r} must be integers") from None
    if not 0 <= level < len(LEVEL_NAMES) or msg.message != LEVEL_NAMES[level]:
        raise ValueError(f"safety/state: level {level} and message {msg.message!r} disagree")
    reasons = tuple(r for r in kv["reasons"].split(",") if r)
    return Heartbeat(seq, level, reasons, kv["latched"] == "1", reset_count, kv["token"])


def state_text(msg: DiagnosticStatus) -> str:
    """``LEVEL:reason,...`` of a heartbeat (the bringup summary's and rerun's label)."""
    kv = {v.key: v.value for v in msg.values}
    return f"{msg.message}:{kv.get('reasons', '')}"
