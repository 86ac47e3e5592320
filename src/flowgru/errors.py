"""Errors that reach the user: each says which file or input is wrong and what was expected."""


class FlowGRUError(Exception):
    """Base class; the CLI prints these as one clear line instead of a traceback."""


class DataError(FlowGRUError, ValueError):
    """A data file is missing, unreadable, truncated or of the wrong format or size."""


class ConfigError(FlowGRUError, ValueError):
    """A configuration key or value is unknown or of the wrong type."""


class CheckpointError(FlowGRUError, ValueError):
    """A checkpoint cannot be read, or belongs to another variant or width."""


class InputError(FlowGRUError, ValueError):
    """A tensor passed to the model has the wrong shape, device, dtype or non-finite values."""


def out_of_memory(exc: BaseException) -> str | None:
    """The one line of an allocation failure (OpenCV's ``Insufficient memory``, NumPy's or
    Python's MemoryError, PyTorch's CPU allocator), else None."""
    if isinstance(exc, MemoryError):
        return str(exc).splitlines()[0][:160] if str(exc) else "MemoryError"
    text = str(exc)
    import cv2

    allocation = "Insufficient memory" in text or "Failed to allocate" in text
    if isinstance(exc, cv2.error) and allocation:
        import re

        found = re.search(r"Failed to allocate (\d+) bytes", text)
        size = f"{int(found.group(1)) / (1 << 30):.1f} GiB" if found else "memory"
        return f"OpenCV failed to allocate {size}"
    if isinstance(exc, RuntimeError) and "can't allocate memory" in text:
        return text.splitlines()[0][:160]
    return None
