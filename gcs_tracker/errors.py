"""The exceptions of gcs_tracker: one module, one root class."""


class GcsTrackerError(Exception):
    """Root of every error this package raises on purpose."""


class ConfigError(GcsTrackerError, ValueError):
    """A parameter or configuration file is invalid."""


class InputError(GcsTrackerError, ValueError):
    """An input (fix, trace, packet) is malformed or physically impossible."""


class TraceError(InputError):
    """A GPS trace file cannot be read or holds no usable track."""


class LinkError(GcsTrackerError):
    """The vehicle link failed (no heartbeat, command refused, timeout)."""
