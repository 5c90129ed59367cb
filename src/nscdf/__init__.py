"""nscdf: learned signed configuration distance functions and the PBRM planner."""

from nscdf.world import Obstacle, World

__version__ = "0.1.0"
__all__ = ["Obstacle", "World", "__version__"]
