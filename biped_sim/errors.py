"""Exception hierarchy of the simulation core.

Every error raised on purpose by ``biped_sim`` derives from :class:`BipedSimError`,
so a command-line front end can catch one class and print a one-line message
instead of a traceback.  Messages carry the offending value.
"""


class BipedSimError(Exception):
    """Base class of every error the simulation core raises on purpose."""


class ConfigError(BipedSimError):
    """A model configuration file is missing, malformed or out of range.

    ``field`` is the dotted path of the offending entry (``paper.links.head.mass``),
    ``value`` the value found there (or ``None`` when it is missing).
    """

    def __init__(self, field: str, message: str, value=None):
        self.field = field
        self.value = value
        super().__init__(f"{field}: {message}")


class ModelError(BipedSimError):
    """A request does not fit the model (unknown root, link or point name)."""


class StateError(BipedSimError):
    """A state vector has the wrong shape or non-finite entries."""
