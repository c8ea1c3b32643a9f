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


class CommandLostError(LinkError):
    """The vehicle left our attitude control (another mode, or disarmed) after we took it.

    ``reason`` says what the vehicle now reports (``"mode AUTO.LOITER"``, ``"disarmed"``).
    The link has stopped streaming setpoints and commands nothing more by itself.
    """

    def __init__(self, reason: str) -> None:
        super().__init__(f"command lost: {reason}")
        self.reason = reason


class FixRejectedError(InputError):
    """A target fix was refused at the input edge.

    ``reason`` is a stable, machine-readable code (``malformed_json``, ``schema``, ``nan``,
    ``out_of_range``, ``unknown_field``, ``too_large``, ``bad_topic``, ``from_future``,
    ``from_past``, ``duplicate``, ``out_of_order``, ...; see docs/MQTT.md) that the
    service counts; the message says what exactly was wrong.
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason = reason
        self.detail = message


class BrokerError(GcsTrackerError):
    """The MQTT broker connection failed (refused, lost, or an operation timed out)."""


class BrokerRefusedError(BrokerError):
    """The MQTT broker refused this client's credentials (bad username/password, not
    authorised): retrying cannot help."""


class ToolError(GcsTrackerError):
    """A tool (demo, latency bench) could not start or run one of its child processes."""


class DemoError(ToolError):
    """A demo process failed to start, or the session produced nothing to score."""


class FailsafeUncoveredError(LinkError):
    """ArduCopter would not catch the tracker's death (its GCS failsafe is off, or watches
    another system id): the tracker takes no command of it.

    ``reason`` says which parameter is why (``"FS_GCS_ENABLE = 0: ..."``); the message adds
    the risk and the ways out (``domain.gcs_failsafe``).
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason
