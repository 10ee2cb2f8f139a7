"""rosbag2-compatible MCAP bag writer: :class:`BagWriter` over an own MCAP record writer
(byte for byte what ``mcap.writer.Writer`` writes with the same settings; tested)."""

from __future__ import annotations

from collections.abc import Sequence
import os
from pathlib import Path
import struct
import time
from typing import Any
import zlib

from ..ros.cdr import _split_type, message_definition, serialize_cdr, type_hash, type_name_of
from .mcap_format import (DEFAULT_QOS, MCAP_MAGIC, METADATA_VERSION, ROS_DISTRO, _INDEX_ENTRY, _MSG_HEAD, _MSG_HEAD_DTYPE, _OP_CHANNEL, _OP_CHUNK, _OP_DATA_END, _OP_FOOTER, _OP_HEADER, _OP_MESSAGE, _OP_SCHEMA, _REC, _Topic, _U16, _U32L, _U64, _prefixed, _qos_dict, _record, _string_map, _yaml_dump)

__all__ = ["BagWriter", "DEFAULT_QOS"]


class _McapWriter:
    """A chunked, zstd-compressed MCAP writer, byte for byte the file ``mcap.writer.Writer``
    writes with ``enable_crcs=True`` and every index but attachments (a test compares them).

    The open chunk is one ``bytearray`` and each channel's message index a ``bytearray`` of
    packed entries, so a message costs one ``struct.pack`` and two appends (``mcap``'s writer
    builds records field by field, ~10 us per message), and :meth:`add_block` writes
    fixed-size messages of one channel from a numpy array at once.
    """

    def __init__(self, stream: Any, chunk_size: int) -> None:
        self._stream = stream
        self._pos = 0
        self._chunk_size = chunk_size
        self._chunk = bytearray()
        self._chunk_messages = 0
        self._chunk_start = self._chunk_end = 0
        self._chunk_index: dict[int, bytearray] = {}  # channel -> packed (log time, offset)
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self._channel_counts: dict[int, int] = {}  # in order of each channel's first message
        self._message_count = 0
        self._start = self._end = 0
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._chunks = 0
        self._zstd = None  # zstandard.ZstdCompressor, made at the first chunk

    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._pos += len(data)

    def start(self, profile: str, library: str) -> None:
        self._write(MCAP_MAGIC + _record(_OP_HEADER, _prefixed(profile) + _prefixed(library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema_id = len(self._schemas) + 1
        rec = _record(_OP_SCHEMA, _U16.pack(schema_id) + _prefixed(name) + _prefixed(encoding)
                      + _U32L.pack(len(data)) + data)
        self._schemas.append(rec)
        self._chunk += rec
        self._maybe_finalize()
        return schema_id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str]) -> int:
        channel_id = len(self._channels) + 1
        rec = _record(_OP_CHANNEL, struct.pack("<HH", channel_id, schema_id) + _prefixed(topic)
                      + _prefixed(message_encoding) + _string_map(metadata))
        self._channels.append(rec)
        self._chunk += rec
        self._maybe_finalize()
        return channel_id

    def _note_times(self, first: int, last_min: int, last_max: int, count: int) -> None:
        """Statistics and chunk time range for ``count`` messages with log times in
        [last_min, last_max], the first of them at ``first``."""
        if self._message_count == 0:
            self._start = first
        self._start = min(self._start, last_min)
        self._end = max(self._end, last_max)
        if self._chunk_messages == 0:
            self._chunk_start = first
        self._chunk_start = min(self._chunk_start, last_min)
        self._chunk_end = max(self._chunk_end, last_max)
        self._message_count += count
        self._chunk_messages += count

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        chunk = self._chunk
        offset = len(chunk)
        chunk += _MSG_HEAD.pack(_OP_MESSAGE, 22 + len(data), channel_id, sequence, log_time,
                                publish_time)
        chunk += data
        index = self._chunk_index.get(channel_id)
        if index is None:
            index = self._chunk_index[channel_id] = bytearray()
        index += _INDEX_ENTRY.pack(log_time, offset)
        counts = self._channel_counts
        counts[channel_id] = counts.get(channel_id, 0) + 1
        if self._message_count == 0:
            self._start = log_time
        elif log_time < self._start:
            self._start = log_time
        if log_time > self._end:
            self._end = log_time
        if self._chunk_messages == 0:
            self._chunk_start = log_time
        elif log_time < self._chunk_start:
            self._chunk_start = log_time
        if log_time > self._chunk_end:
            self._chunk_end = log_time
        self._message_count += 1
        self._chunk_messages += 1
        if len(chunk) > self._chunk_size:
            self._finalize_chunk()

    def add_block(self, channel_id: int, log_time: Any, publish_time: Any, data: Any) -> None:
        """Messages of equal length on one channel: ``data`` (N, L) uint8, times (N,) int.

        The chunks close where :meth:`add_message` one message at a time would close them.
        """
        import numpy as np

        data = np.ascontiguousarray(data, dtype=np.uint8)
        n, size = data.shape
        log_time = np.asarray(log_time, dtype=np.uint64)
        publish_time = np.asarray(publish_time, dtype=np.uint64)
        if log_time.shape != (n,) or publish_time.shape != (n,):
            raise ValueError(f"{n} messages need ({n},) log and publish times")
        records = np.empty(n, dtype=np.dtype(_MSG_HEAD_DTYPE + [("data", "u1", (size,))]))
        records["op"], records["length"] = _OP_MESSAGE, 22 + size
        records["channel"], records["sequence"] = channel_id, 0
        records["log_time"], records["publish_time"], records["data"] = \
            log_time, publish_time, data
        record_size = records.dtype.itemsize
        entries = np.empty((n, 2), dtype="<u8")
        entries[:, 0] = log_time
        done = 0
        while done < n:
            # add_message closes the chunk after the first message that takes it past the size
            m = min(n - done, max(0, (self._chunk_size - len(self._chunk)) // record_size) + 1)
            part = slice(done, done + m)
            times = log_time[part]
            entries[part, 1] = len(self._chunk) + record_size * np.arange(m, dtype=np.uint64)
            self._chunk += records[part].tobytes()
            index = self._chunk_index.get(channel_id)
            if index is None:
                index = self._chunk_index[channel_id] = bytearray()
            index += entries[part].tobytes()
            self._channel_counts[channel_id] = self._channel_counts.get(channel_id, 0) + m
            self._note_times(int(times[0]), int(times.min()), int(times.max()), m)
            done += m
            if len(self._chunk) > self._chunk_size:
                self._finalize_chunk()

    def _maybe_finalize(self) -> None:
        if len(self._chunk) > self._chunk_size:
            self._finalize_chunk()

    def _finalize_chunk(self) -> None:
        import zstandard

        if self._chunk_messages == 0:
            return
        self._chunks += 1
        # the open chunk compressed and checked in place, one compression context for the
        # file's life, the record written as head and body: the same bytes without the ~1 MB
        # copies and the context (several MB) that a 500 Hz bringup allocated and freed every
        # second, which glibc kept as free heap (issue 15 item 11)
        raw = self._chunk
        if self._zstd is None:
            self._zstd = zstandard.ZstdCompressor()
        compressed = self._zstd.compress(raw)
        chunk_offset = self._pos
        head = (struct.pack("<QQQI", self._chunk_start, self._chunk_end, len(raw),
                            zlib.crc32(raw)) + _prefixed("zstd") + _U64.pack(len(compressed)))
        self._write(_REC.pack(_OP_CHUNK, len(head) + len(compressed)) + head)
        self._write(compressed)
        record_length = 9 + len(head) + len(compressed)
        index_start = self._pos
        offsets, indexes = [], []
        at = index_start
        for channel_id, entries in self._chunk_index.items():
            rec = _record(7, _U16.pack(channel_id) + _U32L.pack(len(entries)) + entries)
            offsets.append(_U16.pack(channel_id) + _U64.pack(at))
            indexes.append(rec)
            at += len(rec)
        index_bytes = b"".join(indexes)
        self._write(index_bytes)
        offsets_bytes = b"".join(offsets)
        self._chunk_indexes.append(_record(8, struct.pack(
            "<QQQQ", self._chunk_start, self._chunk_end, chunk_offset, record_length)
            + _U32L.pack(len(offsets_bytes)) + offsets_bytes + _U64.pack(len(index_bytes))
            + _prefixed("zstd") + _U64.pack(len(compressed)) + _U64.pack(len(raw))))
        self._chunk = bytearray()
        self._chunk_index = {}
        self._chunk_messages = 0
        self._chunk_start = self._chunk_end = 0

    def flush(self) -> None:
        self._finalize_chunk()
        self._stream.flush()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        offset = self._pos
        record = _record(12, _prefixed(name) + _string_map(data))
        self._write(record)
        self._metadata_indexes.append(_record(13, _U64.pack(offset) + _U64.pack(len(record))
                                              + _prefixed(name)))

    def finish(self) -> None:
        self._finalize_chunk()
        self._write(_record(_OP_DATA_END, _U32L.pack(0)))
        summary_start = self._pos
        counts = b"".join(_U16.pack(c) + _U64.pack(k) for c, k in self._channel_counts.items())
        statistics = _record(11, struct.pack(
            "<QHIIIIQQ", self._message_count, len(self._schemas), len(self._channels), 0,
            len(self._metadata_indexes), self._chunks, self._start, self._end)
            + _U32L.pack(len(counts)) + counts)
        groups = [(_OP_SCHEMA, self._schemas), (_OP_CHANNEL, self._channels),
                  (11, [statistics]), (8, self._chunk_indexes), (13, self._metadata_indexes)]
        summary, offsets, at = [], [], summary_start
        for opcode, records in groups:
            group = b"".join(records)
            offsets.append(_record(14, struct.pack("<BQQ", opcode, at, len(group))))
            summary.append(group)
            at += len(group)
        summary_offset_start = at
        summary_data = b"".join(summary + offsets)
        crc = zlib.crc32(summary_data)
        footer_head = struct.pack("<BQQQ", _OP_FOOTER, 20, summary_start, summary_offset_start)
        crc = zlib.crc32(footer_head, crc)
        self._write(summary_data + footer_head + _U32L.pack(crc) + MCAP_MAGIC)
        self._stream.flush()


# ---------------------------------------------------------------- writer

class BagWriter:
    """Write a rosbag2 (MCAP storage) bag folder; use as a context manager.

    Parameters
    ----------
    path : str or Path
        Bag folder to create (must not exist, or be empty); the file is ``<name>_0.mcap``.
    chunk_size_bytes : int
        Uncompressed chunk size at which a chunk is closed.
    flush_interval_s : float
        Longest wall time between flushes of the open chunk to the file (0: every message).
    fsync : bool
        Also ``os.fsync`` on each flush (survives power loss, not only a killed process).
    custom_data : dict of str to str, optional
        rosbag2 ``custom_data``.
    """

    def __init__(self, path: str | os.PathLike, *, chunk_size_bytes: int = 1 << 20,
                 flush_interval_s: float = 1.0, fsync: bool = False,
                 custom_data: dict[str, str] | None = None) -> None:
        if flush_interval_s < 0:
            raise ValueError(f"flush_interval_s must be >= 0, got {flush_interval_s}")
        if chunk_size_bytes <= 0:
            raise ValueError(f"chunk_size_bytes must be > 0, got {chunk_size_bytes}")
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise FileExistsError(f"bag folder {self.path} exists and is not empty")
        self.path.mkdir(parents=True, exist_ok=True)
        self.mcap_path = self.path / f"{self.path.name}_0.mcap"
        self._file = open(self.mcap_path, "wb")
        self._writer = _McapWriter(self._file, chunk_size_bytes)
        self._writer.start(profile="ros2", library="orthosis_ros bag")
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _Topic] = {}
        self._flush_interval_s = float(flush_interval_s)
        self._fsync = fsync
        self._last_flush = time.monotonic()
        self._custom_data = dict(custom_data or {})
        self.message_count = 0
        #: messages known to be in the file (flushed chunks)
        self.flushed_message_count = 0
        self._start_ns: int | None = None
        self._end_ns: int | None = None
        self.closed = False

    # -- topics
    def add_topic(self, topic: str, type_name: str, qos_profiles: Sequence[Any] | None = None,
                  *, definition: str | None = None, topic_type_hash: str | None = None) -> None:
        """Declare ``topic`` of ``pkg/msg/Type``; idempotent for the same type."""
        self._check_open()
        _split_type(type_name)
        if topic in self._topics:
            if self._topics[topic].type_name != type_name:
                raise ValueError(f"topic {topic} already has type {self._topics[topic].type_name}, "
                                 f"not {type_name}")
            return
        if type_name not in self._schemas:
            text = message_definition(type_name) if definition is None else definition
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding="ros2msg", data=text.encode("utf-8"))
        qos = [_qos_dict(q) for q in (qos_profiles if qos_profiles is not None else [DEFAULT_QOS])]
        digest = type_hash(type_name) if topic_type_hash is None else topic_type_hash
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schemas[type_name],
            metadata={"offered_qos_profiles": _yaml_dump(qos), "topic_type_hash": digest})
        self._topics[topic] = _Topic(topic, type_name, channel_id, qos, digest)

    # -- messages
    def write(self, topic: str, msg: Any, log_time_ns: int | None = None,
              publish_time_ns: int | None = None) -> None:
        """Serialise and write ``msg``; the topic is declared from its type if needed."""
        if topic not in self._topics:
            self.add_topic(topic, type_name_of(msg))
        self.write_cdr(topic, serialize_cdr(msg), log_time_ns, publish_time_ns)

    def write_cdr(self, topic: str, data: bytes, log_time_ns: int | None = None,
                  publish_time_ns: int | None = None, sequence: int = 0) -> None:
        """Write already-serialised CDR ``data`` on a declared ``topic``."""
        self._check_open()
        entry = self._topics.get(topic)
        if entry is None:
            raise ValueError(f"topic {topic} was not declared with add_topic")
        log_ns = time.time_ns() if log_time_ns is None else int(log_time_ns)
        if log_ns < 0:
            raise ValueError(f"log_time_ns must be >= 0, got {log_ns}")
        pub_ns = log_ns if publish_time_ns is None else int(publish_time_ns)
        self._writer.add_message(entry.channel_id, log_ns, data, pub_ns, sequence)
        entry.count += 1
        self.message_count += 1
        if self._start_ns is None:
            self._start_ns = self._end_ns = log_ns
        elif log_ns < self._start_ns:
            self._start_ns = log_ns
        elif log_ns > self._end_ns:
            self._end_ns = log_ns
        if time.monotonic() - self._last_flush >= self._flush_interval_s:
            self.flush()

    def write_cdr_block(self, topic: str, data: Any, log_time_ns: Any,
                        publish_time_ns: Any = None) -> None:
        """Write N messages of equal CDR length on a declared ``topic`` at once.

        ``data`` is an (N, L) uint8 array (row k: message k's CDR bytes), ``log_time_ns`` and
        ``publish_time_ns`` (default: the log times) (N,) integers. The file is the one N
        :meth:`write_cdr` calls would write; the flush interval is checked once, after.
        """
        import numpy as np

        self._check_open()
        entry = self._topics.get(topic)
        if entry is None:
            raise ValueError(f"topic {topic} was not declared with add_topic")
        data = np.asarray(data)
        if data.ndim != 2 or data.dtype != np.uint8:
            raise ValueError(f"data must be an (N, L) uint8 array, got {data.dtype} {data.shape}")
        log_ns = np.asarray(log_time_ns)
        if log_ns.shape != data.shape[:1] or log_ns.dtype.kind not in "iu":
            raise ValueError(f"log_time_ns must be ({data.shape[0]},) integers, "
                             f"got {log_ns.dtype} {log_ns.shape}")
        if data.shape[0] == 0:
            return
        if log_ns.min() < 0:
            raise ValueError(f"log_time_ns must be >= 0, got {log_ns.min()}")
        pub_ns = log_ns if publish_time_ns is None else np.asarray(publish_time_ns)
        if pub_ns.shape != log_ns.shape or pub_ns.dtype.kind not in "iu" or pub_ns.min() < 0:
            raise ValueError(f"publish_time_ns must be ({data.shape[0]},) integers >= 0")
        self._writer.add_block(entry.channel_id, log_ns, pub_ns, data)
        n = data.shape[0]
        entry.count += n
        self.message_count += n
        lo, hi = int(log_ns.min()), int(log_ns.max())
        self._start_ns = lo if self._start_ns is None else min(self._start_ns, lo)
        self._end_ns = hi if self._end_ns is None else max(self._end_ns, hi)
        if time.monotonic() - self._last_flush >= self._flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and push it to the file."""
        self._check_open()
        self._writer.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self.flushed_message_count = self.message_count
        self._last_flush = time.monotonic()

    # -- metadata and close
    def metadata(self) -> dict[str, Any]:
        """The rosbag2 bag metadata (the mapping under ``rosbag2_bagfile_information``)."""
        start = self._start_ns or 0
        duration = (self._end_ns - self._start_ns) if self._start_ns is not None else 0
        name = self.mcap_path.name
        return {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self.message_count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.name,
                        "type": t.type_name,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": t.qos,
                        "type_description_hash": t.type_hash,
                    },
                    "message_count": t.count,
                }
                for t in self._topics.values()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [name],
            "files": [{
                "path": name,
                "starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": duration},
                "message_count": self.message_count,
            }],
            "custom_data": dict(self._custom_data),
            "ros_distro": ROS_DISTRO,
        }

    def close(self) -> None:
        """Write the ``rosbag2`` metadata record, the MCAP summary and ``metadata.yaml``."""
        if self.closed:
            return
        info = self.metadata()
        self._writer.add_metadata("rosbag2", {"serialized_metadata": _yaml_dump(info)})
        self._writer.finish()
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self._file.close()
        self.flushed_message_count = self.message_count
        self.closed = True
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(_yaml_dump({"rosbag2_bagfile_information": info}), encoding="utf-8")
        tmp.replace(self.path / "metadata.yaml")

    def _check_open(self) -> None:
        if self.closed:
            raise ValueError(f"bag {self.path} is closed")

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
