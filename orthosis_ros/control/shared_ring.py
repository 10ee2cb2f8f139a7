"""The control loop's observation ring in shared memory: the loop writes, another process
publishes (issue 13, item 2).

In one process the loop thread and the publisher share one interpreter lock. Measured here at
1 kHz (2 cores, idle): the loop thread alone held tick-start jitter p99 at 276 us and
tick-to-command p99 at 76 us, but with the publisher thread serialising and sending the nine
per-tick topics beside it (0.31 of a core) they were 2.0 ms and 0.8 ms, and 12 % of the periods
were missed against the bare sleep loop's 0.5 %. So the rows go through a file mapped by both
processes, and the process that publishes them (:mod:`orthosis_ros.nodes.loop_observer`) takes
no lock the loop needs.

Layout of the file (every field little-endian, 8-byte aligned): a header of
:data:`HEADER_SLOTS` int64, then ``capacity x width`` float64 (the row), then ``capacity x
len(int_cols)`` int64 (the row's integer columns exactly: stamps in ns do not fit a double).
One writer, one reader, no lock:

- the writer stores the row in slot ``head % capacity``, then the new ``head`` (an aligned
  8-byte store; on x86-64, which keeps stores in order, the reader that sees the new ``head``
  sees the row);
- the reader copies rows ``tail .. head``, then reads ``head`` again: a slot the writer may
  have reused while it was copied (``head`` moved past ``slot + capacity``) is discarded and
  counted as overwritten, never published torn;
- the reader's counters (``tail``, overwritten, decimated) and the subscriber counts it sees
  go back into the header, so the writer's process can report them.

Same semantics as :class:`orthosis_ros.control.loop.ObservationRing` of ``capacity - 1`` rows
(one slot is the writer's: it may be writing the next row there): a reader more than that
behind loses the oldest; more than ``decimate_above`` behind, it takes every other row until
it has caught up.
"""

from __future__ import annotations

import os
import struct

import numpy as np

__all__ = ["SharedObservationRing", "HEADER_SLOTS", "MAGIC"]

#: first header slot: marks a file of this layout (and its version)
MAGIC = 0x4F52_5448_4F52_0001
#: header slots: magic, capacity, width, head, tail, overwritten, decimated, closed, reader pid,
#: reader heartbeat (monotonic ns), rows skipped at the reader's start, then subscriber counts
#: of up to 21 topics
HEADER_SLOTS = 32
_MAGIC, _CAP, _WIDTH, _HEAD, _TAIL, _OVER, _DECIM, _CLOSED, _RPID, _RBEAT, _SKIP = range(11)
_COUNTS = 11
MAX_TOPICS = HEADER_SLOTS - _COUNTS


class SharedObservationRing:
    """Rows of ``width`` float64 (and their ``int_cols`` exactly as int64) in a file both
    processes map.

    Parameters
    ----------
    path : str
        The file (a tmpfs such as ``/dev/shm`` keeps it in memory).
    capacity, width : int
        Rows kept, and columns of a row; needed to create, read from the file to attach.
    int_cols : sequence of int
        Columns carried exactly as int64 as well (their float copy is ignored on reading).
    create : bool
        Make the file (the writer; it owns and removes it) or attach to it (the reader).
    decimate_above : int, optional
        Rows behind above which the reader takes every other row (default ``capacity // 2``).
    """

    def __init__(self, path: str, capacity: int | None = None, width: int | None = None,
                 int_cols=(), create: bool = False, decimate_above: int | None = None) -> None:
        self.path, self.int_cols = path, tuple(int(c) for c in int_cols)
        n_int = len(self.int_cols)
        if create:
            if capacity is None or width is None or capacity < 2 or width < 1:
                raise ValueError(f"capacity >= 2 and width >= 1 needed, got {capacity!r}, "
                                 f"{width!r}")
            size = 8 * (HEADER_SLOTS + capacity * (width + n_int))
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
            try:
                os.ftruncate(fd, size)
            finally:
                os.close(fd)
            mm = np.memmap(path, dtype=np.int64, mode="r+", shape=(size // 8,))
            mm[:HEADER_SLOTS] = 0
            mm[_CAP], mm[_WIDTH] = capacity, width
            mm[_MAGIC] = MAGIC  # last: a reader that sees it sees the sizes
        else:
            mm = np.memmap(path, dtype=np.int64, mode="r+")
            if mm.size < HEADER_SLOTS or int(mm[_MAGIC]) != MAGIC:
                raise ValueError(f"{path}: not an observation ring (or another version)")
            capacity, width = int(mm[_CAP]), int(mm[_WIDTH])
            if mm.size != HEADER_SLOTS + capacity * (width + n_int):
                raise ValueError(f"{path}: {mm.size * 8} bytes, not a ring of {capacity} rows "
                                 f"of {width} + {n_int} columns")
        self.capacity, self.width, self.owner = int(capacity), int(width), bool(create)
        self._mm = mm
        self.hdr = mm[:HEADER_SLOTS]
        body = mm[HEADER_SLOTS:HEADER_SLOTS + self.capacity * self.width]
        self.rows = body.view(np.float64).reshape(self.capacity, self.width)
        self.ints = mm[HEADER_SLOTS + self.capacity * self.width:].reshape(self.capacity, n_int)
        self.decimate_above = self.capacity // 2 if decimate_above is None else decimate_above
        self._head = int(self.hdr[_HEAD])  # the writer's own copy of head
        # the writer's path: the row and its integer columns packed straight into the
        # mapping (one call each; a numpy assignment from a tuple of 69 numbers cost about
        # 17 us of a 1 kHz tick in situ). Native formats ('@'): each value is stored whole
        # (memcpy of the converted value); the standard-size ones ('<') store byte by byte
        self._buf = memoryview(mm).cast("B")
        self._row_struct = struct.Struct(f"@{self.width}d")
        self._int_struct = struct.Struct(f"@{n_int}q")
        self._row0 = 8 * HEADER_SLOTS
        self._int0 = 8 * (HEADER_SLOTS + self.capacity * self.width)

    # the writer -------------------------------------------------------------------------
    def put(self, row) -> None:
        """Store ``row`` (a sequence of ``width`` numbers) and publish it to the reader."""
        head = self._head
        i = head % self.capacity
        buf = self._buf
        self._row_struct.pack_into(buf, self._row0 + 8 * self.width * i, *row)
        cols = self.int_cols
        if cols:
            ints = [row[c] for c in cols]
            try:
                self._int_struct.pack_into(buf, self._int0 + 8 * len(cols) * i, *ints)
            except struct.error:  # not integers (floats): numpy converts them, as before
                self.ints[i] = ints
        self._head = head + 1
        # last, one aligned 8-byte store (numpy's): the reader that sees it sees the row.
        # Never struct's '<q', which writes the eight bytes one at a time: a reader then
        # saw head 0 for a moment, and kept rows it should have dropped as torn
        self.hdr[_HEAD] = head + 1

    def close(self) -> None:
        """The writer's: no more rows (the reader exits once it has taken the rest)."""
        self.hdr[_CLOSED] = 1

    @property
    def head(self) -> int:
        return int(self.hdr[_HEAD])

    @property
    def tail(self) -> int:
        return int(self.hdr[_TAIL])

    @property
    def overwritten(self) -> int:
        return int(self.hdr[_OVER])

    @property
    def decimated(self) -> int:
        return int(self.hdr[_DECIM])

    @property
    def dropped(self) -> int:
        """Rows never published: overwritten plus decimated."""
        return self.overwritten + self.decimated

    @property
    def closed(self) -> bool:
        return bool(self.hdr[_CLOSED])

    # the reader -------------------------------------------------------------------------
    def take(self, limit: int | None = None) -> list[list]:
        """The rows to publish now, oldest first (at most ``limit``), each a list with its
        integer columns as Python ints."""
        hdr, cap = self.hdr, self.capacity
        keep = cap - 1  # the slot of row ``head`` may be being written
        head, tail = int(hdr[_HEAD]), int(hdr[_TAIL])
        over = 0
        if head - tail > keep:  # lapped: the oldest rows are gone
            over = head - tail - keep
            tail = head - keep
        behind = head - tail
        step = 2 if behind > self.decimate_above else 1
        n = behind if limit is None else min(behind, limit * step)
        idx = np.arange(tail, tail + n, step)
        slots = idx % cap
        rows = self.rows[slots].tolist()
        ints = self.ints[slots].tolist() if self.int_cols else None
        # a slot the writer reached while it was copied (row j's slot is rewritten while row
        # j + capacity is put, before head passes it) is dropped, never published torn
        oldest_safe = int(hdr[_HEAD]) - keep
        first = int(np.searchsorted(idx, oldest_safe, side="left")) if oldest_safe > tail \
            else 0
        out = rows[first:]
        if ints is not None:
            cols = self.int_cols
            for r, iv in zip(out, ints[first:]):
                for c, v in zip(cols, iv):
                    r[c] = v
        hdr[_DECIM] += n - len(idx)
        hdr[_OVER] += over + first
        hdr[_TAIL] = tail + n
        return out

    def skip_backlog(self) -> int:
        """The reader's, at its start: give up the rows written before it (counted in
        :attr:`skipped`, not as lost); returns how many."""
        head, tail = int(self.hdr[_HEAD]), int(self.hdr[_TAIL])
        self.hdr[_SKIP] += head - tail
        self.hdr[_TAIL] = head
        return head - tail

    @property
    def skipped(self) -> int:
        """Rows written before the reader started (never sent: nobody could receive them)."""
        return int(self.hdr[_SKIP])

    def reader_alive(self, pid: int, beat_ns: int) -> None:
        """The reader's: its pid and a heartbeat (monotonic ns), for the writer's reports."""
        self.hdr[_RPID], self.hdr[_RBEAT] = pid, beat_ns

    @property
    def reader_beat_ns(self) -> int:
        return int(self.hdr[_RBEAT])

    def set_counts(self, counts) -> None:
        """The reader's: matched subscriptions of each of its topics (at most
        :data:`MAX_TOPICS`), in an order both sides know."""
        counts = list(counts)[:MAX_TOPICS]
        self.hdr[_COUNTS:_COUNTS + len(counts)] = counts

    def counts(self, n: int) -> list[int]:
        """The first ``n`` topics' matched subscriptions the reader last saw."""
        return [int(x) for x in self.hdr[_COUNTS:_COUNTS + min(n, MAX_TOPICS)]]

    def unlink(self) -> None:
        """The owner's: remove the file (both processes' mappings stay valid until closed)."""
        if self.owner:
            try:
                os.unlink(self.path)
            except FileNotFoundError:
                pass
