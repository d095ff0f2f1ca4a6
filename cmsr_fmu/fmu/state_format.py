"""Serialized FMU states: a data-only, versioned, checksummed container (never pickle).

A serialized state comes from a file or a master, so it is untrusted input: reading it must
not run code, and anything malformed must be refused with a message, never half-applied.
Layout (little-endian)::

    magic     8 bytes   b"CMSRSTAT"
    version   uint32    FORMAT_VERSION
    build id  16 bytes  ASCII, NUL-padded (the FMU build that wrote it)
    n_blocks  uint32    <= MAX_BLOCKS
    blocks    n_blocks x [name length uint8][name, ASCII][kind uint8: 0 float64, 1 int64]
                         [ndim uint8 <= 2][shape: ndim x uint32][data: prod(shape) x 8 bytes]
    checksum  32 bytes  SHA-256 of everything before it

:func:`unpack` checks the length, magic, version and checksum before it reads a block, then
every block's bounds, name, kind and shape; the caller checks the values (sizes of this build,
finite numbers, unit quaternions).
"""

from __future__ import annotations

import hashlib
import struct
from collections.abc import Mapping

import numpy as np

MAGIC = b"CMSRSTAT"
FORMAT_VERSION = 1
MAX_BLOCKS = 64
MAX_NDIM = 2
_HEADER = struct.Struct("<8sI16sI")
_DIGEST = 32
_KINDS = {0: np.dtype("<f8"), 1: np.dtype("<i8")}


class StateFormatError(ValueError):
    """A serialized state that cannot be read (names what is wrong)."""


def pack(build_id: str, blocks: Mapping[str, np.ndarray]) -> bytes:
    """Serialize named float64 / int64 arrays (at most 2-D) of build ``build_id``."""
    parts = [_HEADER.pack(MAGIC, FORMAT_VERSION, build_id.encode("ascii").ljust(16, b"\0"), len(blocks))]
    for name, array in blocks.items():
        array = np.asarray(array)
        kind = 1 if np.issubdtype(array.dtype, np.integer) or array.dtype == bool else 0
        data = np.ascontiguousarray(array, dtype=_KINDS[kind])
        key = name.encode("ascii")
        parts.append(struct.pack(f"<B{len(key)}sBB{data.ndim}I", len(key), key, kind, data.ndim, *data.shape))
        parts.append(data.tobytes())
    body = b"".join(parts)
    return body + hashlib.sha256(body).digest()


def unpack(data: bytes) -> tuple[str, dict[str, np.ndarray]]:
    """``(build id, {name: array})`` of a serialized state; raises StateFormatError."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise StateFormatError(f"a serialized state is bytes, not {type(data).__name__}")
    data = bytes(data)
    if len(data) < _HEADER.size + _DIGEST:
        raise StateFormatError(f"{len(data)} bytes: too short for a CMSR FMU state")
    magic, version, build, n_blocks = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise StateFormatError("not a CMSR FMU state (wrong magic bytes)")
    if version != FORMAT_VERSION:
        raise StateFormatError(f"state format version {version}, this FMU reads version {FORMAT_VERSION}")
    body, digest = data[:-_DIGEST], data[-_DIGEST:]
    if hashlib.sha256(body).digest() != digest:
        raise StateFormatError("checksum mismatch: the state is corrupted or truncated")
    try:
        build_id = build.rstrip(b"\0").decode("ascii")
    except UnicodeDecodeError:
        raise StateFormatError("the build id is not ASCII") from None
    if n_blocks > MAX_BLOCKS:
        raise StateFormatError(f"{n_blocks} blocks (at most {MAX_BLOCKS})")
    blocks: dict[str, np.ndarray] = {}
    pos = _HEADER.size

    def take(n: int) -> bytes:
        nonlocal pos
        if n < 0 or pos + n > len(body):
            raise StateFormatError(f"block {len(blocks) + 1} runs past the end of the state")
        chunk = body[pos:pos + n]
        pos += n
        return chunk

    for _ in range(n_blocks):
        (name_length,) = take(1)
        try:
            name = take(name_length).decode("ascii")
        except UnicodeDecodeError:
            raise StateFormatError(f"block {len(blocks) + 1} has a name that is not ASCII") from None
        if name in blocks:
            raise StateFormatError(f"block {name!r} appears twice")
        kind, ndim = take(1)[0], take(1)[0]
        if kind not in _KINDS:
            raise StateFormatError(f"block {name!r}: unknown element kind {kind}")
        if ndim > MAX_NDIM:
            raise StateFormatError(f"block {name!r}: {ndim} dimensions (at most {MAX_NDIM})")
        shape = struct.unpack(f"<{ndim}I", take(4 * ndim))
        count = int(np.prod(shape, dtype=np.int64))
        blocks[name] = np.frombuffer(take(8 * count), dtype=_KINDS[kind]).reshape(shape).copy()
    if pos != len(body):
        raise StateFormatError(f"{len(body) - pos} bytes after the last block")
    return build_id, blocks
