"""Reading an MCAP file record by record, up to where it stops making sense.

rosbags reads MCAP through its footer and summary, which a file cut by a power loss does not
have (``File end magic is invalid``). :func:`scan` walks the data section from the start
instead: schemas, channels and messages, top-level or inside chunks (none, ``zstd`` or
``lz4`` compressed, CRC checked), and stops at the first record that is cut short or
corrupt. Everything before it is yielded; :attr:`Scan.problem` then names the record, its
offset and why. Pure apart from reading the file; the record layout is the MCAP
specification's (mcap.dev/spec).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = (
    0x01,
    0x02,
    0x03,
    0x04,
    0x05,
    0x06,
)
OP_DATA_END = 0x0F
NAMES = {
    OP_HEADER: "header",
    OP_SCHEMA: "schema",
    OP_CHANNEL: "channel",
    OP_MESSAGE: "message",
    OP_CHUNK: "chunk",
    OP_FOOTER: "footer",
}
#: a record longer than this is taken as corrupt, not allocated
MAX_RECORD = 1 << 31


@dataclass(frozen=True)
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class Message:
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


Item = Schema | Channel | Message


class Corrupt(ValueError):
    """A record that cannot be decoded (its offset is added by :class:`Scan`)."""


class _Cursor:
    def __init__(self, data: bytes, what: str) -> None:
        self.data = data
        self.i = 0
        self.what = what

    def take(self, n: int) -> bytes:
        if n < 0 or self.i + n > len(self.data):
            raise Corrupt(
                f"{self.what}: needs {n} bytes at {self.i}, has {len(self.data) - self.i}"
            )
        out = self.data[self.i : self.i + n]
        self.i += n
        return out

    def u16(self) -> int:
        return int(struct.unpack("<H", self.take(2))[0])

    def u32(self) -> int:
        return int(struct.unpack("<I", self.take(4))[0])

    def u64(self) -> int:
        return int(struct.unpack("<Q", self.take(8))[0])

    def string(self) -> str:
        raw = self.take(self.u32())
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise Corrupt(f"{self.what}: a string is not UTF-8 ({exc})") from None

    def rest(self) -> bytes:
        return self.take(len(self.data) - self.i)


def parse_schema(body: bytes) -> Schema:
    c = _Cursor(body, "schema")
    return Schema(c.u16(), c.string(), c.string(), c.take(c.u32()))


def parse_channel(body: bytes) -> Channel:
    c = _Cursor(body, "channel")
    cid, schema_id, topic, encoding = c.u16(), c.u16(), c.string(), c.string()
    meta = _Cursor(c.take(c.u32()), "channel metadata")
    metadata: dict[str, str] = {}
    while meta.i < len(meta.data):
        key = meta.string()
        metadata[key] = meta.string()
    return Channel(cid, schema_id, topic, encoding, metadata)


def parse_message(body: bytes) -> Message:
    c = _Cursor(body, "message")
    return Message(c.u16(), c.u32(), c.u64(), c.u64(), c.rest())


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    try:
        if compression == "zstd":
            try:
                from compression import zstd  # type: ignore[import-not-found]
            except ImportError:
                from backports import zstd  # type: ignore[import-not-found,no-redef]
            out = zstd.decompress(data)
        elif compression == "lz4":
            import lz4.frame

            out = lz4.frame.decompress(data)
        else:
            raise Corrupt(f"unsupported compression {compression!r}")
    except Corrupt:
        raise
    except Exception as exc:  # each decompressor has its own error types
        raise Corrupt(f"{compression} data does not decompress ({exc})") from None
    if len(out) != size:
        raise Corrupt(f"decompresses to {len(out)} bytes, the chunk says {size}")
    return bytes(out)


def parse_chunk(body: bytes) -> list[Item]:
    """The records of one chunk, in their order; raises :class:`Corrupt`."""
    c = _Cursor(body, "chunk")
    c.u64(), c.u64()  # message start and end time
    size, crc = c.u64(), c.u32()
    compression = c.string()
    records = _decompress(compression, c.take(c.u64()), size)
    if crc and zlib.crc32(records) != crc:
        raise Corrupt("CRC mismatch: the chunk's bytes changed after it was written")
    out: list[Item] = []
    inner = _Cursor(records, "chunk records")
    while inner.i < len(records):
        op = inner.take(1)[0]
        record = inner.take(inner.u64())
        if op == OP_SCHEMA:
            out.append(parse_schema(record))
        elif op == OP_CHANNEL:
            out.append(parse_channel(record))
        elif op == OP_MESSAGE:
            out.append(parse_message(record))
    return out


class Scan:
    """Iterate over ``path``'s schemas, channels and messages (see the module docstring).

    After iteration :attr:`problem` is None if the file ended properly (footer or data end
    reached), else why the scan stopped, naming the record and its offset; :attr:`complete`
    says whether a footer or data-end record was reached.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.problem: str | None = None
        self.complete = False
        self.chunks = 0

    def __iter__(self) -> Iterator[Item]:
        with open(self.path, "rb") as fh:
            yield from self._scan(fh)

    def _stop(self, offset: int, what: str, why: str) -> None:
        self.problem = f"{self.path}: {what} at offset {offset}: {why}"

    def _scan(self, fh: BinaryIO) -> Iterator[Item]:
        if fh.read(8) != MAGIC:
            self._stop(0, "file start", "not an MCAP file (no magic bytes)")
            return
        while True:
            offset = fh.tell()
            head = fh.read(9)
            if not head:
                self._stop(offset, "end of file", "no footer: the file was cut (power loss?)")
                return
            if len(head) < 9:
                self._stop(offset, "record", f"cut short: {len(head)} of its 9 header bytes")
                return
            op, length = head[0], struct.unpack("<Q", head[1:])[0]
            what = f"{NAMES.get(op, f'record 0x{op:02x}')} record"
            if length > MAX_RECORD:
                self._stop(offset, what, f"implausible length {length}")
                return
            body = fh.read(length)
            if len(body) < length:
                self._stop(offset, what, f"cut short: {len(body)} of {length} bytes")
                return
            if op in (OP_FOOTER, OP_DATA_END):
                self.complete = True
                return
            try:
                if op == OP_CHUNK:
                    items = parse_chunk(body)
                    self.chunks += 1
                elif op == OP_SCHEMA:
                    items = [parse_schema(body)]
                elif op == OP_CHANNEL:
                    items = [parse_channel(body)]
                elif op == OP_MESSAGE:
                    items = [parse_message(body)]
                else:
                    continue  # indexes, attachments, metadata: not needed to replay
            except Corrupt as exc:
                self._stop(offset, what, str(exc))
                return
            yield from items
