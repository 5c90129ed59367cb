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
