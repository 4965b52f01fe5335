"""A ULog writer and reader, written from PX4's published ULog file format spec.

ULog is PX4's flight-log format; pyulog, PlotJuggler and Flight Review open it. We write it
directly (no pyulog at run time) and read it back with our own parser (``read_ulog``), so that
plot and replay work without extras. Only what the spec defines is used:

    header   : b"ULog\\x01\\x12\\x35" + version (1 byte, 1) + start timestamp (uint64, us)
    messages : uint16 msg_size (payload bytes) + uint8 msg_type + payload, little endian
    'B' flag bits (first message): compat[8], incompat[8], appended_offsets uint64[3]
    'F' format      "name:type field;type field;..." (the first field is uint64_t timestamp)
    'I' info        uint8 key_len, key "type name", value
    'M' info multi  uint8 is_continued, uint8 key_len, key, value
    'P' parameter   as 'I', type int32_t or float
    'A' add logged  uint8 multi_id, uint16 msg_id, name
    'D' data        uint16 msg_id, the packed fields (no padding: we pack with '<')
    'L' logged str  uint8 log_level (ASCII '0'..'7'), uint64 timestamp, text
    'C' tagged str  uint8 log_level, uint16 tag, uint64 timestamp, text
    'S' sync        8 magic bytes, lets a reader resynchronise after corruption
    'O' dropout     uint16 duration_ms (data was lost here)

The definitions section (B, I, M, P, F) comes first; the data section starts with the first
'A', 'L' or 'C' message. Formats must therefore all be written before the first topic is
added, which ``ULogWriter`` enforces.
"""

from __future__ import annotations

import os
import re
import struct
from dataclasses import dataclass, field
from typing import Any, BinaryIO

import numpy as np

MAGIC = b"ULog\x01\x12\x35"
VERSION = 1
SYNC_MAGIC = bytes((0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12))

# log levels of 'L' / 'C' messages (same as syslog / the Linux kernel), stored as ASCII digits
LEVELS = {"emerg": 0, "alert": 1, "crit": 2, "error": 3, "warning": 4, "notice": 5, "info": 6, "debug": 7}
LEVEL_NAMES = {v: k for k, v in LEVELS.items()}

# ULog base type -> (struct code, size, numpy dtype)
TYPES: dict[str, tuple[str, int, str]] = {
    "int8_t": ("b", 1, "<i1"),
    "uint8_t": ("B", 1, "<u1"),
    "int16_t": ("h", 2, "<i2"),
    "uint16_t": ("H", 2, "<u2"),
    "int32_t": ("i", 4, "<i4"),
    "uint32_t": ("I", 4, "<u4"),
    "int64_t": ("q", 8, "<i8"),
    "uint64_t": ("Q", 8, "<u8"),
    "float": ("f", 4, "<f4"),
    "double": ("d", 8, "<f8"),
    "bool": ("?", 1, "<u1"),
    "char": ("c", 1, "S1"),
}

_FIELD_RE = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")
_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class ULogError(ValueError):
    """A ULog file is corrupt, truncated or not a ULog at all. Names the file and offset."""

    def __init__(self, path: str, offset: int, reason: str, truncated: bool = False) -> None:
        self.path = path
        self.offset = offset
        self.reason = reason
        self.truncated = truncated
        super().__init__(f"{path}: offset {offset}: {reason}" if offset >= 0 else f"{path}: {reason}")


# --------------------------------------------------------------------------------------------
# Formats


@dataclass(frozen=True)
class Field:
    type: str  # ULog base type, e.g. "double"
    name: str
    count: int = 1  # array length; 1 with array=False is a scalar
    array: bool = False

    @property
    def ulog(self) -> str:
        return f"{self.type}[{self.count}] {self.name}" if self.array else f"{self.type} {self.name}"


def parse_field(text: str) -> Field:
    """'double[3] pos_ned' -> Field. Raises ValueError naming the bad text."""
    try:
        type_part, name = text.strip().split(" ")
    except ValueError:
        raise ValueError(f"bad field {text!r}: expected 'type name'") from None
    m = _FIELD_RE.match(type_part)
    if not m or m.group(1) not in TYPES:
        raise ValueError(f"bad field {text!r}: unknown type {type_part!r}")
    if not _NAME_RE.match(name):
        raise ValueError(f"bad field {text!r}: bad name {name!r}")
    if m.group(2) is None:
        return Field(m.group(1), name)
    count = int(m.group(2))
    if count < 1:
        raise ValueError(f"bad field {text!r}: array length must be >= 1")
    return Field(m.group(1), name, count, array=True)


@dataclass(frozen=True)
class Format:
    """A message format: a name and packed fields; the first field is ``uint64_t timestamp``."""

    name: str
    fields: tuple[Field, ...]
    struct: struct.Struct = field(init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        if not _NAME_RE.match(self.name):
            raise ValueError(f"bad format name {self.name!r}")
        if not self.fields or self.fields[0] != Field("uint64_t", "timestamp"):
            raise ValueError(f"format {self.name}: the first field must be 'uint64_t timestamp'")
        names = [f.name for f in self.fields]
        if len(set(names)) != len(names):
            raise ValueError(f"format {self.name}: duplicate field names")
        for f in self.fields:
            if f.type == "char" and not f.array:
                raise ValueError(f"format {self.name}: char fields must be arrays")
        code = "<" + "".join(
            (f"{f.count}s" if f.type == "char" else TYPES[f.type][0] * f.count) for f in self.fields
        )
        object.__setattr__(self, "struct", struct.Struct(code))

    @classmethod
    def of(cls, name: str, spec: str) -> Format:
        """Format.of("pos", "uint64_t timestamp;double[3] pos_ned") (the ULog 'F' syntax)."""
        return cls(name, tuple(parse_field(p) for p in spec.split(";") if p.strip()))

    @property
    def text(self) -> str:
        return self.name + ":" + "".join(f.ulog + ";" for f in self.fields)

    @property
    def size(self) -> int:
        return self.struct.size

    def dtype(self) -> np.dtype:
        """Packed numpy dtype of one message (for fast decoding of many)."""
        parts = []
        for f in self.fields:
            np_type = f"S{f.count}" if f.type == "char" else TYPES[f.type][2]
            if f.array and f.type != "char":
                parts.append((f.name, np_type, (f.count,)))
            else:
                parts.append((f.name, np_type))
        return np.dtype(parts)


# --------------------------------------------------------------------------------------------
# Writing


def _msg(msg_type: str, payload: bytes) -> bytes:
    if len(payload) > 0xFFFF:
        raise ValueError(f"ULog message '{msg_type}' too long: {len(payload)} bytes > 65535")
    return struct.pack("<HB", len(payload), ord(msg_type)) + payload


def _info_key_value(type_name: str, name: str, value: Any) -> tuple[bytes, bytes]:
    """Key text and value bytes of an 'I'/'M'/'P' message. Strings become char[len]."""
    if not _NAME_RE.match(name):
        raise ValueError(f"bad info/parameter name {name!r}")
    if type_name == "char" or isinstance(value, str):
        data = value.encode("utf-8") if isinstance(value, str) else bytes(value)
        return f"char[{len(data)}] {name}".encode(), data
    code = TYPES[type_name][0]
    return f"{type_name} {name}".encode(), struct.pack("<" + code, value)


def header(timestamp_us: int) -> bytes:
    return MAGIC + bytes((VERSION,)) + struct.pack("<Q", int(timestamp_us))


def flag_bits() -> bytes:
    # no compat/incompat flags, no appended data
    return _msg("B", bytes(8) + bytes(8) + struct.pack("<3Q", 0, 0, 0))


def info(name: str, value: str | int | float, type_name: str | None = None) -> bytes:
    """An 'I' message. type_name defaults to char[] for str, int32_t for int, double for float."""
    if type_name is None:
        if isinstance(value, str):
            type_name = "char"
        elif isinstance(value, int):
            type_name = "int32_t" if -(2**31) <= value < 2**31 else "int64_t"
        else:
            type_name = "double"
    key, data = _info_key_value(type_name, name, value)
    return _msg("I", bytes((len(key),)) + key + data)


def info_multiple(name: str, value: str, continued: bool = False) -> bytes:
    key, data = _info_key_value("char", name, value)
    return _msg("M", bytes((1 if continued else 0, len(key))) + key + data)


def parameter(name: str, value: float | int) -> bytes:
    """A 'P' message: int32_t for int, float otherwise (PX4's two parameter types)."""
    type_name = "int32_t" if isinstance(value, int) and not isinstance(value, bool) else "float"
    key, data = _info_key_value(type_name, name, value)
    return _msg("P", bytes((len(key),)) + key + data)


def format_message(fmt: Format) -> bytes:
    return _msg("F", fmt.text.encode())


def add_logged(msg_id: int, name: str, multi_id: int = 0) -> bytes:
    return _msg("A", struct.pack("<BH", multi_id, msg_id) + name.encode())


def data(msg_id: int, payload: bytes) -> bytes:
    return _msg("D", struct.pack("<H", msg_id) + payload)


def logged_string(level: int | str, timestamp_us: int, text: str) -> bytes:
    lvl = LEVELS[level] if isinstance(level, str) else int(level)
    return _msg("L", struct.pack("<BQ", ord("0") + lvl, int(timestamp_us)) + text.encode("utf-8"))


def logged_string_tagged(level: int | str, tag: int, timestamp_us: int, text: str) -> bytes:
    lvl = LEVELS[level] if isinstance(level, str) else int(level)
    return _msg("C", struct.pack("<BHQ", ord("0") + lvl, tag, int(timestamp_us)) + text.encode("utf-8"))


def sync() -> bytes:
    return _msg("S", SYNC_MAGIC)


def dropout(duration_ms: int) -> bytes:
    return _msg("O", struct.pack("<H", max(0, min(0xFFFF, int(duration_ms)))))


class ULogWriter:
    """Builds a ULog byte stream into a binary file object, in the order the spec requires.

    Usage: ``w = ULogWriter(f, t0_us); w.info(...); w.parameter(...); ids = w.add_topics([fmt..])``
    then ``w.write(ids[name], values...)``, ``w.log(...)``. Definitions (info, parameters) are
    only accepted before ``add_topics``; afterwards info/parameters are data-section changes.
    """

    def __init__(self, out: BinaryIO, timestamp_us: int) -> None:
        self.out = out
        self.out.write(header(timestamp_us) + flag_bits())
        self._formats: dict[str, Format] = {}
        self._ids: dict[str, int] = {}
        self._in_data = False

    def info(self, name: str, value: str | int | float, type_name: str | None = None) -> None:
        self.out.write(info(name, value, type_name))

    def parameter(self, name: str, value: float | int) -> None:
        self.out.write(parameter(name, value))

    def add_topics(self, formats: list[Format]) -> dict[str, int]:
        if self._in_data:
            raise RuntimeError("ULog formats must all be written before the data section")
        for fmt in formats:
            self._formats[fmt.name] = fmt
            self.out.write(format_message(fmt))
        self._in_data = True
        for fmt in formats:
            self._ids[fmt.name] = len(self._ids)
            self.out.write(add_logged(self._ids[fmt.name], fmt.name))
        return dict(self._ids)

    def write(self, name: str, *values: Any) -> None:
        fmt = self._formats[name]
        self.out.write(data(self._ids[name], fmt.struct.pack(*values)))

    def log(self, level: int | str, timestamp_us: int, text: str, tag: int | None = None) -> None:
        if tag is None:
            self.out.write(logged_string(level, timestamp_us, text))
        else:
            self.out.write(logged_string_tagged(level, tag, timestamp_us, text))

    def sync(self) -> None:
        self.out.write(sync())


# --------------------------------------------------------------------------------------------
# Reading


@dataclass(frozen=True)
class LoggedString:
    timestamp_us: int
    level: int  # 0..7 (see LEVELS); -1 if the byte was not an ASCII digit
    text: str
    tag: int | None = None  # 'C' messages only


@dataclass
class Topic:
    """All data messages of one subscription, decoded into packed numpy records."""

    name: str
    multi_id: int
    format: Format
    records: np.ndarray  # structured array, one row per message, fields as in format

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, field_name: str) -> np.ndarray:
        return self.records[field_name]

    @property
    def timestamp_us(self) -> np.ndarray:
        return self.records["timestamp"]


@dataclass
class ULogFile:
    path: str
    start_us: int
    formats: dict[str, Format]
    topics: dict[str, Topic]  # by name (multi_id 0); others are keyed "name.multi_id"
    info: dict[str, Any]  # last value of each info key
    info_all: dict[str, list[tuple[int, Any]]]  # every value of each key with its file offset
    info_multiple: dict[str, list[Any]]
    params: dict[str, float | int]  # initial parameters (definitions section)
    param_changes: list[tuple[int, str, float | int]]  # (last data timestamp, name, value)
    messages: list[LoggedString]
    dropouts: list[tuple[int, int]]  # (last data timestamp, duration_ms)
    truncated_at: int | None = None  # offset of the partial last message (allow_truncated)
    size: int = 0


def _parse_info(path: str, off: int, payload: bytes, skip: int = 0) -> tuple[str, str, Any]:
    if len(payload) < skip + 1:
        raise ULogError(path, off, "info/parameter message too short")
    key_len = payload[skip]
    key_end = skip + 1 + key_len
    if key_end > len(payload):
        raise ULogError(path, off, f"info key length {key_len} runs past the message")
    try:
        key = payload[skip + 1 : key_end].decode("ascii")
        fld = parse_field(key)
    except (UnicodeDecodeError, ValueError) as exc:
        raise ULogError(path, off, f"bad info key: {exc}") from None
    raw = payload[key_end:]
    if fld.type == "char":
        if len(raw) != fld.count:
            raise ULogError(path, off, f"info {fld.name}: {len(raw)} bytes for {key}")
        return fld.name, key, raw.decode("utf-8", errors="replace")
    code, size, _ = TYPES[fld.type]
    if len(raw) != size * fld.count:
        raise ULogError(path, off, f"info {fld.name}: {len(raw)} bytes for {key}")
    values = struct.unpack("<" + code * fld.count, raw)
    return fld.name, key, (list(values) if fld.array else values[0])


def read_ulog(path: str | os.PathLike, allow_truncated: bool = False) -> ULogFile:
    """Parse a whole ULog file. Raises ULogError (file + offset + reason) on anything wrong.

    A file cut short mid-message (power loss, full disk) raises too, unless allow_truncated:
    then everything before the partial message is returned and ``truncated_at`` says where.
    """
    path = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            buf = fh.read()
    except OSError as exc:
        raise ULogError(path, 0, f"cannot read: {exc.strerror or exc}") from None
    if len(buf) < 16:
        raise ULogError(path, len(buf), f"too short for a ULog header ({len(buf)} of 16 bytes)", truncated=True)
    if buf[:7] != MAGIC:
        raise ULogError(path, 0, "not a ULog file (bad magic)")
    start_us = struct.unpack_from("<Q", buf, 8)[0]

    formats: dict[str, Format] = {}
    subs: dict[int, tuple[str, int, Format]] = {}
    chunks: dict[int, list[bytes]] = {}
    info_last: dict[str, Any] = {}
    info_all: dict[str, list[tuple[int, Any]]] = {}
    info_multi: dict[str, list[Any]] = {}
    params: dict[str, float | int] = {}
    changes: list[tuple[int, str, float | int]] = []
    messages: list[LoggedString] = []
    dropouts: list[tuple[int, int]] = []
    last_ts = 0
    in_data = False
    truncated_at = None

    off = 16
    n = len(buf)
    while off < n:
        if off + 3 > n:
            truncated_at = off
            break
        size, mtype = struct.unpack_from("<HB", buf, off)
        end = off + 3 + size
        if end > n:
            truncated_at = off
            break
        payload = buf[off + 3 : end]
        t = chr(mtype)
        if t == "D":
            if size < 2:
                raise ULogError(path, off, "data message too short")
            msg_id = struct.unpack_from("<H", payload)[0]
            sub = subs.get(msg_id)
            if sub is None:
                raise ULogError(path, off, f"data for unknown msg_id {msg_id} (no 'A' message)")
            if size - 2 != sub[2].size:
                raise ULogError(
                    path, off, f"data for {sub[0]}: {size - 2} bytes, its format has {sub[2].size}"
                )
            chunks[msg_id].append(payload[2:])
            ts = struct.unpack_from("<Q", payload, 2)[0]
            if ts > last_ts:
                last_ts = ts
        elif t in ("L", "C"):
            in_data = True
            hdr = 9 if t == "L" else 11
            if size < hdr:
                raise ULogError(path, off, f"logged string message too short ({size} bytes)")
            lvl_byte = payload[0]
            level = lvl_byte - ord("0") if ord("0") <= lvl_byte <= ord("7") else -1
            if t == "L":
                ts = struct.unpack_from("<Q", payload, 1)[0]
                tag = None
            else:
                tag, ts = struct.unpack_from("<HQ", payload, 1)
            messages.append(LoggedString(ts, level, payload[hdr:].decode("utf-8", errors="replace"), tag))
        elif t == "A":
            in_data = True
            if size < 4:
                raise ULogError(path, off, "add-logged message too short")
            multi_id, msg_id = struct.unpack_from("<BH", payload)
            name = payload[3:].decode("ascii", errors="replace")
            fmt = formats.get(name)
            if fmt is None:
                raise ULogError(path, off, f"topic {name!r} added without a format")
            subs[msg_id] = (name, multi_id, fmt)
            chunks.setdefault(msg_id, [])
        elif t == "F":
            if in_data:
                raise ULogError(path, off, "format message in the data section")
            try:
                text = payload.decode("ascii")
                name, _, spec = text.partition(":")
                fmt = Format.of(name, spec)
            except (UnicodeDecodeError, ValueError) as exc:
                raise ULogError(path, off, f"bad format message: {exc}") from None
            formats[name] = fmt
        elif t in ("I", "P"):
            name, key, value = _parse_info(path, off, payload)
            if t == "I":
                info_last[name] = value
                info_all.setdefault(name, []).append((off, value))
            elif in_data:
                changes.append((last_ts, name, value))
            else:
                params[name] = value
        elif t == "M":
            name, key, value = _parse_info(path, off, payload, skip=1)
            if payload[0] and info_multi.get(name):
                info_multi[name][-1] = info_multi[name][-1] + value
            else:
                info_multi.setdefault(name, []).append(value)
        elif t == "B":
            if off != 16:
                raise ULogError(path, off, "flag bits message is not the first message")
            if size < 40:
                raise ULogError(path, off, "flag bits message too short")
            incompat = payload[8:16]
            if incompat[0] & ~1 or any(incompat[1:]):
                raise ULogError(path, off, "unknown incompatible flags set: cannot read")
            if incompat[0] & 1:
                raise ULogError(path, off, "appended data (incompat flag 0) is not supported")
        elif t == "S":
            if payload != SYNC_MAGIC:
                raise ULogError(path, off, "bad sync magic")
        elif t == "O":
            if size != 2:
                raise ULogError(path, off, "bad dropout message")
            dropouts.append((last_ts, struct.unpack_from("<H", payload)[0]))
        elif t in ("R", "Q"):
            pass  # remove-logged / parameter defaults: nothing we use
        else:
            raise ULogError(path, off, f"unknown message type {mtype} ({t!r}), size {size}: corrupt?")
        off = end

    if truncated_at is not None and not allow_truncated:
        raise ULogError(
            path, truncated_at, f"truncated: the last message is cut short (file has {n} bytes)", truncated=True
        )

    topics: dict[str, Topic] = {}
    for msg_id, (name, multi_id, fmt) in subs.items():
        records = np.frombuffer(b"".join(chunks[msg_id]), dtype=fmt.dtype())
        key = name if multi_id == 0 else f"{name}.{multi_id}"
        topics[key] = Topic(name, multi_id, fmt, records)
    return ULogFile(
        path=path,
        start_us=start_us,
        formats=formats,
        topics=topics,
        info=info_last,
        info_all=info_all,
        info_multiple=info_multi,
        params=params,
        param_changes=changes,
        messages=messages,
        dropouts=dropouts,
        truncated_at=truncated_at,
        size=n,
    )
