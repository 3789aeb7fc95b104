"""Domain errors, raised below the API layer and turned into HTTP answers only there."""


class EmbodyError(Exception):
    """Base class of the project's own errors."""


class DeviceNotConnectedError(EmbodyError):
    """A driver was used before `connect()` or after `disconnect()`."""


class UnknownRobotError(EmbodyError, KeyError):
    """A robot name that is not registered; the message lists the ones that are."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


class UnknownProfileError(EmbodyError, KeyError):
    """An operator profile number that does not exist; the message lists the ones that do."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class BundleError(EmbodyError, ValueError):
    """A model bundle that cannot be loaded: the message names what does not match."""


class DatasetError(EmbodyError, ValueError):
    """A dataset file that is missing, foreign or corrupt."""


class FormatError(EmbodyError, ValueError):
    """A motion file that cannot be read: the message names the line, frame or field."""
