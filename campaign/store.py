"""The results table: one SQLite file (stdlib ``sqlite3``), one row per trial.

Why SQLite: every trial's row is committed in its own transaction the moment its result
arrives, so after Ctrl-C, a kill or a power cut the file holds exactly the trials that finished
(the journal rolls back a half-written row); ``--resume`` reads the finished ids from it. Any
SQLite client opens it (``sqlite3 results.sqlite 'select * from trials'``, pandas
``read_sql``, DuckDB ``ATTACH``). A campaign of 10^4 trials is a few MB.

Tables:

* ``trials``: ``trial_id`` (primary key), ``idx``, ``mission``, ``seed``, ``status`` (ok |
  errored | timeout), ``error``; the parameters (``wind_x``.. ``wind_z`` m/s ENU,
  ``start_dx``.. ``start_dz`` m, ``gust`` m/s, ``mismatch``, ``noise``, ``loss``,
  ``latency_ms``, ``plant`` (mock plant name, ``model`` by default), ``ctrl_<key>`` per
  controller factor, all of them in ``params_json``); the
  metrics of ``summary.json`` (``result``, ``reason``, ``within_limits``, ``success``,
  ``rmse_m``, ``max_err_m``, ``yaw_rmse_rad``, ``min_clearance_m`` = least over the obstacles,
  per obstacle in ``min_clearance_json``, ``min_clearance_flight_m``, ``max_abs_ux`` ..
  ``max_abs_upsi``, ``u_max_json``, ``u_max_violations``, ``fallbacks``, ``solve_ms_median``,
  ``solve_ms_p99``, ``duration_s``, ``missed_periods``, ``missed_deadlines``, ``steps``);
  sim-mode link counters (``sim_delay_steps``, ``lost_states``, ``lost_setpoints``);
  ``exit_code`` (mock); lockstep mock trials, from the vehicle's own log and the run
  directory (``campaign.lockstep_trial``): ``vehicle_u_max_excess``, ``armed_obstacle_entries``,
  ``min_clearance_armed_m``, ``vehicle_log_problems``, ``record_problems`` (JSON lists or
  NULL); ``wall_s``, ``worker``; ``mission_sha``, ``mission_file``,
  ``command`` (the ``gcs run`` line reproducing it); ``run_dir`` (kept raw directory or NULL);
  ``finished_utc``.
* ``missions``: ``sha``, ``name``, ``text`` — every mission variant flown.
* ``meta``: ``spec_sha``, ``spec_name``, ``mode``, ``spec_text``, ``created_utc``.
"""

from __future__ import annotations

import json
import sqlite3
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

#: Fixed columns of ``trials`` with their SQLite types (controller columns are added per spec).
BASE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("trial_id", "TEXT PRIMARY KEY"), ("idx", "INTEGER"), ("mission", "TEXT"),
    ("seed", "INTEGER"), ("status", "TEXT"), ("error", "TEXT"),
    ("wind_x", "REAL"), ("wind_y", "REAL"), ("wind_z", "REAL"),
    ("start_dx", "REAL"), ("start_dy", "REAL"), ("start_dz", "REAL"),
    ("gust", "REAL"), ("mismatch", "REAL"), ("noise", "REAL"), ("loss", "REAL"),
    ("latency_ms", "REAL"), ("plant", "TEXT"), ("params_json", "TEXT"),
    ("result", "TEXT"), ("reason", "TEXT"), ("within_limits", "INTEGER"), ("success", "INTEGER"),
    ("rmse_m", "REAL"), ("max_err_m", "REAL"), ("yaw_rmse_rad", "REAL"),
    ("min_clearance_m", "REAL"), ("min_clearance_json", "TEXT"),
    ("min_clearance_flight_m", "REAL"),
    ("max_abs_ux", "REAL"), ("max_abs_uy", "REAL"), ("max_abs_uz", "REAL"),
    ("max_abs_upsi", "REAL"), ("u_max_json", "TEXT"), ("u_max_violations", "INTEGER"),
    ("fallbacks", "INTEGER"), ("solve_ms_median", "REAL"), ("solve_ms_p99", "REAL"),
    ("duration_s", "REAL"), ("missed_periods", "INTEGER"), ("missed_deadlines", "INTEGER"),
    ("steps", "INTEGER"), ("sim_delay_steps", "INTEGER"), ("lost_states", "INTEGER"),
    ("lost_setpoints", "INTEGER"), ("exit_code", "INTEGER"),
    ("vehicle_u_max_excess", "INTEGER"), ("armed_obstacle_entries", "INTEGER"),
    ("min_clearance_armed_m", "REAL"), ("vehicle_log_problems", "TEXT"),
    ("record_problems", "TEXT"), ("wall_s", "REAL"),
    ("worker", "TEXT"), ("mission_sha", "TEXT"), ("mission_file", "TEXT"), ("command", "TEXT"),
    ("run_dir", "TEXT"), ("finished_utc", "TEXT"),
)


class StoreError(RuntimeError):
    """The results table cannot be used for this campaign (one line: path and reason)."""


def _min_or_none(v: Any) -> float | None:
    if isinstance(v, list):
        vals = [float(a) for a in v if a is not None]
        return min(vals) if vals else None
    return None if v is None else float(v)


def flatten_row(
    trial: Any, row: dict[str, Any], controller_keys: tuple[str, ...], extra: dict[str, Any]
) -> dict[str, Any]:
    """A table row from a ``campaign.sampling.Trial`` and the trial's result row."""
    p = trial.params
    w = p.get("wind", [0, 0, 0])
    s = p.get("start_offset", [0, 0, 0])
    out: dict[str, Any] = {
        "trial_id": trial.trial_id, "idx": trial.index, "mission": trial.mission,
        "seed": trial.seed, "wind_x": w[0], "wind_y": w[1], "wind_z": w[2],
        "start_dx": s[0], "start_dy": s[1], "start_dz": s[2],
        "plant": str(p.get("plant", "model")),
        "params_json": json.dumps(p, sort_keys=True),
    }
    for k in ("gust", "mismatch", "noise", "loss", "latency_ms"):
        out[k] = float(p.get(k, 0.0))
    for k in controller_keys:
        v = (p.get("controller") or {}).get(k)
        out[f"ctrl_{k}"] = json.dumps(v) if isinstance(v, list | dict) else v
    for k in ("status", "error", "result", "reason", "rmse_m", "max_err_m", "yaw_rmse_rad",
              "u_max_violations", "fallbacks", "solve_ms_median", "solve_ms_p99", "duration_s",
              "missed_periods", "missed_deadlines", "steps", "sim_delay_steps", "lost_states",
              "lost_setpoints", "exit_code", "vehicle_u_max_excess", "armed_obstacle_entries",
              "min_clearance_armed_m", "vehicle_log_problems", "record_problems", "wall_s",
              "worker"):
        out[k] = row.get(k)
    for k in ("within_limits", "success"):
        out[k] = None if row.get(k) is None else int(bool(row[k]))
    clear = row.get("min_clearance_m")
    out["min_clearance_m"] = _min_or_none(clear)
    out["min_clearance_json"] = None if clear is None else json.dumps(clear)
    out["min_clearance_flight_m"] = _min_or_none(row.get("min_clearance_flight_m"))
    mu = row.get("max_abs_u") or [None] * 4
    for name, v in zip(("max_abs_ux", "max_abs_uy", "max_abs_uz", "max_abs_upsi"), mu,
                       strict=False):
        out[name] = v
    out["u_max_json"] = None if row.get("u_max") is None else json.dumps(row["u_max"])
    out["finished_utc"] = datetime.now(UTC).isoformat(timespec="seconds")
    out.update(extra)
    return out


class ResultsStore:
    """The SQLite results table of one campaign (see the module docstring).

    ``resume`` False refuses a table that already has trials; True requires it to belong to
    the same spec (``spec_sha``)."""

    def __init__(
        self,
        path: str | Path,
        spec: Any,
        resume: bool = False,
        controller_keys: tuple[str, ...] = (),
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        existed = self.path.exists()
        self.conn = sqlite3.connect(self.path, timeout=30.0)
        self.conn.row_factory = sqlite3.Row
        self.columns = [c for c, _ in BASE_COLUMNS] + [f"ctrl_{k}" for k in controller_keys]
        cols = ", ".join([f"{c} {t}" for c, t in BASE_COLUMNS]
                         + [f'"ctrl_{k}"' for k in controller_keys])
        with self.conn:
            self.conn.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT)")
            self.conn.execute(f"CREATE TABLE IF NOT EXISTS trials ({cols})")
            # a table written by an older version (resumed): add the columns it lacks
            have = {r[1] for r in self.conn.execute("PRAGMA table_info(trials)")}
            for c in self.columns:
                if c not in have:
                    self.conn.execute(f'ALTER TABLE trials ADD COLUMN "{c}"')
            self.conn.execute(
                "CREATE TABLE IF NOT EXISTS missions (sha TEXT PRIMARY KEY, name TEXT, text TEXT)"
            )
        meta = self.meta()
        n = self.count()
        if existed and meta.get("spec_sha") not in (None, spec.sha):
            self.close()
            raise StoreError(
                f"{self.path}: belongs to another spec or changed missions (spec_sha "
                f"{meta.get('spec_sha', '')[:12]} != {spec.sha[:12]}); use another --out"
            )
        if n and not resume:
            self.close()
            raise StoreError(
                f"{self.path}: already holds {n} trials; pass --resume to finish them or "
                "choose another --out"
            )
        with self.conn:
            for k, v in (("spec_sha", spec.sha), ("spec_name", spec.name), ("mode", spec.mode),
                         ("spec_text", spec.text),
                         ("created_utc", meta.get("created_utc")
                          or datetime.now(UTC).isoformat(timespec="seconds"))):
                self.conn.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (k, v))

    def meta(self) -> dict[str, str]:
        return {r["key"]: r["value"] for r in self.conn.execute("SELECT key, value FROM meta")}

    def count(self) -> int:
        return int(self.conn.execute("SELECT COUNT(*) FROM trials").fetchone()[0])

    def finished_ids(self) -> set[str]:
        """Trials with a row (any status): ``--resume`` skips these."""
        return {r[0] for r in self.conn.execute("SELECT trial_id FROM trials")}

    def add_mission(self, sha: str, name: str, text: str) -> None:
        with self.conn:
            self.conn.execute("INSERT OR IGNORE INTO missions VALUES (?, ?, ?)", (sha, name, text))

    def insert(self, row: dict[str, Any]) -> None:
        """Write one trial's row and commit it (its own transaction)."""
        cols = [c for c in self.columns if c in row]
        names = ", ".join('"' + c + '"' for c in cols)
        sql = (f"INSERT OR REPLACE INTO trials ({names}) "
               f"VALUES ({', '.join('?' for _ in cols)})")
        with self.conn:
            self.conn.execute(sql, [row[c] for c in cols])

    def set_run_dir(self, trial_id: str, run_dir: str | None) -> None:
        with self.conn:
            self.conn.execute("UPDATE trials SET run_dir = ? WHERE trial_id = ?",
                              (run_dir, trial_id))

    def rows(self) -> list[dict[str, Any]]:
        """Every row, in trial order."""
        return [dict(r) for r in self.conn.execute("SELECT * FROM trials ORDER BY idx")]

    def close(self) -> None:
        self.conn.close()


def read_rows(path: str | Path) -> list[dict[str, Any]]:
    """Every row of a results table, in trial order (read-only)."""
    conn = sqlite3.connect(f"file:{Path(path)}?mode=ro", uri=True)
    conn.row_factory = sqlite3.Row
    try:
        return [dict(r) for r in conn.execute("SELECT * FROM trials ORDER BY idx")]
    finally:
        conn.close()
