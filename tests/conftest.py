"""Shared fixtures: every RNG seeded, outputs under tmp_path."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def repair_counts():
    """``count(plain, fixed, queries, exact, world)``: the same queries to a PBRM planner
    without lazy repair and to one with it; returns (paths python-fcl rejected from
    ``plain``, rejected from ``fixed``, answers of ``fixed`` that repaired), asserting
    that a repair's time is counted and that every accepted path of ``fixed`` is free."""
    from nscdf.plan.api import verify_path

    def count(plain, fixed, queries, exact, world) -> tuple[int, int, int]:
        rejected_plain = rejected_fixed = repaired = 0
        for a, b in queries:
            r0 = plain.plan(a, b)
            rejected_plain += bool(r0.success and r0.fcl_collision_free is False)
            r1 = fixed.plan(a, b)
            rejected_fixed += bool(r1.success and r1.fcl_collision_free is False)
            if "repair" in r1.phases_ms:
                repaired += 1
                assert r1.phases_ms["repair"] > 0 and r1.time_ms > r1.phases_ms["repair"]
            if r1.success and r1.fcl_collision_free:
                assert verify_path(exact, world, r1.path, 0.01)
        return rejected_plain, rejected_fixed, repaired

    return count


@pytest.fixture
def same_answer():
    """``check(r1, r2)``: two :class:`~nscdf.plan.PlanResult` answers to one query are the
    same (a one-call query against the steps it composes): success, message, collision-check
    count, the exact verdict and the phases' names, and for a success the path and length
    bit for bit, with the phases within the answer's time."""

    def check(r1, r2) -> None:
        assert (r1.success, r1.message, r1.n_collision_checks) == (
            r2.success, r2.message, r2.n_collision_checks)
        assert r1.fcl_collision_free == r2.fcl_collision_free
        assert set(r1.phases_ms) == set(r2.phases_ms)
        if r1.success:
            np.testing.assert_array_equal(r1.path, r2.path)
            assert r1.length == r2.length
            assert r1.time_ms >= sum(v for k, v in r1.phases_ms.items() if k != "repair")

    return check


@pytest.fixture
def drop_edges():
    """``drop(roadmap, *planners)``: each :class:`~nscdf.plan.PBRMPlanner` searches
    ``roadmap``'s balls without any edge from now on (its tables and one-call arguments
    rebuilt), so that linked ends the roadmap keeps apart fail."""
    from dataclasses import replace

    from nscdf.plan.query import RoadmapGraph

    def drop(roadmap, *planners) -> None:
        e = roadmap.edges.reshape(-1, 2)
        bare = replace(roadmap, edges=e[:0], edge_kinds=roadmap.edge_kinds[:0], chain_ptr=None,
                       chain_centres=None, chain_radii=None)
        for p in planners:
            p.graph = RoadmapGraph(bare)
            p._fused = p._fused_arguments()

    return drop
