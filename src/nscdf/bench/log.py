"""MCAP logs of benchmark runs: writer, validation and pandas readers.

File layout (docs/design.md, "MCAP log"): one file per system and planner, JSON message
encoding with a JSON Schema (draft 2020-12) registered for every channel, and one
metadata record named ``run``:

- ``/world``: ``{world_id, system, obstacles: [{family, g}]}``, once per world.
- ``/query``: ``{world_id, query_id, system, planner, start, goal, success, path, length,
  time_ms, phases_ms, fcl_collision_free, n_collision_checks, corridor}`` once per query,
  plus an optional ``message`` (the failure reason). ``corridor`` is ``{centres, radii}`` or
  ``null``; ``length`` is ``null`` when the query failed (JSON has no ``inf``).
- metadata ``run``: string key/values with at least ``git_revision`` and ``params_hash``;
  :func:`run_metadata` produces them plus the library versions (``versions.<dist>``).

Every message is validated before it is written (missing or unexpected keys, wrong types,
inconsistent dimensions raise ``ValueError`` naming the offending fields). Chunks are
zstd-compressed when ``zstandard`` is importable (lz4, then none, otherwise). The file is
written to a temporary sibling and moved into place with ``os.replace`` only when the
writer is closed without an exception, so a crashed run never leaves a partial file at
the final path.

Readers: :func:`read_queries`, :func:`read_worlds`, :func:`read_metadata`,
:func:`read_schemas`, and :func:`read_runs` (several files, a directory or a glob).
"""

from __future__ import annotations

import glob as _glob
import hashlib
import json
import math
import os
import platform
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping
from datetime import UTC, datetime
from importlib import metadata as _importlib_metadata
from pathlib import Path
from typing import Any, Self

import numpy as np
import pandas as pd
from mcap.decoder import DecoderFactory
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from nscdf.plan.result import PlanResult

__all__ = [
    "QUERY_FIELDS",
    "QUERY_SCHEMA",
    "RUN_METADATA_NAME",
    "WORLD_FIELDS",
    "WORLD_SCHEMA",
    "RunLogWriter",
    "read_metadata",
    "read_queries",
    "read_runs",
    "read_schemas",
    "read_worlds",
    "run_metadata",
    "validate_query",
    "validate_world",
]

WORLD_TOPIC = "/world"
QUERY_TOPIC = "/query"
RUN_METADATA_NAME = "run"
MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"

WORLD_FIELDS: tuple[str, ...] = ("world_id", "system", "obstacles")
QUERY_FIELDS: tuple[str, ...] = (
    "world_id",
    "query_id",
    "system",
    "planner",
    "start",
    "goal",
    "success",
    "path",
    "length",
    "time_ms",
    "phases_ms",
    "fcl_collision_free",
    "n_collision_checks",
    "corridor",
)
QUERY_OPTIONAL_FIELDS: tuple[str, ...] = ("message",)
REQUIRED_METADATA_KEYS: tuple[str, ...] = ("git_revision", "params_hash")

# Libraries whose versions go into the ``run`` record (distribution names).
_VERSIONED_DISTRIBUTIONS = (
    "nscdf",
    "numpy",
    "scipy",
    "pandas",
    "mcap",
    "ompl",
    "python-fcl",
    "torch",
    "cvxpy",
    "clarabel",
    "safetensors",
)

_ID = {"type": ["integer", "string"]}
_VECTOR = {"type": "array", "items": {"type": "number"}}
_MATRIX = {"type": "array", "items": _VECTOR}

WORLD_SCHEMA: dict = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "nscdf.World",
    "type": "object",
    "properties": {
        "world_id": _ID,
        "system": {"type": "string"},
        "obstacles": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {"family": {"type": "string"}, "g": _VECTOR},
                "required": ["family", "g"],
                "additionalProperties": False,
            },
        },
    },
    "required": list(WORLD_FIELDS),
    "additionalProperties": False,
}

QUERY_SCHEMA: dict = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "nscdf.Query",
    "type": "object",
    "properties": {
        "world_id": _ID,
        "query_id": _ID,
        "system": {"type": "string"},
        "planner": {"type": "string"},
        "start": _VECTOR,
        "goal": _VECTOR,
        "success": {"type": "boolean"},
        "path": _MATRIX,
        "length": {"type": ["number", "null"], "minimum": 0},
        "time_ms": {"type": "number", "minimum": 0},
        "phases_ms": {"type": "object", "additionalProperties": {"type": "number"}},
        "fcl_collision_free": {"type": ["boolean", "null"]},
        "n_collision_checks": {"type": "integer", "minimum": 0},
        "corridor": {
            "oneOf": [
                {"type": "null"},
                {
                    "type": "object",
                    "properties": {"centres": _MATRIX, "radii": _VECTOR},
                    "required": ["centres", "radii"],
                    "additionalProperties": False,
                },
            ]
        },
        "message": {"type": "string"},
    },
    "required": list(QUERY_FIELDS),
    "additionalProperties": False,
}


# --------------------------------------------------------------------------------------
# run metadata
# --------------------------------------------------------------------------------------


def _git(args: list[str], cwd: str | os.PathLike | None) -> str | None:
    try:
        out = subprocess.run(
            ["git", *args],
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def params_hash(params: Mapping) -> str:
    """SHA-256 of the canonical JSON of ``params`` (sorted keys, compact separators)."""
    blob = json.dumps(params, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


def run_metadata(params: Mapping, repo_dir: str | os.PathLike | None = None) -> dict[str, str]:
    """The ``run`` metadata record for a benchmark run, computed without network access.

    Keys: ``git_revision`` (``git rev-parse HEAD`` in ``repo_dir`` or the current directory,
    ``"unknown"`` if git or the repository is unavailable), ``git_dirty`` (``"true"``,
    ``"false"`` or ``"unknown"``), ``params_hash`` (:func:`params_hash`), ``created_utc``
    (ISO 8601), ``python``, ``platform`` and ``versions.<distribution>`` for the libraries
    that shape the results (``"not installed"`` when absent).

    Args:
        params: the parameters of the run (e.g. the benchmark section of params.yaml as a
            plain dict); anything not JSON-serialisable is hashed through ``str``.
        repo_dir: directory inside the git work tree; default the current directory.
    """
    rev = _git(["rev-parse", "HEAD"], repo_dir)
    status = _git(["status", "--porcelain", "--untracked-files=no"], repo_dir) if rev else None
    meta = {
        "git_revision": rev or "unknown",
        "git_dirty": "unknown" if status is None else ("true" if status else "false"),
        "params_hash": params_hash(params),
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "python": platform.python_version(),
        "platform": platform.platform(),
    }
    for dist in _VERSIONED_DISTRIBUTIONS:
        try:
            meta[f"versions.{dist}"] = _importlib_metadata.version(dist)
        except _importlib_metadata.PackageNotFoundError:
            meta[f"versions.{dist}"] = "not installed"
    return meta


# --------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------


def _plain(x: Any) -> Any:
    """numpy arrays/scalars -> lists/Python scalars, recursively (mappings and sequences)."""
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x)
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _check_keys(kind: str, msg: Any, required: Iterable[str], optional: Iterable[str] = ()):
    if not isinstance(msg, Mapping):
        raise ValueError(f"{kind} message must be a mapping, got {type(msg).__name__}")
    required = tuple(required)
    missing = [k for k in required if k not in msg]
    if missing:
        raise ValueError(f"{kind} message is missing keys: {', '.join(missing)}")
    allowed = set(required) | set(optional)
    unexpected = sorted(str(k) for k in msg if k not in allowed)
    if unexpected:
        raise ValueError(f"{kind} message has unexpected keys: {', '.join(unexpected)}")


def _vector(kind: str, name: str, v: Any, dim: int | None = None) -> list[float]:
    if not isinstance(v, list) or not all(_is_number(x) for x in v):
        raise ValueError(f"{kind}.{name} must be a list of finite numbers")
    if dim is not None and len(v) != dim:
        raise ValueError(f"{kind}.{name} has {len(v)} entries, expected {dim}")
    return [float(x) for x in v]


def _matrix(kind: str, name: str, m: Any, dim: int) -> list[list[float]]:
    if not isinstance(m, list):
        raise ValueError(f"{kind}.{name} must be a list of rows")
    return [_vector(kind, f"{name}[{i}]", row, dim) for i, row in enumerate(m)]


def _check_id(kind: str, name: str, v: Any) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, str)):
        raise ValueError(f"{kind}.{name} must be an int or a str, got {type(v).__name__}")


def validate_world(message: Mapping) -> dict:
    """Check a ``/world`` message and return its JSON-ready copy (raises ``ValueError``)."""
    msg = _plain(message)
    kind = "world"
    _check_keys(kind, msg, WORLD_FIELDS)
    _check_id(kind, "world_id", msg["world_id"])
    if not isinstance(msg["system"], str) or not msg["system"]:
        raise ValueError("world.system must be a non-empty str")
    obstacles = msg["obstacles"]
    if not isinstance(obstacles, list):
        raise ValueError("world.obstacles must be a list of {family, g}")
    out = []
    for i, ob in enumerate(obstacles):
        _check_keys(f"world.obstacles[{i}]", ob, ("family", "g"))
        if not isinstance(ob["family"], str) or not ob["family"]:
            raise ValueError(f"world.obstacles[{i}].family must be a non-empty str")
        out.append({"family": ob["family"], "g": _vector(kind, f"obstacles[{i}].g", ob["g"])})
    return {"world_id": msg["world_id"], "system": msg["system"], "obstacles": out}


def validate_query(message: Mapping) -> dict:
    """Check a ``/query`` message and return its JSON-ready copy (raises ``ValueError``).

    Besides keys and types: ``start``, ``goal``, every ``path`` row and every corridor centre
    share one dimension D; a successful query has a path of at least one row; ``length`` is
    ``None`` or a finite non-negative number (``inf`` is stored as ``None``).
    """
    msg = _plain(message)
    kind = "query"
    _check_keys(kind, msg, QUERY_FIELDS, QUERY_OPTIONAL_FIELDS)
    _check_id(kind, "world_id", msg["world_id"])
    _check_id(kind, "query_id", msg["query_id"])
    for name in ("system", "planner"):
        if not isinstance(msg[name], str) or not msg[name]:
            raise ValueError(f"query.{name} must be a non-empty str")
    start = _vector(kind, "start", msg["start"])
    dim = len(start)
    if dim == 0:
        raise ValueError("query.start must not be empty")
    goal = _vector(kind, "goal", msg["goal"], dim)
    if not isinstance(msg["success"], bool):
        raise ValueError("query.success must be a bool")
    path = _matrix(kind, "path", msg["path"], dim)
    if msg["success"] and not path:
        raise ValueError("query.path must not be empty when success is true")
    length = msg["length"]
    if length is not None:
        if isinstance(length, float) and math.isinf(length) and length > 0:
            length = None
        elif not _is_number(length) or length < 0:
            raise ValueError("query.length must be None or a finite number >= 0")
        else:
            length = float(length)
    if msg["success"] and length is None:
        raise ValueError("query.length must be a number when success is true")
    if not _is_number(msg["time_ms"]) or msg["time_ms"] < 0:
        raise ValueError("query.time_ms must be a finite number >= 0")
    phases = msg["phases_ms"]
    if not isinstance(phases, Mapping) or not all(_is_number(v) for v in phases.values()):
        raise ValueError("query.phases_ms must map phase names to finite numbers")
    fcl = msg["fcl_collision_free"]
    if fcl is not None and not isinstance(fcl, bool):
        raise ValueError("query.fcl_collision_free must be a bool or None")
    n = msg["n_collision_checks"]
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ValueError("query.n_collision_checks must be an int >= 0")
    corridor = msg["corridor"]
    if corridor is not None:
        _check_keys("query.corridor", corridor, ("centres", "radii"))
        centres = _matrix(kind, "corridor.centres", corridor["centres"], dim)
        radii = _vector(kind, "corridor.radii", corridor["radii"], len(centres))
        if any(r < 0 for r in radii):
            raise ValueError("query.corridor.radii must be >= 0")
        corridor = {"centres": centres, "radii": radii}
    out = {
        "world_id": msg["world_id"],
        "query_id": msg["query_id"],
        "system": msg["system"],
        "planner": msg["planner"],
        "start": start,
        "goal": goal,
        "success": msg["success"],
        "path": path,
        "length": length,
        "time_ms": float(msg["time_ms"]),
        "phases_ms": {str(k): float(v) for k, v in phases.items()},
        "fcl_collision_free": fcl,
        "n_collision_checks": n,
        "corridor": corridor,
    }
    if "message" in msg:
        if not isinstance(msg["message"], str):
            raise ValueError("query.message must be a str")
        out["message"] = msg["message"]
    return out


def _metadata_strings(metadata: Mapping) -> dict[str, str]:
    if not isinstance(metadata, Mapping):
        raise ValueError("metadata must be a mapping of str to str")
    missing = [k for k in REQUIRED_METADATA_KEYS if k not in metadata]
    if missing:
        raise ValueError(
            f"run metadata is missing keys: {', '.join(missing)} (use run_metadata(params))"
        )
    return {
        str(k): v if isinstance(v, str) else json.dumps(_plain(v), sort_keys=True)
        for k, v in metadata.items()
    }


# --------------------------------------------------------------------------------------
# writer
# --------------------------------------------------------------------------------------


def _best_compression() -> CompressionType:
    try:
        import zstandard  # noqa: F401

        return CompressionType.ZSTD
    except ImportError:
        pass
    try:
        import lz4  # noqa: F401

        return CompressionType.LZ4
    except ImportError:
        return CompressionType.NONE


class RunLogWriter:
    """Write one benchmark run (worlds and queries) to an MCAP file, atomically.

    Use as a context manager::

        with RunLogWriter("results/sc3/runs/prm.mcap", run_metadata(params)) as log:
            log.write_world({"world_id": 0, "system": "sc3", "obstacles": [...]})
            log.write_result(result, world_id=0, query_id=3, system="sc3", start=s, goal=g)

    Messages go to a temporary file beside ``path``; on a clean exit (or :meth:`close`) the
    summary is written, the file is fsynced and ``os.replace``-d onto ``path``. If the block
    raises, the temporary file is deleted and ``path`` is left untouched (an older file at
    ``path`` survives). Parent directories are created.

    Args:
        path: final ``.mcap`` path.
        metadata: the ``run`` record; must contain ``git_revision`` and ``params_hash``
            (see :func:`run_metadata`); non-str values are stored as JSON strings.
        compression: ``"zstd"``, ``"lz4"``, ``"none"`` or ``None`` (best available).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        metadata: Mapping,
        *,
        compression: str | None = None,
    ):
        self.path = Path(path)
        self._metadata = _metadata_strings(metadata)
        if compression is None:
            self._compression = _best_compression()
        else:
            try:
                self._compression = CompressionType[compression.upper()]
            except KeyError:
                raise ValueError(f"unknown compression {compression!r}") from None
        self._writer: Writer | None = None
        self._stream = None
        self._tmp: Path | None = None
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self._last_time = 0
        self.n_worlds = 0
        self.n_queries = 0
        self._closed = False

    # -- lifecycle ---------------------------------------------------------------------
    def open(self) -> Self:
        if self._writer is not None or self._closed:
            raise RuntimeError("RunLogWriter can be opened only once")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent
        )
        self._tmp = Path(tmp)
        os.chmod(self._tmp, 0o644)  # mkstemp creates 0600; results are meant to be shared
        self._stream = os.fdopen(fd, "wb")
        try:
            self._writer = Writer(self._stream, compression=self._compression)
            self._writer.start(profile="", library="nscdf.bench.log")
            for topic, schema in ((WORLD_TOPIC, WORLD_SCHEMA), (QUERY_TOPIC, QUERY_SCHEMA)):
                sid = self._writer.register_schema(
                    name=schema["title"],
                    encoding=SCHEMA_ENCODING,
                    data=json.dumps(schema).encode("utf-8"),
                )
                self._channels[topic] = self._writer.register_channel(
                    topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=sid
                )
                self._sequence[topic] = 0
            self._writer.add_metadata(RUN_METADATA_NAME, self._metadata)
        except BaseException:
            self.abort()
            raise
        return self

    def __enter__(self) -> Self:
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def close(self) -> None:
        """Finish the file and move it to ``path`` (idempotent)."""
        if self._closed:
            return
        if self._writer is None:
            raise RuntimeError("RunLogWriter was never opened")
        try:
            self._writer.finish()
            self._stream.flush()
            os.fsync(self._stream.fileno())
            self._stream.close()
            os.replace(self._tmp, self.path)
        except BaseException:
            self.abort()
            raise
        self._closed = True

    def abort(self) -> None:
        """Discard everything written so far; ``path`` is not touched."""
        self._closed = True
        if self._stream is not None and not self._stream.closed:
            self._stream.close()
        if self._tmp is not None and self._tmp.exists():
            self._tmp.unlink()

    # -- writing -----------------------------------------------------------------------
    def _add(self, topic: str, msg: dict) -> None:
        if self._writer is None or self._closed:
            raise RuntimeError("RunLogWriter is not open (use it as a context manager)")
        data = json.dumps(msg, allow_nan=False, separators=(",", ":")).encode("utf-8")
        now = max(time.time_ns(), self._last_time + 1)  # strictly increasing: keeps order
        self._last_time = now
        self._writer.add_message(
            channel_id=self._channels[topic],
            log_time=now,
            publish_time=now,
            data=data,
            sequence=self._sequence[topic],
        )
        self._sequence[topic] += 1

    def write_world(self, message: Mapping | Any, world_id: int | str | None = None) -> None:
        """Validate and write one ``/world`` message ``{world_id, system, obstacles}``.

        ``message`` is the mapping itself, or any object with ``to_dict() -> {system,
        obstacles}`` (e.g. ``nscdf.world.World``) together with ``world_id``.
        """
        if not isinstance(message, Mapping) and hasattr(message, "to_dict"):
            message = dict(message.to_dict())
        if world_id is not None:
            message = {**message, "world_id": world_id}
        self._add(WORLD_TOPIC, validate_world(message))
        self.n_worlds += 1

    def write_query(self, message: Mapping) -> None:
        """Validate and write one ``/query`` message (see :data:`QUERY_FIELDS`)."""
        self._add(QUERY_TOPIC, validate_query(message))
        self.n_queries += 1

    def write_result(
        self,
        result: PlanResult,
        *,
        world_id: int | str,
        query_id: int | str,
        system: str,
        start,
        goal,
        planner: str | None = None,
    ) -> None:
        """Write a ``/query`` message built from a :class:`PlanResult`.

        ``planner`` defaults to ``result.planner``; the failure ``message`` is kept.
        """
        d = result.to_dict()
        self.write_query(
            {
                "world_id": world_id,
                "query_id": query_id,
                "system": system,
                "planner": planner if planner is not None else d["planner"],
                "start": np.asarray(start, dtype=float).reshape(-1),
                "goal": np.asarray(goal, dtype=float).reshape(-1),
                "success": d["success"],
                "path": d["path"],
                "length": d["length"],
                "time_ms": d["time_ms"],
                "phases_ms": d["phases_ms"],
                "fcl_collision_free": d["fcl_collision_free"],
                "n_collision_checks": d["n_collision_checks"],
                "corridor": d["corridor"],
                "message": d["message"],
            }
        )


# --------------------------------------------------------------------------------------
# readers
# --------------------------------------------------------------------------------------


class _JsonDecoderFactory(DecoderFactory):
    def decoder_for(self, message_encoding: str, schema) -> Callable[[bytes], Any] | None:
        if message_encoding == MESSAGE_ENCODING:
            return lambda data: json.loads(data)
        return None


def _iter_topic(path: str | os.PathLike, topic: str) -> Iterable[dict]:
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[_JsonDecoderFactory()])
        for _, _, _, decoded in reader.iter_decoded_messages(topics=[topic]):
            yield decoded


def read_queries(path: str | os.PathLike) -> pd.DataFrame:
    """One row per ``/query`` message, in write order.

    Columns: :data:`QUERY_FIELDS` and ``message`` (``""`` if absent), then one float column
    ``phases_ms.<name>`` per phase seen in the file (NaN where a query lacks it).
    ``start`` and ``goal`` are float arrays of shape (D,), ``path`` is (K, D) (``(0, D)`` for
    a failed query); ``length`` is a float column with NaN where ``null`` was written
    (failures); ``corridor`` holds ``None`` or ``{"centres": [[...]], "radii": [...]}`` as
    written; ``phases_ms`` holds the dict.
    """
    rows = []
    for msg in _iter_topic(path, QUERY_TOPIC):
        row = {k: msg.get(k) for k in QUERY_FIELDS}
        row["message"] = msg.get("message", "")
        dim = len(row["start"])
        row["start"] = np.asarray(row["start"], dtype=float)
        row["goal"] = np.asarray(row["goal"], dtype=float)
        row["path"] = np.asarray(row["path"], dtype=float).reshape(-1, dim)
        row["length"] = np.nan if row["length"] is None else float(row["length"])
        rows.append(row)
    df = pd.DataFrame(rows, columns=[*QUERY_FIELDS, "message"])
    if rows:
        phase_names = sorted({k for r in rows for k in r["phases_ms"]})
        for name in phase_names:
            df[f"phases_ms.{name}"] = [float(r["phases_ms"].get(name, np.nan)) for r in rows]
        df["length"] = df["length"].astype(float)
    return df


def read_worlds(path: str | os.PathLike) -> pd.DataFrame:
    """One row per ``/world`` message: ``world_id, system, obstacles, n_obstacles``.

    ``obstacles`` is the list of ``{"family": str, "g": [float, ...]}`` as written.
    """
    rows = [
        {
            "world_id": m["world_id"],
            "system": m["system"],
            "obstacles": m["obstacles"],
            "n_obstacles": len(m["obstacles"]),
        }
        for m in _iter_topic(path, WORLD_TOPIC)
    ]
    return pd.DataFrame(rows, columns=["world_id", "system", "obstacles", "n_obstacles"])


def read_metadata(path: str | os.PathLike, name: str = RUN_METADATA_NAME) -> dict[str, str]:
    """The metadata record ``name`` (default ``run``); ``KeyError`` if the file has none."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        for record in reader.iter_metadata():
            if record.name == name:
                return dict(record.metadata)
    raise KeyError(f"{path}: no metadata record named {name!r}")


def read_schemas(path: str | os.PathLike) -> dict[str, dict]:
    """``{topic: {"message_encoding", "schema_name", "schema_encoding", "schema"}}``.

    ``schema`` is the decoded JSON Schema (``None`` if a channel has no schema).
    """
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None:
        raise ValueError(f"{path}: MCAP file has no summary section")
    out = {}
    for ch in summary.channels.values():
        schema = summary.schemas.get(ch.schema_id)
        out[ch.topic] = {
            "message_encoding": ch.message_encoding,
            "schema_name": schema.name if schema else None,
            "schema_encoding": schema.encoding if schema else None,
            "schema": json.loads(schema.data) if schema and schema.data else None,
        }
    return out


def _expand_paths(paths: str | os.PathLike | Iterable[str | os.PathLike]) -> list[Path]:
    if isinstance(paths, (str, os.PathLike)):
        p = Path(paths)
        s = str(paths)
        if p.is_dir():
            found = sorted(p.glob("*.mcap"))
        elif any(c in s for c in "*?["):
            found = sorted(Path(x) for x in _glob.glob(s, recursive=True))
        else:
            found = [p]
    else:
        found = []
        for x in paths:
            found.extend(_expand_paths(x))
    return found


def read_runs(paths: str | os.PathLike | Iterable[str | os.PathLike]) -> pd.DataFrame:
    """Concatenate :func:`read_queries` over several files.

    ``paths`` is a file, a directory (its ``*.mcap``), a glob pattern (``**`` allowed), or an
    iterable of those. Adds a ``file`` column (the source path as str), the ``run`` record's
    ``git_revision`` and ``params_hash`` per row. ``FileNotFoundError`` if nothing matches.
    """
    files = _expand_paths(paths)
    if not files:
        raise FileNotFoundError(f"no MCAP files match {paths!r}")
    frames = []
    for f in files:
        if not f.is_file():
            raise FileNotFoundError(f"{f}: not a file")
        df = read_queries(f)
        meta = read_metadata(f)
        df.insert(0, "file", str(f))
        df["git_revision"] = meta.get("git_revision", "unknown")
        df["params_hash"] = meta.get("params_hash", "")
        frames.append(df)
    non_empty = [df for df in frames if len(df)]
    if not non_empty:
        return frames[0]
    return pd.concat(non_empty, ignore_index=True, sort=False)
