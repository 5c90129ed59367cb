"""MCAP run logs: round trip, schemas, metadata, validation and atomic writes."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from nscdf.bench.log import (
    QUERY_FIELDS,
    RunLogWriter,
    read_metadata,
    read_queries,
    read_runs,
    read_schemas,
    read_worlds,
    run_metadata,
    validate_query,
)
from nscdf.plan.result import PlanResult, failure, path_length

pytestmark = pytest.mark.timeout(60)

PARAMS = {"benchmark": {"worlds": 2, "queries": 3, "prm_star_time": 0.2}, "seed": 7}


def _worlds():
    return [
        {
            "world_id": 0,
            "system": "sc3",
            "obstacles": [
                {"family": "sphere", "g": [0.3, 0.1, 0.2, 0.05]},
                {"family": "sphere", "g": [-0.2, 0.25, 0.1, 0.08]},
            ],
        },
        {
            "world_id": 1,
            "system": "sc3",
            "obstacles": [{"family": "sphere", "g": [0.1, 0, 0, 0.1]}],
        },
    ]


def _query(world_id, query_id, success=True, corridor=True):
    rng = np.random.default_rng(100 * world_id + query_id)
    start, goal = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3)
    if success:
        path = np.vstack([start, rng.uniform(-1, 1, (2, 3)), goal])
        length = path_length(path)
    else:
        path, length = np.zeros((0, 3)), None
    return {
        "world_id": world_id,
        "query_id": query_id,
        "system": "sc3",
        "planner": "pbrm",
        "start": start.tolist(),
        "goal": goal.tolist(),
        "success": success,
        "path": path.tolist(),
        "length": length,
        "time_ms": 1.25 + query_id,
        "phases_ms": {"connect": 0.5, "search": 0.25 + query_id},
        "fcl_collision_free": True if success else None,
        "n_collision_checks": 40 + query_id,
        "corridor": (
            {"centres": path[:2].tolist(), "radii": [0.1, 0.2]} if success and corridor else None
        ),
    }


def _write_run(path):
    queries = [_query(0, 0), _query(0, 1, corridor=False), _query(0, 2, success=False)]
    queries += [_query(1, 0), _query(1, 1)]
    with RunLogWriter(path, run_metadata(PARAMS)) as log:
        for w in _worlds():
            log.write_world(w)
        for q in queries:
            log.write_query(q)
    return queries


def test_round_trip_queries_worlds_metadata(tmp_path):
    f = tmp_path / "runs" / "pbrm.mcap"  # parent created by the writer
    written = _write_run(f)
    assert f.is_file()
    assert not [p for p in f.parent.iterdir() if p.name.endswith(".tmp")]

    df = read_queries(f)
    assert len(df) == len(written)
    assert list(df.columns[: len(QUERY_FIELDS)]) == list(QUERY_FIELDS)
    assert {"message", "phases_ms.connect", "phases_ms.search"} <= set(df.columns)
    for (_, row), q in zip(df.iterrows(), written):
        for key in (
            "world_id",
            "query_id",
            "system",
            "planner",
            "success",
            "time_ms",
            "phases_ms",
            "fcl_collision_free",
            "n_collision_checks",
            "corridor",
        ):
            assert row[key] == q[key], key
        np.testing.assert_array_equal(row["start"], q["start"])
        np.testing.assert_array_equal(row["goal"], q["goal"])
        assert row["path"].shape == (len(q["path"]), 3)
        np.testing.assert_array_equal(row["path"], np.asarray(q["path"]).reshape(-1, 3))
        if q["length"] is None:
            assert math.isnan(row["length"])
        else:
            assert row["length"] == q["length"]
        assert row["phases_ms.search"] == q["phases_ms"]["search"]

    failed = df[~df["success"]].iloc[0]
    assert failed["path"].shape == (0, 3) and failed["corridor"] is None
    assert failed["fcl_collision_free"] is None

    worlds = read_worlds(f)
    assert list(worlds["world_id"]) == [0, 1]
    assert list(worlds["n_obstacles"]) == [2, 1]
    assert worlds.iloc[0]["obstacles"] == _worlds()[0]["obstacles"]

    meta = read_metadata(f)
    assert len(meta["git_revision"]) in (40, 64) or meta["git_revision"] == "unknown"
    assert meta["params_hash"] == run_metadata(PARAMS)["params_hash"]
    assert meta["versions.mcap"] != "not installed"
    assert meta["versions.numpy"] == np.__version__


def test_schema_per_channel(tmp_path):
    f = tmp_path / "a.mcap"
    _write_run(f)
    schemas = read_schemas(f)
    assert set(schemas) == {"/world", "/query"}
    for s in schemas.values():
        assert s["message_encoding"] == "json"
        assert s["schema_encoding"] == "jsonschema"
        assert s["schema"]["type"] == "object"
    assert set(schemas["/query"]["schema"]["required"]) == set(QUERY_FIELDS)
    assert set(schemas["/world"]["schema"]["required"]) == {"world_id", "system", "obstacles"}


def test_write_result_from_plan_result(tmp_path):
    f = tmp_path / "prm.mcap"
    path = np.array([[0.0, 0.0], [0.5, 0.5], [1.0, 0.0]])
    ok = PlanResult(
        success=True,
        path=path,
        length=path_length(path),
        time_ms=2.0,
        phases_ms={"connect": 1.0, "search": 1.0},
        planner="prm",
        n_collision_checks=12,
    )
    bad = failure("prm", 2, 3.0, "goal not connected", n_collision_checks=5)
    with RunLogWriter(f, run_metadata({})) as log:
        log.write_result(ok, world_id=0, query_id=0, system="mr", start=path[0], goal=path[-1])
        log.write_result(bad, world_id=0, query_id=1, system="mr", start=[0, 0], goal=[1, 1])
    df = read_queries(f)
    assert list(df["planner"]) == ["prm", "prm"]
    assert list(df["success"]) == [True, False]
    assert df.loc[0, "length"] == pytest.approx(path_length(path))
    assert math.isnan(df.loc[1, "length"])
    assert df.loc[1, "message"] == "goal not connected"
    assert df.loc[0, "message"] == ""
    assert df.loc[1, "path"].shape == (0, 2)
    assert df.loc[0, "corridor"] is None


def test_read_runs_concatenates_glob_and_list(tmp_path):
    _write_run(tmp_path / "sc3" / "pbrm.mcap")
    _write_run(tmp_path / "sc4" / "pbrm.mcap")
    df = read_runs(str(tmp_path / "*" / "*.mcap"))
    assert len(df) == 10 and df["file"].nunique() == 2
    assert {"git_revision", "params_hash"} <= set(df.columns)
    df2 = read_runs([tmp_path / "sc3" / "pbrm.mcap", tmp_path / "sc4"])
    pd.testing.assert_series_equal(df["query_id"], df2["query_id"])
    with pytest.raises(FileNotFoundError):
        read_runs(str(tmp_path / "nothing" / "*.mcap"))


@pytest.mark.parametrize(
    "mutate, needle",
    [
        (lambda q: q.pop("goal"), "goal"),
        (lambda q: (q.pop("length"), q.pop("corridor")), "length, corridor"),
        (lambda q: q.update(extra=1), "extra"),
        (lambda q: q.update(goal=[0.0, 1.0]), "goal"),
        (lambda q: q.update(path=[[0.0, 1.0]]), "path"),
        (lambda q: q.update(success="yes"), "success"),
        (lambda q: q.update(time_ms=float("nan")), "time_ms"),
        (lambda q: q.update(n_collision_checks=-1), "n_collision_checks"),
        (lambda q: q.update(corridor={"centres": [[0, 0, 0]]}), "radii"),
        (lambda q: q.update(length=None), "length"),
    ],
)
def test_bad_query_rejected(tmp_path, mutate, needle):
    q = _query(0, 0)
    mutate(q)
    with pytest.raises(ValueError, match=needle):
        validate_query(q)
    f = tmp_path / "bad.mcap"
    with RunLogWriter(f, run_metadata({})) as log, pytest.raises(ValueError, match=needle):
        log.write_query(q)
    assert read_queries(f).empty


def test_write_world_object_with_to_dict(tmp_path):
    class FakeWorld:  # same shape as nscdf.world.World.to_dict()
        def to_dict(self):
            return {"system": "wd", "obstacles": [{"family": "box", "g": [0, 0, 0, 1, 1, 1]}]}

    f = tmp_path / "w.mcap"
    with RunLogWriter(f, run_metadata({})) as log:
        log.write_world(FakeWorld(), world_id=4)
    w = read_worlds(f)
    assert list(w["world_id"]) == [4] and w.loc[0, "obstacles"][0]["family"] == "box"


def test_bad_world_and_metadata_rejected(tmp_path):
    with pytest.raises(ValueError, match="missing keys: git_revision"):
        RunLogWriter(tmp_path / "x.mcap", {"params_hash": "0"})
    with RunLogWriter(tmp_path / "w.mcap", run_metadata({})) as log:
        with pytest.raises(ValueError, match="obstacles"):
            log.write_world({"world_id": 0, "system": "sc3"})
        with pytest.raises(ValueError, match=r"obstacles\[0\].*g"):
            log.write_world({"world_id": 0, "system": "sc3", "obstacles": [{"family": "box"}]})


def test_atomic_write_leaves_no_partial_file(tmp_path):
    f = tmp_path / "runs" / "prm.mcap"
    with pytest.raises(RuntimeError, match="boom"), RunLogWriter(f, run_metadata(PARAMS)) as log:
        log.write_world(_worlds()[0])
        log.write_query(_query(0, 0))
        raise RuntimeError("boom")
    assert not f.exists()
    assert list(f.parent.iterdir()) == []

    # an existing good file survives a failed rewrite
    _write_run(f)
    before = f.read_bytes()
    with pytest.raises(RuntimeError), RunLogWriter(f, run_metadata(PARAMS)) as log:
        log.write_query(_query(0, 0))
        raise RuntimeError("crash")
    assert f.read_bytes() == before
    assert len(read_queries(f)) == 5


def test_run_metadata_offline(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # not a git work tree
    meta = run_metadata({"b": 1, "a": [1, 2]})
    assert meta["git_revision"] == "unknown"
    assert all(isinstance(v, str) for v in meta.values())
    assert meta["params_hash"] == run_metadata({"a": [1, 2], "b": 1})["params_hash"]
    assert meta["params_hash"] != run_metadata({"a": [1, 2], "b": 2})["params_hash"]
    json.dumps(meta)
