"""The run browser's read-only side: run directories under a root folder, their files, and a
replay of a run's track from its telemetry.tlog.

A *run directory* is a directory, at most :data:`MAX_DEPTH` levels under the root, holding a
summary.json or a telemetry.tlog (a fleet run: its directory and one per vehicle below it).
Every path a client names is relative to the root and goes through :func:`resolve_under`,
which refuses ``..``, absolute paths, NUL bytes, hidden names and anything that resolves
(symlinks included) outside the root. Only files with a :data:`SERVED_SUFFIXES` suffix are
served. Nothing here writes.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import threading
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from controller.frames import ned_to_enu

#: How deep under the root run directories are looked for (1: root/<run>, 2: root/<fleet>/<v>).
MAX_DEPTH = 2
#: Run directories listed at most (newest first).
MAX_RUNS = 500
#: File suffixes the browser serves, with their media types.
SERVED_SUFFIXES = {
    ".png": "image/png",
    ".svg": "image/svg+xml",
    ".md": "text/markdown; charset=utf-8",
    ".json": "application/json",
    ".jsonl": "text/plain; charset=utf-8",
    ".csv": "text/csv; charset=utf-8",
    ".toml": "text/plain; charset=utf-8",
    ".geojson": "application/geo+json",
}
#: Points of a replayed track at most, and the largest tlog parsed (bytes).
REPLAY_POINTS = 3000
MAX_TLOG_BYTES = 512 * 1024 * 1024


class PathRefused(ValueError):
    """A client's path is not a path under the root (traversal, absolute, hidden, missing)."""


def resolve_under(root: Path, rel: str) -> Path:
    """``root / rel`` resolved, or :class:`PathRefused` (see the module docstring)."""
    if "\x00" in rel or "\\" in rel:
        raise PathRefused("bad character in path")
    parts = PurePosixPath(rel).parts
    if rel.startswith("/") or any(p in ("..", ".") or p.startswith(".") for p in parts):
        raise PathRefused("path outside the run folder")
    base = root.resolve()
    target = (base / PurePosixPath(*parts)).resolve() if parts else base
    if target != base and base not in target.parents:
        raise PathRefused("path outside the run folder")
    if not target.exists():
        raise PathRefused("no such run or file")
    return target


def _is_run(d: Path) -> bool:
    return (d / "summary.json").is_file() or (d / "telemetry.tlog").is_file()


def _summary(d: Path) -> dict[str, Any]:
    try:
        s = json.loads((d / "summary.json").read_text(encoding="utf-8"))
        return s if isinstance(s, dict) else {}
    except (OSError, ValueError):
        return {}


def list_runs(root: Path) -> list[dict[str, Any]]:
    """Every run directory under ``root`` (newest first): its path relative to the root, the
    mission, result, rmse, missed periods, and whether it has a report and a tlog."""
    base = root.resolve()
    found: list[Path] = []
    level = [base]
    for _ in range(MAX_DEPTH):
        nxt = []
        for d in level:
            try:
                subs = [s for s in d.iterdir() if s.is_dir() and not s.name.startswith(".")]
            except OSError:
                continue
            for s in subs:
                if base not in s.resolve().parents:
                    continue  # a symlink out of the root
                if _is_run(s):
                    found.append(s)
                nxt.append(s)
        level = nxt
    found.sort(key=lambda p: p.stat().st_mtime, reverse=True)
    out = []
    for d in found[:MAX_RUNS]:
        s = _summary(d)
        out.append(
            {
                "path": d.relative_to(base).as_posix(),
                "mission": s.get("mission") or s.get("fleet") or d.name,
                "result": s.get("result"),
                "rmse_m": s.get("rmse_m"),
                "missed_periods": s.get("missed_periods"),
                "has_report": (d / "report.md").is_file(),
                "has_tlog": (d / "telemetry.tlog").is_file(),
            }
        )
    return out


def run_files(root: Path, rel: str) -> dict[str, Any]:
    """One run directory: its summary.json, report.md text (if made) and its servable files."""
    d = resolve_under(root, rel)
    if not d.is_dir() or not _is_run(d):
        raise PathRefused("not a run directory")
    files = sorted(
        p.name
        for p in d.iterdir()
        if p.is_file() and p.suffix in SERVED_SUFFIXES and not p.name.startswith(".")
    )
    report = d / "report.md"
    return {
        "path": d.relative_to(root.resolve()).as_posix(),
        "summary": _summary(d),
        "report_md": report.read_text(encoding="utf-8", errors="replace")
        if report.is_file()
        else None,
        "images": [f for f in files if f.endswith(".png") or f.endswith(".svg")],
        "files": files,
        "has_tlog": (d / "telemetry.tlog").is_file(),
    }


def served_file(root: Path, rel: str) -> tuple[Path, str]:
    """(path, media type) of a file the browser may serve, or :class:`PathRefused`."""
    p = resolve_under(root, rel)
    media = SERVED_SUFFIXES.get(p.suffix)
    if not p.is_file() or media is None:
        raise PathRefused("not a file the run browser serves")
    return p, media


def _thin(n: int, k: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, k)).round().astype(int)) if n else np.zeros(0)


def tlog_replay(tlog: Path) -> dict[str, Any]:
    """The track of the first vehicle in ``tlog``: ``t`` (vehicle s from the first sample,
    which is at vehicle time ``t0`` s: control.csv's ``t_vehicle_s`` = ``t0 + t``), ``p``
    ([x, y, z] ENU m from home) and ``yaw`` (rad, CCW from east) per sample, thinned to
    :data:`REPLAY_POINTS` (LOCAL_POSITION_NED; heading from the latest ATTITUDE)."""
    # lazy: mavutil (~0.5 s) in the replay's worker process only (ReplayCache); the server
    # itself parses no tlog
    from pymavlink import mavutil

    if tlog.stat().st_size > MAX_TLOG_BYTES:
        raise PathRefused("tlog too large to replay")
    ts: list[float] = []
    ps: list[list[float]] = []
    yaws: list[float] = []
    yaw, sysid = 0.0, None
    conn = mavutil.mavlink_connection(str(tlog), robust_parsing=True)
    try:
        while True:
            m = conn.recv_match(type=["LOCAL_POSITION_NED", "ATTITUDE"])
            if m is None:
                break
            src = m.get_srcSystem()
            if src in (255, 0):
                continue
            sysid = src if sysid is None else sysid
            if src != sysid:
                continue
            if m.get_type() == "ATTITUDE":
                yaw = math.pi / 2.0 - float(m.yaw)  # NED heading -> ENU yaw
                continue
            t = float(m.time_boot_ms) / 1000.0  # vehicle time (lockstep: not wall)
            if ts and t <= ts[-1]:
                continue  # a repeated sample (the tlog may hold one twice)
            ts.append(t)
            ps.append(ned_to_enu(np.array([m.x, m.y, m.z], dtype=float)).tolist())
            yaws.append(yaw)
    finally:
        conn.close()
    idx = _thin(len(ts), REPLAY_POINTS)
    t0 = ts[0] if ts else 0.0
    return {
        "sysid": sysid,
        "t0": round(t0, 3),
        "t": [round(ts[i] - t0, 3) for i in idx],
        "p": [[round(c, 3) for c in ps[i]] for i in idx],
        "yaw": [round(math.atan2(math.sin(yaws[i]), math.cos(yaws[i])), 4) for i in idx],
        "samples": len(ts),
    }


class ReplayCache:
    """Replays by (tlog path, size, mtime): a tlog is parsed once per change, in a worker
    process of its own (spawned at the first replay, one at a time): parsing a tlog is pure
    Python for seconds, and in the station's process it would hold the GIL the control loop
    needs while a flight is being watched."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._cache: dict[tuple[str, int, float], dict[str, Any]] = {}
        self._pool: Any = None

    def _parse(self, tlog: Path) -> dict[str, Any]:
        with self._lock:
            if self._pool is None:
                self._pool = ProcessPoolExecutor(
                    max_workers=1, mp_context=multiprocessing.get_context("spawn")
                )
            pool = self._pool
        return pool.submit(tlog_replay, tlog).result(timeout=300)

    def close(self) -> None:
        """Stop the worker process (if one was started)."""
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)

    def replay(self, root: Path, rel: str) -> dict[str, Any]:
        """The replay of run ``rel`` (its tlog, and the scene from its mission.toml if any)."""
        d = resolve_under(root, rel)
        tlog = d / "telemetry.tlog"
        if not tlog.is_file():
            raise PathRefused("this run has no telemetry.tlog")
        st = tlog.stat()
        key = (str(tlog), st.st_size, st.st_mtime)
        with self._lock:
            hit = self._cache.get(key)
        if hit is not None:
            return hit
        doc = self._parse(tlog)
        doc["scene"] = _scene_of(d)
        with self._lock:
            if len(self._cache) > 32:
                self._cache.clear()
            self._cache[key] = doc
        return doc


def _scene_of(d: Path) -> dict[str, Any] | None:
    """The scene of the run's own mission.toml (None if missing or unreadable)."""
    # lazy: the replay's worker process imports this module for tlog_replay and must not pay
    # for pydantic (gcs.mission) and the scene, which only the server uses
    from gcs.mission import load_mission
    from gcs.web.scene import vehicle_scene

    path = d / "mission.toml"
    if not path.is_file():
        return None
    try:
        return vehicle_scene(d.name, load_mission(path))
    except Exception:
        return None
