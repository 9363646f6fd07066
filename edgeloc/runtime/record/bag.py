"""A rotated series of ROS 2 bags (MCAP storage) written with rosbags, safe to cut.

:class:`BagSeries` writes serialized messages into ``<directory>/<name>_<n>/``, one complete
rosbag2 bag per split: a split larger than ``max_bytes`` is closed (summary and
``metadata.yaml`` written) and the next one begins with the same preamble (``/tf_static``,
``/edgeloc/config``), so each split replays on its own; beyond ``max_files`` splits the
oldest is deleted. rosbags buffers a chunk in memory until it holds 1 MiB; here a chunk is
also closed once it spans ``chunk_s`` of log time, and every closed chunk is flushed and
fsynced, so a power cut loses at most the last ``chunk_s`` (the file is then readable up to
its last complete chunk: :mod:`edgeloc.formats.mcap_scan`). Errors (a full disk, a removed
stick) propagate to the caller, which stops recording.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer

from edgeloc.runtime.ros2.typestore import typestore

ROSBAG_VERSION = 9
#: a bag this recorder wrote: ``edgeloc-YYYYmmdd-HHMMSS[-n]_<split>``
SPLIT_NAME = re.compile(r"(edgeloc-\d{8}-\d{6}(?:-\d+)?)_(\d+)")


def split_key(path: Path) -> tuple[str, int] | None:
    """Sort key (run name, split number) of a bag directory this recorder wrote, or None."""
    found = SPLIT_NAME.fullmatch(path.name)
    if found is None or not path.is_dir():
        return None
    return found[1], int(found[2])


def qos(*, latched: bool = False, depth: int = 10) -> Qos:
    """The offered QoS stored with a topic: ``ros2 bag play`` re-offers it, so latched
    topics (``/tf_static``, ``/edgeloc/config``) reach late subscribers."""
    zero = QosTime(0, 0)
    return Qos(
        QosHistory.KEEP_LAST,
        1 if latched else depth,
        QosReliability.RELIABLE,
        QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
        zero,
        zero,
        QosLiveliness.AUTOMATIC,
        zero,
        False,
    )


@dataclass(frozen=True)
class Record:
    """One serialized message for the bag."""

    topic: str
    msgtype: str
    log_ns: int  # the bag's log time (when the loop had it)
    data: bytes
    latched: bool = False


Preamble = Callable[[int], Sequence[Record]]  # log_ns -> what a split starts with


class BagSeries:
    """Bags ``<directory>/<name>_<n>`` (see the module docstring)."""

    def __init__(
        self,
        directory: str | os.PathLike[str],
        name: str,
        *,
        max_bytes: int,
        max_files: int,
        chunk_s: float,
        preamble: Preamble = lambda _ns: (),
        custom_data: dict[str, str] | None = None,
    ) -> None:
        self.directory = Path(directory)
        self.name = name
        self.max_bytes = max_bytes
        self.max_files = max_files
        self.chunk_ns = round(chunk_s * 1e9)
        self.preamble = preamble
        self.custom_data = dict(custom_data or {})
        self.splits: list[Path] = []  # every split started, oldest first (pruned ones too)
        self.deleted: list[Path] = []
        self.messages = 0
        self.bytes_closed = 0  # bytes of the splits already closed
        self._writer: Any = None
        self._connections: dict[tuple[str, str], Any] = {}
        self._chunk_start_ns: int | None = None
        self._synced_chunks = 0

    # ------------------------------------------------------------------ writing

    @property
    def current(self) -> Path | None:
        return self.splits[-1] if self._writer is not None else None

    def write(self, record: Record) -> None:
        """Append one message (opening the first split, or the next one when full)."""
        if self._writer is None:
            self._open(record.log_ns)
        elif self.size() >= self.max_bytes:
            self._close()
            self._open(record.log_ns)
        self._put(record)

    def _put(self, record: Record) -> None:
        writer = self._writer
        key = (record.topic, record.msgtype)
        connection = self._connections.get(key)
        if connection is None:
            connection = writer.add_connection(
                record.topic,
                record.msgtype,
                typestore=typestore(),
                offered_qos_profiles=[qos(latched=record.latched)],
            )
            self._connections[key] = connection
        writer.write(connection, record.log_ns, record.data)
        self.messages += 1
        self._sync_chunks(record.log_ns)

    def _sync_chunks(self, log_ns: int) -> None:
        """Close the pending chunk once it spans ``chunk_s``; flush and fsync new chunks."""
        storage = self._writer.storage
        if self._chunk_start_ns is None:
            self._chunk_start_ns = log_ns
        elif log_ns - self._chunk_start_ns >= self.chunk_ns and storage.chunk.bio.tell():
            storage.close_chunk()
            self._chunk_start_ns = None
        if len(storage.chunks) != self._synced_chunks:
            storage.bio.flush()
            os.fsync(storage.bio.fileno())
            self._synced_chunks = len(storage.chunks)

    def size(self) -> int:
        """Bytes of the open split so far (written, plus the chunk still in memory)."""
        if self._writer is None:
            return 0
        storage = self._writer.storage
        return int(storage.bio.tell() + storage.chunk.bio.tell())

    def total_bytes(self) -> int:
        return self.bytes_closed + self.size()

    # ------------------------------------------------------------------ splits

    def _open(self, log_ns: int) -> None:
        self.directory.mkdir(parents=True, exist_ok=True)
        path = self.directory / f"{self.name}_{len(self.splits)}"
        writer = Writer(path, version=ROSBAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        for k, v in self.custom_data.items():
            writer.set_custom_data(k, v)
        writer.open()
        self._writer = writer
        self.splits.append(path)
        self._connections = {}
        self._chunk_start_ns = None
        self._synced_chunks = 0
        for record in self.preamble(log_ns):
            self._put(record)
        self._prune()

    def _close(self) -> None:
        writer, self._writer = self._writer, None
        if writer is None:
            return
        size = int(writer.storage.bio.tell() + writer.storage.chunk.bio.tell())
        writer.close()
        self.bytes_closed += size

    def _prune(self) -> None:
        """Keep the newest ``max_files`` bags of the directory, earlier runs' included (a
        stick left in the robot fills up over many runs, not one)."""
        if not self.max_files:
            return
        bags = sorted(
            (key, p) for p in self.directory.iterdir() if (key := split_key(p)) is not None
        )
        for _, old in bags[: max(0, len(bags) - self.max_files)]:
            if old != self.current:
                shutil.rmtree(old)
                self.deleted.append(old)

    def close(self) -> None:
        """Close the open split (its summary and ``metadata.yaml`` are written)."""
        self._close()

    def abort(self) -> None:
        """Give up the open split without writing more (after a write error): what was
        synced stays readable up to its last complete chunk."""
        writer, self._writer = self._writer, None
        if writer is not None:
            with contextlib.suppress(OSError):
                writer.abort()
