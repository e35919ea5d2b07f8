"""Run a campaign's trials as Ray tasks; record each in the results table as it finishes.

Execution contract:

* Ray: a local instance started here (``ray.init(num_cpus=workers, include_dashboard=False,
  log_to_driver=False)``) unless ``address`` names a running cluster (``ray start --head``;
  cluster nodes need this project importable with its campaign extra, e.g.
  ``pip install -e '.[campaign]'``), or Ray is already
  initialised in this process (then it is used and left running). At most ``workers`` trials
  are in flight (default: the cluster's CPUs); each task takes 1 CPU.
* Retries: a trial whose worker process dies is re-run by Ray up to ``max_retries`` times;
  after that its row says status "errored" ("worker died ..."). A trial that raises is not
  retried (a deterministic error would only repeat): "errored" with the exception.
* Timeout: a trial running longer than ``timeout_s`` (wall, from submission — tasks are only
  submitted when a worker slot is free, so this is its run time plus worker start-up) is
  cancelled (``ray.cancel(force=True)``, which kills its worker; a mock-mode trial's
  ``gcs run`` and mock die with it) and recorded as status "timeout".
* Every result is committed to the table at once (``campaign.store``); ``resume`` skips trial
  ids already in it. Ctrl-C or SIGTERM cancels the trials in flight — they are not recorded
  and ``--resume`` runs them — and leaves the table consistent.
* Raw run directories (``OUT/runs/<trial_id>``) are kept only for trials that did not succeed
  and for the ``keep_worst`` successful ones with the largest RMSE; the others are deleted as
  soon as they leave that set. Workers write them under OUT: on a multi-machine cluster OUT
  must be a shared path (rows come back through Ray regardless).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import signal
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from campaign.report import summarize
from campaign.report import wilson_interval as wilson_interval  # re-exported (was defined here)
from campaign.report import write_report as write_report_md
from campaign.sampling import Trial, expand
from campaign.spec import CampaignSpec, mission_variant
from campaign.store import ResultsStore, flatten_row
from campaign.trial import TrialTask, gcs_run_command, mission_sha, run_trial

RESULTS_NAME = "results.sqlite"


@dataclass
class CampaignResult:
    """The campaign summary (also ``--json``): counts over the whole table — ``completed``
    flew to the end within limits, ``failed`` flew but was aborted / failed / outside limits,
    ``errored`` crashed or timed out (``timeouts`` of them), ``pending`` not run yet
    (interrupted); ``success_rate`` = completed / (completed + failed) with its 95 % Wilson
    interval; rates over the trials run by this invocation."""

    trials: int
    completed: int
    failed: int
    errored: int
    timeouts: int
    pending: int
    success_rate: float | None
    success_ci95: tuple[float, float] | None
    u_max_violations: int
    trials_per_min: float | None
    steps_per_s_per_core: float | None
    workers: int
    ran: int
    wall_s: float
    interrupted: bool
    results: str
    report: str | None
    out_dir: str
    mode: str
    address: str | None

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["success_ci95"] = list(self.success_ci95) if self.success_ci95 else None
        return d


def _worst_key(row: dict[str, Any]) -> float:
    v = row.get("rmse_m")
    return float(v) if v is not None else math.inf


def run_campaign(
    spec: CampaignSpec,
    out_dir: str | Path,
    workers: int | None = None,
    address: str | None = None,
    resume: bool = False,
    show_progress: bool = True,
    trial_fn: Callable[[TrialTask], dict[str, Any]] = run_trial,
    write_report: bool = True,
    only: set[str] | None = None,
) -> CampaignResult:
    """Run (or resume) ``spec`` into ``out_dir`` (see the module docstring) and return its
    summary. ``trial_fn`` is the Ray task body (default :func:`campaign.trial.run_trial`);
    ``only`` runs just these trial ids (same parameters and seeds as in the full
    campaign, so a sim trial's row is reproduced exactly) and keeps all their run
    directories. Raises ``campaign.store.StoreError`` if the table belongs to another spec or
    exists without ``resume``, ``ValueError`` for an unknown id in ``only``."""
    import ray  # lazy: Ray is an optional extra (the campaign extra) and takes seconds to load

    out = Path(out_dir)
    trials, keep_worst = _select(expand(spec), only, spec.keep_worst)
    store = ResultsStore(out / RESULTS_NAME, spec, resume, spec.controller_keys)
    done_ids = store.finished_ids()
    recorder = _Recorder(out, spec, store, keep_worst)
    for tr in trials:
        recorder.prepare(tr, tr.trial_id not in done_ids)
    todo = deque(tr for tr in trials if tr.trial_id not in done_ids)

    started_here = _start_ray(ray, address, workers)
    n_workers = int(workers or max(1, int(ray.cluster_resources().get("CPU", 1))))
    remote = ray.remote(num_cpus=1, max_retries=spec.max_retries, retry_exceptions=False)(
        trial_fn
    )
    progress = _progress_bar(spec, show_progress)
    prior = summarize(store.rows(), len(trials))
    recorder.counts = {"failed": prior["failed"], "errored": prior["errored"]}
    inflight: dict[Any, tuple[Trial, float]] = {}
    interrupted = False
    t_start = time.monotonic()
    old_term = _raise_on_sigterm()
    try:
        with progress:
            _fly(ray, remote, recorder, todo, inflight, n_workers, progress, len(trials))
    except KeyboardInterrupt:
        interrupted = True
        _cancel_inflight(ray, inflight)
    finally:
        wall = time.monotonic() - t_start
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
        if started_here:
            ray.shutdown()
    rows = store.rows()
    store.close()
    ran, steps_total = recorder.ran, recorder.steps_total
    return CampaignResult(
        **summarize(rows, len(trials)),
        trials_per_min=(60.0 * ran / wall) if ran and wall > 0 else None,
        steps_per_s_per_core=(steps_total / wall / n_workers) if ran and wall > 0 else None,
        workers=n_workers, ran=ran, wall_s=wall, interrupted=interrupted,
        results=str(out / RESULTS_NAME),
        report=str(write_report_md(out, spec, rows)) if write_report and rows else None,
        out_dir=str(out), mode=spec.mode, address=address,
    )


# ----------------------------------------------------------------------------- set-up


def _select(trials: list[Trial], only: set[str] | None,
            keep_worst: int) -> tuple[list[Trial], int]:
    """The trials to run (``only``: just these ids, all their run directories kept) and how
    many successful run directories to keep."""
    if only is None:
        return trials, keep_worst
    unknown = sorted(set(only) - {t.trial_id for t in trials})
    if unknown:
        raise ValueError(f"unknown trial id(s) {', '.join(unknown)} (ids look like "
                         f"{trials[0].trial_id if trials else '<mission>-00000'})")
    chosen = [t for t in trials if t.trial_id in only]
    return chosen, len(chosen)


def _start_ray(ray: Any, address: str | None, workers: int | None) -> bool:
    """Connect to ``address`` or start a local Ray with ``workers`` CPUs, unless Ray is
    already initialised in this process; True if started here (then shut down at the end)."""
    if ray.is_initialized():
        return False
    if address:
        ray.init(address=address, log_to_driver=False)
    else:
        ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False,
                 log_to_driver=False)
    return True


def _progress_bar(spec: CampaignSpec, show_progress: bool) -> Any:
    """The rich progress bar on stderr (silent unless ``show_progress``)."""

    console = Console(stderr=True, quiet=not show_progress)
    return Progress(
        TextColumn(f"[bold]{spec.name}[/] ({spec.mode})"), BarColumn(), MofNCompleteColumn(),
        TextColumn("failed {task.fields[failed]}  errored {task.fields[errored]}"),
        TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
        console=console, disable=not show_progress,
    )


def _raise_on_sigterm() -> Any:
    """SIGTERM raises KeyboardInterrupt from here on (as Ctrl-C does); returns the previous
    handler, or None outside the main thread (no handler installed there)."""
    def on_term(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    with contextlib.suppress(ValueError):
        return signal.signal(signal.SIGTERM, on_term)
    return None


class _Recorder:
    """Each trial's task and reproduction command, and each finished trial's row into the
    table: counts, and the raw run directories kept (failures and the ``keep_worst`` worst
    successes by RMSE)."""

    def __init__(self, out: Path, spec: CampaignSpec, store: ResultsStore,
                 keep_worst: int) -> None:
        self.out, self.spec, self.store, self.keep_worst = out, spec, store, keep_worst
        self.tasks: dict[str, TrialTask] = {}
        self.commands: dict[str, tuple[str, str, str]] = {}
        self.ran = 0
        self.steps_total = 0
        self.counts = {"failed": 0, "errored": 0}
        # kept successful trials (worst K by RMSE) from earlier invocations
        self.kept_ok: list[dict[str, Any]] = [
            r for r in store.rows() if r["success"] and r["run_dir"] is not None
        ]

    def prepare(self, tr: Trial, pending: bool) -> None:
        """The trial's mission variant (written to OUT/missions and the table if ``pending``),
        its task and its ``gcs run`` line."""
        spec, out = self.spec, self.out
        text = mission_variant(spec.missions[tr.mission_index].text, tr.params)
        sha = mission_sha(text)
        mfile = out / "missions" / f"{tr.mission}-{sha}.toml"
        if pending:
            if not mfile.exists():
                mfile.parent.mkdir(parents=True, exist_ok=True)
                mfile.write_text(text, encoding="utf-8")
            self.store.add_mission(sha, tr.mission, text)
        run_dir = out / "runs" / tr.trial_id
        self.tasks[tr.trial_id] = TrialTask(
            trial_id=tr.trial_id, mode=spec.mode, mission_text=text,
            mission_file=str(mfile.resolve()), params=tr.params, seed=tr.seed,
            run_dir=str(run_dir.resolve()), speed=spec.speed, timeout_s=spec.timeout_s,
            lockstep=spec.lockstep,
        )
        cmd = gcs_run_command(mfile, spec.speed, tr.params, tr.seed, Path("runs") / tr.trial_id,
                              spec.lockstep)
        self.commands[tr.trial_id] = (sha, str(mfile), cmd)

    def record(self, tr: Trial, row: dict[str, Any]) -> None:
        """Commit the trial's row; keep or delete run directories; count it."""
        sha, mfile, cmd = self.commands[tr.trial_id]
        run_dir = Path(self.tasks[tr.trial_id].run_dir)
        rel = str(Path("runs") / tr.trial_id) if run_dir.exists() else None
        flat = flatten_row(tr, row, self.spec.controller_keys,
                           {"mission_sha": sha, "mission_file": mfile, "command": cmd,
                            "run_dir": rel})
        self.store.insert(flat)
        self.ran += 1
        self.steps_total += int(row.get("steps") or 0)
        if flat["success"] and rel is not None:
            kept_ok = self.kept_ok
            kept_ok.append(flat)
            kept_ok.sort(key=_worst_key, reverse=True)
            while len(kept_ok) > self.keep_worst:
                gone = kept_ok.pop()
                shutil.rmtree(self.out / "runs" / gone["trial_id"], ignore_errors=True)
                self.store.set_run_dir(gone["trial_id"], None)
        self.counts["failed"] += int(flat["status"] == "ok" and not flat["success"])
        self.counts["errored"] += int(flat["status"] != "ok")


# ----------------------------------------------------------------------------- the loop


def _fly(ray: Any, remote: Any, recorder: _Recorder, todo: deque[Trial],
         inflight: dict[Any, tuple[Trial, float]], n_workers: int, progress: Any,
         total: int) -> None:
    """Keep ``n_workers`` trials in flight until every one in ``todo`` is recorded: submit,
    collect what finished, cancel what overran ``timeout_s``, update the bar."""
    spec = recorder.spec
    bar = progress.add_task("trials", total=total, completed=total - len(todo),
                            **recorder.counts)
    while todo or inflight:
        while todo and len(inflight) < n_workers:
            tr = todo.popleft()
            inflight[remote.remote(recorder.tasks[tr.trial_id])] = (tr, time.monotonic())
        ready, _ = ray.wait(list(inflight), num_returns=1, timeout=0.25)
        if ready:
            more, _ = ray.wait(list(inflight), num_returns=len(inflight), timeout=0)
            ready = list(dict.fromkeys(ready + more))
        for ref in ready:
            tr, _t0 = inflight.pop(ref)
            recorder.record(tr, _get_row(ray, ref, spec.max_retries))
        now = time.monotonic()
        for ref, (tr, t0) in list(inflight.items()):
            if now - t0 > spec.timeout_s:
                ray.cancel(ref, force=True)
                inflight.pop(ref)
                recorder.record(tr, {"status": "timeout", "success": False,
                                     "error": f"no result within timeout_s = "
                                     f"{spec.timeout_s:g} s (cancelled, worker killed)"})
        progress.update(bar, completed=total - len(todo) - len(inflight), **recorder.counts)


def _cancel_inflight(ray: Any, inflight: dict[Any, tuple[Trial, float]]) -> None:
    """After Ctrl-C / SIGTERM: cancel the trials in flight (not recorded; --resume runs
    them) and say so."""
    for ref in list(inflight):
        with contextlib.suppress(Exception):
            ray.cancel(ref, force=True)
    inflight.clear()
    Console(stderr=True).print(
        "interrupted: trials in flight were cancelled; the table holds the finished "
        "ones (--resume runs the rest)", style="bold red")


def _get_row(ray: Any, ref: Any, max_retries: int) -> dict[str, Any]:
    """The trial's row, or an "errored" row for a dead worker or a raising trial."""
    from ray import exceptions as rex  # lazy: Ray, an optional extra (see run_campaign)

    try:
        row = ray.get(ref)
    except rex.RayTaskError as exc:
        cause = getattr(exc, "cause", None)
        return {"status": "errored", "success": False,
                "error": f"trial raised: {cause!r}" if cause is not None else str(exc)[:500]}
    except (rex.WorkerCrashedError, rex.NodeDiedError, rex.ObjectLostError,
            rex.RaySystemError) as exc:
        return {"status": "errored", "success": False,
                "error": f"worker died ({1 + max_retries} attempts): {type(exc).__name__}"}
    except rex.RayError as exc:
        return {"status": "errored", "success": False,
                "error": f"{type(exc).__name__}: {str(exc)[:300]}"}
    if not isinstance(row, dict):
        return {"status": "errored", "success": False, "error": f"bad trial result {row!r}"}
    return row


def write_json(path: str | Path, result: CampaignResult) -> None:
    """The ``--json`` file: the campaign summary."""
    Path(path).write_text(json.dumps(result.to_json(), indent=2) + "\n", encoding="utf-8")
