"""Exceptions that the CLI turns into one clear line on stderr and a non-zero exit."""


class UavflowError(Exception):
    """A user-facing error: bad input, bad config, a file that fails validation."""


class FlowValidationError(UavflowError):
    """A flow file does not meet the data contract (README, "Flow data: the on-disk contract")."""


class ConfigError(UavflowError):
    """A configuration is invalid (unknown key, wrong type, impossible value)."""
