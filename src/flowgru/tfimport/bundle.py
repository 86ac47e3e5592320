"""A reader of TensorFlow's checkpoint format (the V2 "tensor bundle"), without TensorFlow.

A checkpoint with prefix ``P`` is ``P.index`` plus data shards ``P.data-00000-of-0000N``.
The index is a LevelDB-style SSTable (data blocks of prefix-compressed key/value records with
restart points, an index block, a 48-byte footer). Its key ``""`` holds a
``BundleHeaderProto`` (shard count, endianness); every other key is a tensor name whose value
is a ``BundleEntryProto`` (dtype, shape, shard, offset, size, masked CRC-32C). A tensor's
bytes are raw little-endian values at ``offset`` in its shard.

Only what checkpoints of dense numeric tensors need is read: partitioned (sliced) variables,
big-endian bundles and compressed index blocks are refused with a clear message, and string
tensors (object-graph metadata of TF2 checkpoints) are listed but cannot be read.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import google_crc32c
import numpy as np

from flowgru.errors import CheckpointError

MAX_SHARDS = 10_000  # a checkpoint's data files; a header claiming 10**12 was looped over

_MAGIC = 0xDB4775248B80FB57
_FOOTER = 48
_TRAILER = 5  # block trailer: compression type byte + masked CRC-32C

# TensorFlow DataType enum (types.proto) -> numpy dtype, for the numeric types.
_DTYPES = {
    1: np.float32,
    2: np.float64,
    3: np.int32,
    4: np.uint8,
    5: np.int16,
    6: np.int8,
    9: np.int64,
    10: np.bool_,
    17: np.uint16,
    19: np.float16,
    22: np.uint32,
    23: np.uint64,
}
DT_STRING = 7
DT_BFLOAT16 = 14


def _mask(crc: int) -> int:
    """LevelDB / TensorFlow CRC masking: rotate right by 15 bits, add a constant."""
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= len(buf) or shift > 63:
            raise ValueError("truncated or malformed varint")
        byte = buf[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return result, pos
        shift += 7


def _fields(buf: bytes) -> list[tuple[int, int | bytes]]:
    """Decode one protobuf message into ``(field number, value)`` pairs (wire types 0/1/2/5)."""
    out, pos = [], 0
    while pos < len(buf):
        tag, pos = _varint(buf, pos)
        number, wire = tag >> 3, tag & 7
        if wire == 0:
            value, pos = _varint(buf, pos)
        elif wire == 1:
            value, pos = int.from_bytes(buf[pos : pos + 8], "little"), pos + 8
        elif wire == 2:
            length, pos = _varint(buf, pos)
            value, pos = buf[pos : pos + length], pos + length
        elif wire == 5:
            value, pos = int.from_bytes(buf[pos : pos + 4], "little"), pos + 4
        else:
            raise ValueError(f"unsupported protobuf wire type {wire}")
        if pos > len(buf):
            raise ValueError("truncated protobuf message")
        out.append((number, value))
    return out


@dataclass(frozen=True)
class TensorEntry:
    """Where one tensor lives in the bundle (a decoded ``BundleEntryProto``)."""

    name: str
    dtype: int
    shape: tuple[int, ...]
    shard: int
    offset: int
    size: int
    crc32c: int | None
    sliced: bool

    @property
    def numeric(self) -> bool:
        return self.dtype in _DTYPES


def _entry(name: str, value: bytes) -> TensorEntry:
    fields = dict(dtype=0, shape=(), shard=0, offset=0, size=0, crc32c=None, sliced=False)
    for number, v in _fields(value):
        if number == 1:
            fields["dtype"] = v
        elif number == 2:  # TensorShapeProto: repeated Dim dim = 2 {int64 size = 1}
            dims = []
            for n, dim in _fields(v):
                if n == 2:
                    size = dict(_fields(dim)).get(1, 0)
                    dims.append(size - (1 << 64) if size >= 1 << 63 else size)
            fields["shape"] = tuple(dims)
        elif number == 3:
            fields["shard"] = v
        elif number == 4:
            fields["offset"] = v
        elif number == 5:
            fields["size"] = v
        elif number == 6:
            fields["crc32c"] = v
        elif number == 7:
            fields["sliced"] = True
    return TensorEntry(name=name, **fields)


def _block(data: bytes, offset: int, size: int, what: str) -> bytes:
    end = offset + size
    if end + _TRAILER > len(data):
        raise ValueError(f"{what} block runs past the end of the file")
    kind = data[end]
    if kind != 0:
        raise ValueError(f"{what} block is compressed (type {kind}); not supported")
    stored = int.from_bytes(data[end + 1 : end + _TRAILER], "little")
    if _mask(google_crc32c.value(data[offset : end + 1])) != stored:
        raise ValueError(f"{what} block fails its CRC-32C check (corrupt index)")
    return data[offset:end]


def _records(block: bytes) -> list[tuple[bytes, bytes]]:
    """Key/value records of one SSTable block (keys are prefix-compressed)."""
    if len(block) < 4:
        raise ValueError("block too short")
    restarts = int.from_bytes(block[-4:], "little")
    end = len(block) - 4 * (restarts + 1)
    if end < 0:
        raise ValueError("bad restart count")
    out, pos, key = [], 0, b""
    while pos < end:
        shared, pos = _varint(block, pos)
        unshared, pos = _varint(block, pos)
        length, pos = _varint(block, pos)
        if shared > len(key) or pos + unshared + length > end:
            raise ValueError("malformed block record")
        key = key[:shared] + block[pos : pos + unshared]
        pos += unshared
        out.append((key, block[pos : pos + length]))
        pos += length
    return out


def resolve_prefix(path: str | os.PathLike) -> Path:
    """The checkpoint prefix for a prefix, its ``.index`` file, or a folder holding one.

    A folder is resolved through its ``checkpoint`` file (``model_checkpoint_path: "..."``)
    when present, else it must hold exactly one ``*.index``.
    """
    path = Path(path)
    if path.is_dir():
        state = path / "checkpoint"
        if state.is_file():
            for line in state.read_text(errors="replace").splitlines():
                if line.startswith("model_checkpoint_path:"):
                    name = Path(line.split(":", 1)[1].strip().strip('"'))
                    # often an absolute path of the machine that trained: fall back to the
                    # same file name inside this folder
                    for candidate in (path / name, path / name.name):
                        if Path(f"{candidate}.index").is_file():
                            return candidate
                    raise CheckpointError(
                        f"{state}: names {name}, which is neither there nor in {path}"
                    )
        indexes = sorted(path.glob("*.index"))
        if len(indexes) != 1:
            found = ", ".join(p.name for p in indexes) or "none"
            raise CheckpointError(
                f"{path}: expected one TensorFlow checkpoint (*.index) in the folder, "
                f"found {found}; pass the checkpoint prefix (…/model.ckpt)"
            )
        return indexes[0].with_suffix("")
    if path.suffix == ".index":
        path = path.with_suffix("")
    elif ".data-" in path.name:  # a data shard: its prefix
        path = path.with_name(path.name.split(".data-")[0])
    if not Path(f"{path}.index").is_file():
        raise CheckpointError(f"{path}: not a TensorFlow checkpoint (no {path.name}.index)")
    return path


class TFCheckpoint:
    """Read-only access to the tensors of a TensorFlow V2 checkpoint.

    >>> ckpt = TFCheckpoint("model.ckpt")          # doctest: +SKIP
    >>> ckpt.entries["k"].shape, ckpt.read("k")    # doctest: +SKIP
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.prefix = resolve_prefix(path)
        self.index_path = Path(f"{self.prefix}.index")
        data = self.index_path.read_bytes()
        try:
            self.num_shards, self.entries = self._parse_index(data)
        except (ValueError, IndexError, KeyError) as exc:
            raise CheckpointError(
                f"{self.index_path}: not a readable checkpoint index ({exc})"
            ) from None

    @staticmethod
    def _parse_index(data: bytes) -> tuple[int, dict[str, TensorEntry]]:
        if len(data) < _FOOTER or int.from_bytes(data[-8:], "little") != _MAGIC:
            raise ValueError("no SSTable footer (file truncated or of another format)")
        footer = data[-_FOOTER:]
        _, pos = _varint(footer, 0)  # metaindex handle, unused
        _, pos = _varint(footer, pos)
        index_offset, pos = _varint(footer, pos)
        index_size, _ = _varint(footer, pos)
        handles = _records(_block(data, index_offset, index_size, "index"))
        num_shards, entries = None, {}
        for _, handle in handles:
            offset, pos = _varint(handle, 0)
            size, _ = _varint(handle, pos)
            for key, value in _records(_block(data, offset, size, "data")):
                if key == b"":
                    header = dict(_fields(value))
                    num_shards = header.get(1, 1)
                    if header.get(2, 0) != 0:
                        raise ValueError("big-endian bundle; not supported")
                    continue
                name = key.decode("utf-8", errors="replace")
                entries[name] = _entry(name, value)
        if num_shards is None:
            raise ValueError("no bundle header")
        used = max((e.shard for e in entries.values()), default=0)
        if not 1 <= num_shards <= MAX_SHARDS or used >= num_shards:  # a path built for each
            raise ValueError(
                f"the header claims {num_shards} data shards (entries use {used + 1}; at most "
                f"{MAX_SHARDS} are read)"
            )
        return num_shards, entries

    def shard_path(self, shard: int) -> Path:
        return Path(f"{self.prefix}.data-{shard:05d}-of-{self.num_shards:05d}")

    def read(self, name: str) -> np.ndarray:
        """The tensor ``name`` as a numpy array, its size and CRC-32C checked."""
        entry = self.entries.get(name)
        if entry is None:
            raise CheckpointError(f"{self.index_path}: no variable {name!r}")
        if entry.sliced:
            raise CheckpointError(f"{self.index_path}: {name} is a partitioned variable")
        if entry.dtype not in _DTYPES:
            raise CheckpointError(
                f"{self.index_path}: {name} has dtype enum {entry.dtype}, not a numeric tensor"
            )
        dtype = np.dtype(_DTYPES[entry.dtype]).newbyteorder("<")
        count = 1
        for n in entry.shape:  # Python ints: a forged shape cannot overflow
            count *= int(n)
        if any(int(n) < 0 for n in entry.shape) or count * dtype.itemsize != entry.size:
            raise CheckpointError(
                f"{self.index_path}: {name} holds {entry.size} bytes for shape {entry.shape}"
            )
        shard = self.shard_path(entry.shard)
        try:
            have = shard.stat().st_size
        except OSError as exc:
            raise CheckpointError(f"{shard}: cannot read data shard ({exc.strerror})") from None
        if entry.offset + entry.size > have:  # before seeking: an offset of 2^64-1 is no error
            raise CheckpointError(
                f"{shard}: truncated data file or damaged index ({name} needs bytes "
                f"{entry.offset}..{entry.offset + entry.size}, the file has {have})"
            )
        try:
            with open(shard, "rb") as f:
                f.seek(entry.offset)
                raw = f.read(entry.size)
        except OSError as exc:
            raise CheckpointError(f"{shard}: cannot read data shard ({exc.strerror})") from None
        if len(raw) != entry.size:
            raise CheckpointError(
                f"{shard}: truncated data file ({name} needs bytes {entry.offset}.."
                f"{entry.offset + entry.size}, the file has {shard.stat().st_size})"
            )
        if entry.crc32c is not None and _mask(google_crc32c.value(raw)) != entry.crc32c:
            raise CheckpointError(f"{shard}: {name} fails its CRC-32C check (corrupt data)")
        return np.frombuffer(raw, dtype=dtype).reshape(entry.shape).astype(dtype.newbyteorder("="))
