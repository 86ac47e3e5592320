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
