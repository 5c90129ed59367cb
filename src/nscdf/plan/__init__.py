"""nscdf.plan: PBRM roadmap, queries, corridor program (PBRM*) and planner results.

Example:
    >>> import numpy as np
    >>> from nscdf.plan import SphereWorldField, build_roadmap, PBRMPlanner
    >>> field = SphereWorldField(np.array([[0.0, 0.0]]), np.array([0.4]))
    >>> lo, hi = -np.ones(2), np.ones(2)
    >>> planner = PBRMPlanner(field, lo, hi, build_roadmap(field, lo, hi, n_balls=60, rng=0))
    >>> planner.plan(np.array([-0.8, 0.0]), np.array([0.8, 0.0])).success
    True
"""

from nscdf.plan.analytic import BoxWorldField, SphereWorldField
from nscdf.plan.corridor import CorridorSolution, CorridorSolver
from nscdf.plan.field import DistanceField
from nscdf.plan.pbrm import PBRMPlanner
from nscdf.plan.query import RoadmapGraph
from nscdf.plan.result import PlanResult, failure, path_length
from nscdf.plan.roadmap import EDGE_BALL, EDGE_POLYTOPE, Roadmap, build_roadmap
from nscdf.plan.tracing import effective_radius, segment_free, segments_free

__all__ = [
    "EDGE_BALL",
    "EDGE_POLYTOPE",
    "BoxWorldField",
    "CorridorSolution",
    "CorridorSolver",
    "DistanceField",
    "PBRMPlanner",
    "PlanResult",
    "Roadmap",
    "RoadmapGraph",
    "SphereWorldField",
    "build_roadmap",
    "effective_radius",
    "failure",
    "path_length",
    "segment_free",
    "segments_free",
]
