"""The exceptions of sim_vehicle: one module, one root class (no gcs_tracker import)."""


class SimVehicleError(Exception):
    """Root of every error this package raises on purpose."""


class ParamError(SimVehicleError, ValueError):
    """A model parameter or a command-line option is invalid."""


class StateError(SimVehicleError, ValueError):
    """A vehicle state or command has the wrong shape or is not finite."""


class LinkSpecError(SimVehicleError, ValueError):
    """A connection string (e.g. ``udpin:127.0.0.1:14550``) cannot be parsed."""
