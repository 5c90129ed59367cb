"""Robot systems: URDF/SRDF assets, planned coordinates, kinematics and the registry.

Example:
    >>> from nscdf import systems
    >>> systems.names()
    ['sc3', 'sc4', 'mr', 'wd', 'arm6']
"""

from nscdf.systems.registry import DEFAULT_OBSTACLE_RANGES, FreeSpaceError, System, get, names

__all__ = ["DEFAULT_OBSTACLE_RANGES", "FreeSpaceError", "System", "get", "names"]
