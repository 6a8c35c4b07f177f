"""Exception hierarchy of the vision package.

Every error raised on purpose by ``biped_vision`` derives from :class:`VisionError`,
so a front end can catch one class.  Messages carry the offending value.

A *lost* track (target out of view, too few points, a diverged solve) is not an
error: it is reported by :class:`biped_vision.estimator.PoseEstimate` (``lost`` and
``reason``), because it is an expected event of a walk.
"""


class VisionError(Exception):
    """Base class of every error the vision package raises on purpose."""


class VisionConfigError(VisionError):
    """A camera, rig, target or estimator parameter is malformed or out of range.

    ``field`` names the parameter (``camera.fx``, ``estimator.frame_rate_hz``),
    ``value`` is the value given.
    """

    def __init__(self, field: str, message: str, value=None):
        self.field = field
        self.value = value
        super().__init__(f"{field}: {message} (got {value!r})")


class VisionInputError(VisionError):
    """An array passed to a call has the wrong shape, non-finite entries, is not a
    rotation matrix, or names a model point that does not exist.

    ``field`` names the argument, ``value`` is (a summary of) what was given.
    """

    def __init__(self, field: str, message: str, value=None):
        self.field = field
        self.value = value
        super().__init__(f"{field}: {message} (got {value!r})")


class FrameTimingError(VisionError):
    """A time stamp is not an integer number of nanoseconds, or time went backwards."""

    def __init__(self, message: str, value=None):
        self.value = value
        super().__init__(f"{message} (got {value!r})")
