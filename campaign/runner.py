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
    import ray
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    out = Path(out_dir)
    trials = expand(spec)
    keep_worst = spec.keep_worst
    if only is not None:
        unknown = sorted(set(only) - {t.trial_id for t in trials})
        if unknown:
            raise ValueError(f"unknown trial id(s) {', '.join(unknown)} (ids look like "
                             f"{trials[0].trial_id if trials else '<mission>-00000'})")
        trials = [t for t in trials if t.trial_id in only]
        keep_worst = len(trials)
    store = ResultsStore(out / RESULTS_NAME, spec, resume, spec.controller_keys)
    done_ids = store.finished_ids()
    tasks: dict[str, TrialTask] = {}
    commands: dict[str, tuple[str, str, str]] = {}
    for tr in trials:
        base = spec.missions[tr.mission_index]
        text = mission_variant(base.text, tr.params)
        sha = mission_sha(text)
        mfile = out / "missions" / f"{tr.mission}-{sha}.toml"
        if tr.trial_id not in done_ids:
            if not mfile.exists():
                mfile.parent.mkdir(parents=True, exist_ok=True)
                mfile.write_text(text, encoding="utf-8")
            store.add_mission(sha, tr.mission, text)
        run_dir = out / "runs" / tr.trial_id
        tasks[tr.trial_id] = TrialTask(
            trial_id=tr.trial_id, mode=spec.mode, mission_text=text,
            mission_file=str(mfile.resolve()), params=tr.params, seed=tr.seed,
            run_dir=str(run_dir.resolve()), speed=spec.speed, timeout_s=spec.timeout_s,
            lockstep=spec.lockstep,
        )
        cmd = gcs_run_command(mfile, spec.speed, tr.params, tr.seed, Path("runs") / tr.trial_id,
                              spec.lockstep)
        commands[tr.trial_id] = (sha, str(mfile), cmd)
    todo = deque(tr for tr in trials if tr.trial_id not in done_ids)

    # kept successful trials (worst K by RMSE) from earlier invocations
    kept_ok: list[dict[str, Any]] = [
        r for r in store.rows() if r["success"] and r["run_dir"] is not None
    ]

    started_here = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False,
                     log_to_driver=False)
        started_here = True
    n_workers = int(workers or max(1, int(ray.cluster_resources().get("CPU", 1))))
    remote = ray.remote(num_cpus=1, max_retries=spec.max_retries, retry_exceptions=False)(
        trial_fn
    )

    console = Console(stderr=True, quiet=not show_progress)
    progress = Progress(
        TextColumn(f"[bold]{spec.name}[/] ({spec.mode})"), BarColumn(), MofNCompleteColumn(),
        TextColumn("failed {task.fields[failed]}  errored {task.fields[errored]}"),
        TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
        console=console, disable=not show_progress,
    )
    prior = summarize(store.rows(), len(trials))
    inflight: dict[Any, tuple[Trial, float]] = {}
    ran, steps_total, interrupted = 0, 0, False
    t_start = time.monotonic()

    def on_term(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    old_term = None
    with contextlib.suppress(ValueError):  # not in the main thread: no handler
        old_term = signal.signal(signal.SIGTERM, on_term)

    def record(tr: Trial, row: dict[str, Any]) -> None:
        nonlocal ran, steps_total
        sha, mfile, cmd = commands[tr.trial_id]
        run_dir = Path(tasks[tr.trial_id].run_dir)
        rel = str(Path("runs") / tr.trial_id) if run_dir.exists() else None
        flat = flatten_row(tr, row, spec.controller_keys,
                           {"mission_sha": sha, "mission_file": mfile, "command": cmd,
                            "run_dir": rel})
        store.insert(flat)
        ran += 1
        steps_total += int(row.get("steps") or 0)
        if flat["success"] and rel is not None:
            kept_ok.append(flat)
            kept_ok.sort(key=_worst_key, reverse=True)
            while len(kept_ok) > keep_worst:
                gone = kept_ok.pop()
                shutil.rmtree(out / "runs" / gone["trial_id"], ignore_errors=True)
                store.set_run_dir(gone["trial_id"], None)
        nonlocal_counts["failed"] += int(flat["status"] == "ok" and not flat["success"])
        nonlocal_counts["errored"] += int(flat["status"] != "ok")

    nonlocal_counts = {"failed": prior["failed"], "errored": prior["errored"]}
    try:
        with progress:
            bar = progress.add_task("trials", total=len(trials),
                                    completed=len(trials) - len(todo), **nonlocal_counts)
            while todo or inflight:
                while todo and len(inflight) < n_workers:
                    tr = todo.popleft()
                    inflight[remote.remote(tasks[tr.trial_id])] = (tr, time.monotonic())
                ready, _ = ray.wait(list(inflight), num_returns=1, timeout=0.25)
                if ready:
                    more, _ = ray.wait(list(inflight), num_returns=len(inflight), timeout=0)
                    ready = list(dict.fromkeys(ready + more))
                for ref in ready:
                    tr, _t0 = inflight.pop(ref)
                    record(tr, _get_row(ray, ref, spec.max_retries))
                now = time.monotonic()
                for ref, (tr, t0) in list(inflight.items()):
                    if now - t0 > spec.timeout_s:
                        ray.cancel(ref, force=True)
                        inflight.pop(ref)
                        record(tr, {"status": "timeout", "success": False,
                                    "error": f"no result within timeout_s = {spec.timeout_s:g} s "
                                    "(cancelled, worker killed)"})
                progress.update(bar, completed=len(trials) - len(todo) - len(inflight),
                                **nonlocal_counts)
    except KeyboardInterrupt:
        interrupted = True
        for ref in list(inflight):
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        inflight.clear()
        Console(stderr=True).print(
            "interrupted: trials in flight were cancelled; the table holds the finished "
            "ones (--resume runs the rest)", style="bold red")
    finally:
        wall = time.monotonic() - t_start
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
        if started_here:
            ray.shutdown()
    rows = store.rows()
    store.close()
    summ = summarize(rows, len(trials))
    report_path = None
    if write_report and rows:
        report_path = str(write_report_md(out, spec, rows))
    return CampaignResult(
        **summ,
        trials_per_min=(60.0 * ran / wall) if ran and wall > 0 else None,
        steps_per_s_per_core=(steps_total / wall / n_workers) if ran and wall > 0 else None,
        workers=n_workers, ran=ran, wall_s=wall, interrupted=interrupted,
        results=str(out / RESULTS_NAME), report=report_path, out_dir=str(out),
        mode=spec.mode, address=address,
    )


def _get_row(ray: Any, ref: Any, max_retries: int) -> dict[str, Any]:
    """The trial's row, or an "errored" row for a dead worker or a raising trial."""
    from ray import exceptions as rex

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
