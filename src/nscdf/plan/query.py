"""Graph search over a PBRM roadmap with temporary start and goal vertices (paper Sec. 4.2,
"Query phase").

The roadmap graph is fixed, so its adjacency (CSR, Euclidean edge weights between centres)
is built once. Per query, the start and goal become two virtual vertices linked to the
roadmap vertices they connect to. Two exact shortest-path searches are provided:

* :meth:`RoadmapGraph.astar`: A* with the Euclidean heuristic (admissible and consistent,
  since edge weights are Euclidean distances), heapq over precomputed adjacency lists;
* :meth:`RoadmapGraph.apsp_search`: uses all-pairs shortest paths precomputed at
  construction (Dijkstra from every vertex, scipy), so a query is one vectorised minimum
  over ``(start links) x (goal links)`` plus path reconstruction. It returns a path of the
  same (optimal) cost as A* and avoids Python per-vertex loops; it is the default for
  roadmaps up to ``apsp_max_vertices``.

Example:
    >>> import numpy as np
    >>> from nscdf.plan.roadmap import Roadmap
    >>> c = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    >>> rm = Roadmap(c, np.full(3, 0.6), np.array([[0, 1], [1, 2]]), np.zeros(2, np.int8),
    ...              -np.ones(2), 3 * np.ones(2))
    >>> g = RoadmapGraph(rm)
    >>> g.apsp_search(np.array([0]), np.array([0.0]), np.array([2]), np.array([0.0]), None)
    ([0, 1, 2], 2.0)
"""

from __future__ import annotations

import heapq
import logging

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from nscdf.plan._kernels import best_pair, predecessor_path
from nscdf.plan.roadmap import Roadmap

__all__ = ["RoadmapGraph"]

logger = logging.getLogger(__name__)


class RoadmapGraph:
    """Fixed CSR adjacency of a roadmap plus optional all-pairs shortest paths.

    Args:
        roadmap: the PBRM roadmap.
        apsp_max_vertices: precompute all-pairs shortest paths when ``m`` is at most this
            (memory ``2 m^2`` floats); otherwise only A* is available.

    Attributes:
        adjacency: (m, m) symmetric CSR matrix of edge lengths ``|c_i - c_j|``.
        dist: (m, m) shortest-path lengths or None.
        pred: (m, m) int32 predecessor matrix (``-9999`` = none) or None.
        labels: (m,) connected component of each vertex.
    """

    def __init__(self, roadmap: Roadmap, apsp_max_vertices: int = 4000) -> None:
        self.centres = roadmap.centres
        m = roadmap.n_balls
        self.m = m
        e = roadmap.edges.reshape(-1, 2)
        w = np.linalg.norm(self.centres[e[:, 0]] - self.centres[e[:, 1]], axis=1)
        # tiny positive floor: csgraph treats explicit zeros as missing edges
        w = np.maximum(w, 1e-12)
        rows = np.concatenate([e[:, 0], e[:, 1]])
        cols = np.concatenate([e[:, 1], e[:, 0]])
        self.adjacency = csr_matrix((np.concatenate([w, w]), (rows, cols)), shape=(m, m))
        self.adjacency.sum_duplicates()
        self._indptr = self.adjacency.indptr.tolist()
        self._indices = self.adjacency.indices.tolist()
        self._weights = self.adjacency.data.tolist()
        #: (m,) connected component of each vertex
        self.labels = connected_components(self.adjacency, directed=False)[1] if m else np.zeros(0, np.int32)
        self.dist = self.pred = None
        if 0 < m <= apsp_max_vertices:
            self.dist, self.pred = dijkstra(
                self.adjacency, directed=False, return_predecessors=True
            )

    @property
    def has_apsp(self) -> bool:
        """Whether :meth:`apsp_search` is available."""
        return self.dist is not None

    def apsp_search(
        self,
        start_nodes: np.ndarray,
        start_w: np.ndarray,
        goal_nodes: np.ndarray,
        goal_w: np.ndarray,
        direct: float | None,
    ) -> tuple[list[int], float] | None:
        """Shortest start-goal path using the precomputed all-pairs distances.

        Args:
            start_nodes: (S,) roadmap vertices linked to the start.
            start_w: (S,) link lengths.
            goal_nodes: (G,) roadmap vertices linked to the goal.
            goal_w: (G,) link lengths.
            direct: length of a direct start-goal link, or None.

        Returns:
            ``(roadmap vertex sequence, total length)`` (empty sequence = direct link), or
            None when start and goal are not connected.
        """
        if self.dist is None:
            raise RuntimeError("all-pairs shortest paths were not precomputed")
        best_cost = np.inf if direct is None else float(direct)
        best: list[int] | None = [] if direct is not None else None
        if len(start_nodes) and len(goal_nodes):
            cost, i, j = best_pair(self.dist, np.asarray(start_nodes, dtype=np.int64),
                                   np.asarray(start_w, dtype=float),
                                   np.asarray(goal_nodes, dtype=np.int64),
                                   np.asarray(goal_w, dtype=float))
            if cost < best_cost:
                s, g = int(start_nodes[i]), int(goal_nodes[j])
                best, best_cost = predecessor_path(self.pred[s], s, g).tolist(), float(cost)
        return None if best is None else (best, best_cost)

    def astar(
        self,
        start: np.ndarray,
        goal: np.ndarray,
        start_nodes: np.ndarray,
        start_w: np.ndarray,
        goal_nodes: np.ndarray,
        goal_w: np.ndarray,
        direct: float | None,
    ) -> tuple[list[int], float] | None:
        """A* from the virtual start to the virtual goal (Euclidean heuristic).

        Args:
            start: (D,) start configuration; goal: (D,) goal configuration.
            start_nodes, start_w, goal_nodes, goal_w, direct: as in :meth:`apsp_search`.

        Returns:
            ``(roadmap vertex sequence, total length)`` or None when not connected.
        """
        m = self.m
        src, dst = m, m + 1
        h = np.linalg.norm(self.centres - goal, axis=1).tolist() + [
            float(np.linalg.norm(start - goal)),
            0.0,
        ]
        goal_link = dict(zip(np.asarray(goal_nodes).tolist(), np.asarray(goal_w).tolist()))
        g_score = [np.inf] * (m + 2)
        parent = [-1] * (m + 2)
        closed = [False] * (m + 2)
        g_score[src] = 0.0
        heap = [(h[src], 0.0, src)]
        indptr, indices, weights = self._indptr, self._indices, self._weights
        while heap:
            _, gu, u = heapq.heappop(heap)
            if closed[u]:
                continue
            if u == dst:
                break
            closed[u] = True
            if u == src:
                nbrs = list(zip(np.asarray(start_nodes).tolist(), np.asarray(start_w).tolist()))
                if direct is not None:
                    nbrs.append((dst, float(direct)))
            else:
                lo, hi = indptr[u], indptr[u + 1]
                nbrs = list(zip(indices[lo:hi], weights[lo:hi]))
                if u in goal_link:
                    nbrs.append((dst, goal_link[u]))
            for v, w in nbrs:
                gv = gu + w
                if gv < g_score[v] and not closed[v]:
                    g_score[v] = gv
                    parent[v] = u
                    heapq.heappush(heap, (gv + h[v], gv, v))
        if not np.isfinite(g_score[dst]):
            return None
        nodes = []
        v = parent[dst]
        while v != src:
            nodes.append(v)
            v = parent[v]
        nodes.reverse()
        return nodes, float(g_score[dst])
