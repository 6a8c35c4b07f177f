"""Exception hierarchy of the controller package."""

from biped_sim.errors import BipedSimError


class ControlError(BipedSimError):
    """A controller parameter or input is invalid (the message carries the value)."""
