"""ROS 2 message types on the wire: type names, full ``.msg`` definitions, RIHS01 type hashes, and
exact CDR serialization (XCDR1, plain CDR as rmw_fastrtps_cpp writes it).

rclpy's ``serialize_message`` with rmw_fastrtps_cpp returns a buffer sized by Fast-DDS's
*estimate*, so it can end in uninitialised bytes; :func:`cdr_size` walks the message and gives the
real length, and :func:`serialize_cdr` returns exactly those bytes with every alignment gap zeroed.
Used by the recorder and bags (:mod:`orthosis_ros.recording`) and by nodes that serialize once at
start-up.
"""

from __future__ import annotations

import importlib
import json
import os
from pathlib import Path
import re
import struct
import sys
from typing import Any

__all__ = ["cdr_length", "cdr_size", "message_class", "message_definition", "serialize_cdr", "type_hash",
           "type_name_of"]


# ---------------------------------------------------------------- types, definitions, hashes

def _split_type(type_name: str) -> tuple[str, str, str]:
    parts = type_name.split("/")
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise ValueError(f"type_name {type_name!r} is not 'pkg/msg/Type' (or 'pkg/Type')")


def type_name_of(msg_or_class: Any) -> str:
    """``pkg/msg/Type`` of an rclpy message instance or class."""
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    parts = cls.__module__.split(".")
    if len(parts) < 2:
        raise ValueError(f"{cls!r} is not a generated ROS message class")
    return f"{parts[0]}/{parts[1]}/{cls.__name__}"


def message_class(type_name: str) -> type:
    """The rclpy class of ``pkg/msg/Type``; ``ImportError`` when not installed."""
    pkg, ns, name = _split_type(type_name)
    module = importlib.import_module(f"{pkg}.{ns}")
    try:
        return getattr(module, name)
    except AttributeError:
        raise ImportError(f"{pkg}.{ns} has no type {name}") from None


def _share_dir(package: str) -> Path:
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory(package))
    except Exception:  # no AMENT_PREFIX_PATH, or package not indexed: look in this prefix
        for prefix in dict.fromkeys([sys.prefix, os.path.dirname(os.path.dirname(sys.executable))]):
            candidate = Path(prefix) / "share" / package
            if candidate.is_dir():
                return candidate
    raise FileNotFoundError(f"no share directory for package {package!r}")


_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string"})
_DELIMITER = "=" * 80 + "\n"
_definition_cache: dict[str, str] = {}
_hash_cache: dict[str, str] = {}


def _msg_text(type_name: str) -> str:
    pkg, ns, name = _split_type(type_name)
    path = _share_dir(pkg) / ns / f"{name}.msg"
    return path.read_text(encoding="utf-8")


def _msg_dependencies(text: str, package: str) -> list[str]:
    # Same regex and ordering (std::set) as rosbag2_cpp's parse_msg_dependencies.
    deps = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        deps.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return sorted(deps)


def message_definition(type_name: str) -> str:
    """Full ``ros2msg`` text of ``type_name`` with its dependencies, laid out as rosbag2 does."""
    if type_name in _definition_cache:
        return _definition_cache[type_name]
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise ValueError(f"message definition of {type_name} nests too deep")
        text = _msg_text(name)
        result = text
        for dep in _msg_dependencies(text, _split_type(name)[0]):
            if dep not in seen:
                seen.add(dep)
                result += "\n" + _DELIMITER + f"MSG: {dep}\n" + append(dep, depth - 1)
        return result

    full = append(type_name, 50)
    _definition_cache[type_name] = full
    return full


def type_hash(type_name: str) -> str:
    """``RIHS01_...`` hash of ``type_name`` from the package's type description JSON, or ``""``."""
    if type_name not in _hash_cache:
        digest = ""
        try:
            pkg, ns, name = _split_type(type_name)
            data = json.loads((_share_dir(pkg) / ns / f"{name}.json").read_text("utf-8"))
            full = f"{pkg}/{ns}/{name}"
            digest = next(h["hash_string"] for h in data["type_hashes"] if h["type_name"] == full)
        except (OSError, ValueError, KeyError, StopIteration):
            pass
        _hash_cache[type_name] = digest
    return _hash_cache[type_name]


# ---------------------------------------------------------------- exact CDR length

_PRIMITIVE_SIZE = {
    "boolean": 1, "octet": 1, "byte": 1, "char": 1, "int8": 1, "uint8": 1,
    "int16": 2, "uint16": 2, "wchar": 2, "int32": 4, "uint32": 4, "float": 4,
    "int64": 8, "uint64": 8, "double": 8, "long double": 16,
}
_ARRAY = re.compile(r"^(.*)\[(\d+)\]$")
_SEQUENCE = re.compile(r"^sequence<(.+?)(?:,\s*\d+)?>$")
_BOUNDED_STRING = re.compile(r"^(w?string)<\d+>$")


_K_PRIM, _K_STR, _K_WSTR, _K_PRIM_SEQ, _K_PRIM_ARR, _K_STR_SEQ, _K_STRUCT, _K_STRUCT_SEQ = range(8)


def _field_kind(field_type: str) -> tuple[int, int, int]:
    """(kind, element size, element alignment) of an rclpy field type string."""
    bounded = _BOUNDED_STRING.match(field_type)
    if bounded:
        field_type = bounded.group(1)
    if field_type in _PRIMITIVE_SIZE:
        size = _PRIMITIVE_SIZE[field_type]
        return _K_PRIM, size, min(size, 8)
    if field_type == "string":
        return _K_STR, 1, 4
    if field_type == "wstring":  # Fast-CDR: uint32 length, then 4 bytes per character
        return _K_WSTR, 4, 4
    sequence = _SEQUENCE.match(field_type)
    array = None if sequence else _ARRAY.match(field_type)
    if not (sequence or array):
        return _K_STRUCT, 0, 1
    element_kind, size, align = _field_kind((sequence or array).group(1))
    if element_kind == _K_PRIM:
        return (_K_PRIM_SEQ if sequence else _K_PRIM_ARR), size, align
    if element_kind in (_K_STR, _K_WSTR):
        # size 1: UTF-8 bytes + NUL; size 4: wide characters, no NUL
        return _K_STR_SEQ, size, 1 if sequence else 0
    return _K_STRUCT_SEQ, 0, 1 if sequence else 0


_walkers: dict[tuple[type, bool], Any] = {}


def _nested_class(field_type: str) -> type:
    sequence = _SEQUENCE.match(field_type)
    array = None if sequence else _ARRAY.match(field_type)
    return message_class((sequence or array).group(1) if (sequence or array) else field_type)


def _walker(cls: type, record: bool = False):
    """A generated function ``(msg, pos, pads) -> pos`` giving the position after ``msg``
    serialised as XCDR1 from ``pos`` (relative to the data start). With ``record``, each
    alignment gap goes into the list ``pads`` as (position, length); else ``pads`` is unused.
    Generated once per type, with every field's rule inlined, because recording calls it for
    every message."""
    walker = _walkers.get((cls, record))
    if walker is not None:
        return walker
    fields = list(cls.get_fields_and_field_types().items())
    lines = ["def walk(m, pos, pads):"]
    env: dict[str, Any] = {}

    def align(n: int, indent: str) -> None:
        if n > 1:
            lines.extend([f"{indent}gap = -pos & {n - 1}", f"{indent}if gap:"])
            if record:
                lines.append(f"{indent}    pads.append((pos, gap))")
            lines.append(f"{indent}    pos += gap")

    if not fields:  # rosidl gives empty structs one uint8 member
        lines.append("    return pos + 1")
    for index, (name, field_type) in enumerate(fields):
        kind, size, elem_align = _field_kind(field_type)
        value = f"m.{name}"
        if kind == _K_PRIM:
            align(elem_align, "    ")
            lines.append(f"    pos += {size}")
        elif kind in (_K_STR, _K_WSTR):
            align(4, "    ")
            lines.append(f"    pos += 5 + len({value}.encode('utf-8'))" if kind == _K_STR
                         else f"    pos += 4 + 4 * len({value})")
        elif kind == _K_STRUCT:
            # ROS types never nest in themselves
            env[f"w{index}"] = _walker(_nested_class(field_type), record)
            lines.append(f"    pos = w{index}({value}, pos, pads)")
        else:
            is_sequence = kind == _K_PRIM_SEQ or elem_align == 1
            if is_sequence:
                align(4, "    ")
                lines.append("    pos += 4")
            if kind in (_K_PRIM_SEQ, _K_PRIM_ARR):
                lines.append(f"    n = len({value})")
                lines.append("    if n:")
                align(min(size, 8), "        ")
                lines.append(f"        pos += {size} * n")
            elif kind == _K_STR_SEQ:
                lines.append(f"    for s in {value}:")
                align(4, "        ")
                lines.append("        pos += 5 + len(s.encode('utf-8'))" if size == 1
                             else "        pos += 4 + 4 * len(s)")
            else:
                env[f"w{index}"] = _walker(_nested_class(field_type), record)
                lines.append(f"    for s in {value}:")
                lines.append(f"        pos = w{index}(s, pos, pads)")
    if fields:
        lines.append("    return pos")
    exec("\n".join(lines), env)  # noqa: S102 - source built above from the type's own fields
    walker = env["walk"]
    _walkers[(cls, record)] = walker
    return walker


def cdr_size(msg: Any) -> int:
    """Length in bytes of ``msg`` as XCDR1 little-endian CDR, the 4-byte header included."""
    return 4 + _walker(type(msg))(msg, 0, None)


_byte_walkers: dict[type, Any] = {}


def _byte_walker(cls: type):
    """A generated function ``(buf, pos, u32) -> pos``: the position after a ``cls`` whose CDR
    starts at ``pos`` (relative to the data start, after the 4-byte header) in ``buf``, read
    from the bytes alone: the same rules as :func:`_walker`, with every string and sequence
    length read where the message object's ``len`` was taken (``u32(buf, offset)`` unpacks one
    uint32 in the buffer's byte order). No message is built."""
    walker = _byte_walkers.get(cls)
    if walker is not None:
        return walker
    fields = list(cls.get_fields_and_field_types().items())
    lines = ["def walk(b, pos, u32):"]
    env: dict[str, Any] = {}

    def align(n: int, indent: str) -> None:
        if n > 1:
            lines.append(f"{indent}pos += -pos & {n - 1}")

    def string(size: int, indent: str) -> None:
        align(4, indent)
        lines.append(f"{indent}pos += 4 + {'' if size == 1 else '4 * '}u32(b, 4 + pos)[0]")

    if not fields:  # rosidl gives empty structs one uint8 member
        lines.append("    return pos + 1")
    for index, (_name, field_type) in enumerate(fields):
        kind, size, elem_align = _field_kind(field_type)
        array = _ARRAY.match(field_type)
        count = int(array.group(2)) if array and not _SEQUENCE.match(field_type) else None
        if kind == _K_PRIM:
            align(elem_align, "    ")
            lines.append(f"    pos += {size}")
        elif kind in (_K_STR, _K_WSTR):
            string(1 if kind == _K_STR else 4, "    ")
        elif kind == _K_STRUCT:
            env[f"w{index}"] = _byte_walker(_nested_class(field_type))
            lines.append(f"    pos = w{index}(b, pos, u32)")
        else:
            if count is None:  # a sequence: its uint32 length first
                align(4, "    ")
                lines.append("    n = u32(b, 4 + pos)[0]")
                lines.append("    pos += 4")
            else:
                lines.append(f"    n = {count}")
            if kind in (_K_PRIM_SEQ, _K_PRIM_ARR):
                lines.append("    if n:")
                align(min(size, 8), "        ")
                lines.append(f"        pos += {size} * n")
            elif kind == _K_STR_SEQ:
                lines.append("    for _ in range(n):")
                string(size, "        ")
            else:
                env[f"w{index}"] = _byte_walker(_nested_class(field_type))
                lines.append("    for _ in range(n):")
                lines.append(f"        pos = w{index}(b, pos, u32)")
    if fields:
        lines.append("    return pos")
    exec("\n".join(lines), env)  # noqa: S102 - source built above from the type's own fields
    walker = env["walk"]
    _byte_walkers[cls] = walker
    return walker


_U32 = {0: struct.Struct(">I").unpack_from, 1: struct.Struct("<I").unpack_from}


def cdr_length(data: bytes, cls: type) -> int:
    """Length in bytes of the ``cls`` message whose serialized form (4-byte XCDR1 header
    included) starts ``data``, read from the bytes without deserializing them: what
    :func:`cdr_size` of the deserialized message gives, at a fraction of the cost (the
    recorder calls it for every message that may carry undeclared trailing bytes).

    Raises
    ------
    ValueError
        ``data`` is shorter than the message it starts with, or not CDR (the header's
        representation identifier is not plain CDR, big or little endian).
    """
    if len(data) < 4 or data[0] != 0 or data[1] not in _U32:
        raise ValueError(f"not plain CDR: header {bytes(data[:4]).hex()}")
    try:
        n = 4 + _byte_walker(cls)(data, 0, _U32[data[1]])
    except struct.error:
        raise ValueError(f"{len(data)} B end inside a {type_name_of(cls)}") from None
    if n > len(data):
        raise ValueError(f"{len(data)} B end inside a {type_name_of(cls)} of {n} B")
    return n


_serialize_message = None
#: (CDR size, alignment gaps) -> int with the gaps' bits clear: one AND zeroes them all
_pad_masks: dict[tuple[int, tuple[tuple[int, int], ...]], int] = {}


def _pad_mask(size: int, pads: tuple[tuple[int, int], ...]) -> int:
    mask = _pad_masks.get((size, pads))
    if mask is None:
        keep = bytearray(b"\xff") * size
        for pos, gap in pads:
            keep[4 + pos:4 + pos + gap] = bytes(gap)
        mask = int.from_bytes(keep, "little")
        if len(_pad_masks) >= 4096:  # layouts of strings of many lengths: bound the cache
            _pad_masks.clear()
        _pad_masks[(size, pads)] = mask
    return mask


def serialize_cdr(msg: Any) -> bytes:
    """Exactly the CDR bytes of ``msg``: rclpy's buffer cut to its CDR length.

    Fast-DDS leaves alignment padding uninitialised too; it is zeroed here, so the same message
    always gives the same bytes (and no stale memory goes into a bag).
    """
    global _serialize_message
    if _serialize_message is None:
        from rclpy.serialization import serialize_message

        _serialize_message = serialize_message
    data = _serialize_message(msg)
    pads: list[tuple[int, int]] = []
    walker = _walkers.get((type(msg), True)) or _walker(type(msg), True)
    size = 4 + walker(msg, 0, pads)
    if size > len(data):
        raise ValueError(
            f"computed CDR size {size} B of {type_name_of(msg)} exceeds rclpy's {len(data)} B")
    if not pads:
        return data if size == len(data) else data[:size]
    # one big-int AND instead of a slice assignment per gap (~0.2 us each)
    mask = _pad_mask(size, tuple(pads))
    return (int.from_bytes(data[:size], "little") & mask).to_bytes(size, "little")
