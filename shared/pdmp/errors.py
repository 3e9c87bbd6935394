"""Exception types of the core library. Every bad input raises one of these with a message naming
what is wrong (the joint, the file, the field)."""


class PdmpError(Exception):
    """Base class of every error pdmp raises on purpose."""


class RobotError(PdmpError):
    """Unknown robot, unreadable URDF/SRDF, bad planning-joint selection."""


class ConfigurationError(PdmpError, ValueError):
    """A joint configuration of the wrong length, with NaN/inf, or outside the joint limits."""


class SceneError(PdmpError, ValueError):
    """A malformed scene file or an unknown scene name."""


class MapError(PdmpError, ValueError):
    """Bad occupancy data or weights (wrong schema version, shapes, NaN, labels other than 0/1)."""


class PlanningError(PdmpError):
    """A planner was misconfigured (unknown planner name, bad budget)."""


class TimingError(PdmpError, ValueError):
    """A path could not be timed (a time-parameterisation library refused it); the path itself stands."""
