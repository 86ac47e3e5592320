"""Reading ``.pt`` files without running code from them.

``torch.load(weights_only=True)`` unpickles only tensors, containers and plain values; a file
that asks for anything else (a class, a function such as ``os.system``) is refused before any
of it runs. ``load_torch_file`` adds the checks that make every failure one clear
:class:`~flowgru.errors.CheckpointError` naming the file: missing, empty, a safetensors file
under another extension, a pickle with code or foreign objects, or a corrupt file.

Older trainer checkpoints hold NumPy's RNG state as an array; the NumPy types needed to
rebuild plain arrays are allowed (they construct arrays, never call arbitrary callables).
"""

from __future__ import annotations

import os
import pickle
import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from flowgru.errors import CheckpointError


def _numpy_globals() -> list[Any]:
    """The NumPy callables a pickled ndarray (or its dtype) needs, nothing else."""
    names = []
    core = getattr(np, "_core", None) or np.core
    names.append(core.multiarray._reconstruct)
    names += [np.ndarray, np.dtype]
    dtypes = getattr(np, "dtypes", None)
    if dtypes is not None:
        names += [
            getattr(dtypes, n)
            for n in ("UInt32DType", "Int64DType", "Float64DType", "Float32DType")
            if hasattr(dtypes, n)
        ]
    return names


def looks_like_safetensors(head: bytes) -> bool:
    """True when ``head`` (the first bytes of a file) starts a safetensors file.

    A safetensors file is an 8-byte little-endian header length, then a JSON header ``{...``.
    """
    if len(head) < 10:
        return False
    size = int.from_bytes(head[:8], "little")
    return 2 <= size < (100 << 20) and head[8:9] == b"{"


def load_torch_file(path: str | os.PathLike) -> Any:
    """Load a ``.pt`` file with ``weights_only=True``; CheckpointError for anything wrong."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(16)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: checkpoint file not found") from None
    except IsADirectoryError:
        raise CheckpointError(f"{path}: is a folder, not a checkpoint file") from None
    except OSError as exc:
        raise CheckpointError(f"{path}: checkpoint unreadable ({exc.strerror or exc})") from None
    if not head:
        raise CheckpointError(f"{path}: checkpoint file is empty (0 bytes)")
    if looks_like_safetensors(head):
        raise CheckpointError(
            f"{path}: is a safetensors file without the .safetensors extension; rename it to "
            f"{path.with_suffix('.safetensors').name}"
        )
    # another format's bytes read as pickle opcodes "asking for code": named as what it is
    foreign = _foreign_format(head) or _SUFFIXES.get(path.suffix.lower())
    if foreign is not None:
        raise CheckpointError(
            f"{path}: not a readable checkpoint: it is {foreign}, not a PyTorch file (a zip "
            "archive or a pickle of tensors)"
        )
    try:
        with torch.serialization.safe_globals(_numpy_globals()), warnings.catch_warnings():
            # torch warns of a pickle protocol above 2 before refusing or loading the file:
            # a line of its own ahead of the one-line outcome (the file is checked anyway)
            warnings.filterwarnings("ignore", "Detected pickle protocol", UserWarning)
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        detail = _unpickler_detail(str(exc))
        if _REFUSED.search(detail) and not _garbage_opcode(detail):
            raise CheckpointError(
                f"{path}: refused to load: the file asks to run code or build objects other "
                f"than tensors ({detail}); only weights are loaded"
            ) from None
        raise CheckpointError(f"{path}: not a readable checkpoint ({detail})") from None
    except Exception as exc:  # torch raises many types for corrupt or truncated files
        raise CheckpointError(f"{path}: not a readable checkpoint ({_first_line(exc)})") from None


_SIGNATURES = {
    b"\x89PNG": "a PNG image",
    b"\xff\xd8": "a JPEG image",
    b"\x93NUMPY": "a NumPy .npy array",
    b"\x1f\x8b": "a gzip file",
    b"\x89HDF": "an HDF5 file (Keras?)",
}


# formats named by their extension where their bytes do not tell (ONNX is protobuf; JSON and
# YAML are text, as a protocol-0 pickle is): read as pickles they gave "Unsupported operand 8"
_SUFFIXES = {
    ".onnx": "an ONNX model (flowgru export writes these from a .safetensors or .pt)",
    ".json": "a JSON file",
    ".yaml": "a YAML file (a config? train takes it with --config)",
    ".yml": "a YAML file (a config? train takes it with --config)",
}


def _foreign_format(head: bytes) -> str | None:
    """What the file is where its first bytes are another format's signature (None: maybe a
    PyTorch file; a protocol-0 pickle starts with any ASCII opcode, so text is not foreign)."""
    for start, what in _SIGNATURES.items():
        if head.startswith(start):
            return what
    return None


# what torch's weights-only unpickler says when a pickle asks for more than data: a global
# (a function or class, blocked module or not), an opcode that builds objects, a foreign
# persistent id
_REFUSED = re.compile(
    r"^global |unsupported operand|persistent_load|can only build|unsupported class|"
    r"trying to (load|call|build)",
    re.IGNORECASE,
)


def _garbage_opcode(detail: str) -> bool:
    """True for "Unsupported operand N" where N is no pickle opcode at all: a damaged or
    foreign file, not a pickle asking for code."""
    import pickletools

    found = re.match(r"unsupported operand (\d+)", detail, re.IGNORECASE)
    if not found:
        return False
    codes = {ord(op.code) if isinstance(op.code, str) else op.code for op in pickletools.opcodes}
    return int(found.group(1)) not in codes


def _unpickler_detail(message: str) -> str:
    """The one fact in torch's many-line weights-only error, without its advice (which is
    to re-run with ``weights_only=False``, i.e. to run the code)."""
    found = re.search(r"GLOBAL\s*:?\s*(?:GLOBAL\s+)?([\w.]+)", message)
    if found:
        return f"global {found.group(1)}"
    if "WeightsUnpickler error:" in message:
        tail = message.split("WeightsUnpickler error:", 1)[1]
        lines = [line.strip() for line in tail.splitlines() if line.strip()]
        if lines:
            return lines[0][:160]
    lines = [
        line.strip()
        for line in message.splitlines()
        if line.strip() and "weights_only" not in line and "torch.load" not in line
    ]
    return (lines[0] if lines else "not a weights-only pickle")[:160]


def _first_line(exc: BaseException) -> str:
    """The first line of a library's error, to its first sentence's end where that line is
    long (torch's zip errors run on into advice)."""
    lines = [line.strip() for line in str(exc).strip().splitlines() if line.strip()]
    line = lines[0] if lines else type(exc).__name__
    if "failed finding central directory" in line:  # the end of the zip archive is missing
        return "its zip archive has no central directory: the file is cut short or damaged"
    if len(line) > 200:
        end = line.find(". ", 0, 200)
        line = line[: end + 1] if end > 0 else line[:200] + "…"
    return line
