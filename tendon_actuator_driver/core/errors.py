"""The package's error hierarchy."""


class TendonActuatorError(Exception):
    """Base of every error this package raises on purpose."""


class ConfigurationError(TendonActuatorError, ValueError):
    """A configuration value is missing, of the wrong type or out of range."""


class BusError(TendonActuatorError):
    """The transport to the actuators failed (CAN bus down, bus-off, no such channel)."""


class DeviceFaultError(TendonActuatorError):
    """An actuator board reported a fault; `code` holds its fault bits."""

    def __init__(self, message: str, code: int = 0) -> None:
        super().__init__(message)
        self.code = code
