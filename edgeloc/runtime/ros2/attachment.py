"""The attachment rmw_zenoh puts on every sample, and the endpoint GID it carries.

Pure. rmw_zenoh (ROS 2 Jazzy 0.2.4 and later, zenoh 1.x; ``docs/design.md`` "Publishers")
attaches 33 bytes to each sample, in the Zenoh serialization format: the sequence number
(int64, little-endian, 1 for an endpoint's first sample), the source timestamp (int64
nanoseconds since the Unix epoch, little-endian), the GID's length (one byte, always 16) and
the 16-byte GID. rmw_zenoh's GID of an endpoint is the XXH3-128 hash of its liveliness token,
its low 64 bits first, each half little-endian (``liveliness_utils.cpp``), so the graph cache
of every ROS 2 node computes the same GID from our token as we send with our samples.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import xxhash

GID_SIZE = 16
_HEAD = struct.Struct("<qqB")
_WHOLE = struct.Struct(f"<qqB{GID_SIZE}s")
SIZE = _WHOLE.size  # 33


@dataclass(frozen=True)
class Attachment:
    sequence_number: int
    source_timestamp_ns: int
    gid: bytes

    def encode(self) -> bytes:
        if len(self.gid) != GID_SIZE:
            raise ValueError(f"a GID has {GID_SIZE} bytes, got {len(self.gid)}")
        return encode(self.sequence_number, self.source_timestamp_ns, self.gid)

    @classmethod
    def decode(cls, data: bytes) -> Attachment:
        """An attachment back from its bytes (ValueError naming what is wrong)."""
        if len(data) != SIZE:
            raise ValueError(f"attachment: expected {SIZE} bytes, got {len(data)}")
        sequence, stamp, gid_size = _HEAD.unpack_from(data)
        if gid_size != GID_SIZE:
            raise ValueError(f"attachment: GID length {gid_size}, expected {GID_SIZE}")
        return cls(sequence, stamp, bytes(data[_HEAD.size :]))


def encode(sequence_number: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """The bytes of :class:`Attachment` without building one (what the node sends on every
    sample); ``gid`` must have :data:`GID_SIZE` bytes (struct pads or cuts it otherwise)."""
    return _WHOLE.pack(sequence_number, source_timestamp_ns, GID_SIZE, gid)


def endpoint_gid(liveliness_token: str) -> bytes:
    """rmw_zenoh's GID of the endpoint whose liveliness token is ``liveliness_token``."""
    value = int.from_bytes(xxhash.xxh3_128(liveliness_token.encode()).digest(), "big")
    low, high = value & (2**64 - 1), value >> 64
    return low.to_bytes(8, "little") + high.to_bytes(8, "little")
