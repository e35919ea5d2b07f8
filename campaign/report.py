"""Campaign report: ``report.md`` and PNG figures from the results table.

Contents: counts (completed within limits / failed / errored / timeouts), the success rate with
its 95 % Wilson interval, RMSE, max-error and min-clearance quantiles (m), u_max violations
(must be 0), fallbacks, deadline misses and missed periods; per factor level (listed values, or
quartile bins of drawn ranges) the success rate and RMSE; the worst trials with their
parameters and the exact ``gcs run`` line reproducing each; the errored trials.
Figures: ``rmse_hist.png``, ``clearance_hist.png``, ``factors.png`` (RMSE against each varying
factor, successes and failures marked).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from campaign.classify import failure_counts, record_figures
from campaign.sampling import expand

#: Parameter columns considered as factors (plus ctrl_* and mission).
PARAM_COLUMNS = ("wind_x", "wind_y", "wind_z", "start_dx", "start_dy", "start_dz", "gust",
                 "mismatch", "noise", "loss", "latency_ms", "plant")
QUANTILES = (0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0)
#: A numeric factor with more distinct values than this is binned into quartiles.
MAX_LEVELS = 6


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (default 95 %)."""
    if n <= 0:
        return (0.0, 1.0)
    p = successes / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


def summarize(rows: list[dict[str, Any]], total: int) -> dict[str, Any]:
    """Counts over table rows (the counts of :class:`campaign.runner.CampaignResult`)."""
    completed = sum(1 for r in rows if r["status"] == "ok" and r["success"])
    failed = sum(1 for r in rows if r["status"] == "ok" and not r["success"])
    errored = sum(1 for r in rows if r["status"] != "ok")
    timeouts = sum(1 for r in rows if r["status"] == "timeout")
    flown = completed + failed
    return {
        "trials": total, "completed": completed, "failed": failed, "errored": errored,
        "timeouts": timeouts, "pending": total - len(rows),
        "success_rate": completed / flown if flown else None,
        "success_ci95": wilson_interval(completed, flown) if flown else None,
        "u_max_violations": int(sum(int(r["u_max_violations"] or 0) for r in rows)),
    }


def _fmt(v: Any, nd: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return "–" if not math.isfinite(v) else f"{v:.{nd}f}"
    return str(v)


def _factor_columns(rows: list[dict[str, Any]]) -> list[str]:
    cols = ["mission"] + list(PARAM_COLUMNS) + sorted(
        k for k in rows[0] if k.startswith("ctrl_"))
    return [c for c in cols if len({json.dumps(r.get(c)) for r in rows}) > 1]


def _range_columns(spec: Any) -> set[str]:
    """Table columns of factors drawn from ranges (binned, not listed per value)."""
    out: set[str] = set()
    for f in getattr(spec, "factors", ()) or ():
        if f.is_range:
            if f.name == "wind":
                out |= {"wind_x", "wind_y", "wind_z"}
            elif f.name == "start_offset":
                out |= {"start_dx", "start_dy", "start_dz"}
            else:
                out.add(f.name)
    return out


def _levels(
    rows: list[dict[str, Any]], col: str, ranged: bool = False
) -> list[tuple[str, list[dict[str, Any]]]]:
    vals = [r.get(col) for r in rows]
    distinct = sorted({json.dumps(v) for v in vals})
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals)
    if not numeric or (len(distinct) <= MAX_LEVELS and not ranged) or len(distinct) < 2:
        out = []
        for d in distinct:
            v = json.loads(d)
            out.append((_fmt(v) if isinstance(v, float) else str(v),
                        [r for r in rows if json.dumps(r.get(col)) == d]))
        return out
    arr = np.asarray(vals, dtype=float)
    nb = 4 if len(arr) >= 8 else 2
    edges = np.quantile(arr, np.linspace(0.0, 1.0, nb + 1))
    out = []
    for i in range(nb):
        lo, hi = edges[i], edges[i + 1]
        last = i == nb - 1
        sel = [r for r, v in zip(rows, arr, strict=True) if (lo <= v < hi) or (last and v == hi)]
        out.append((f"[{lo:.3g}, {hi:.3g}{']' if last else ')'}", sel))
    return out


def _quantile_row(name: str, vals: list[float]) -> str:
    if not vals:
        return f"| {name} | " + " | ".join("–" for _ in QUANTILES) + " | 0 |"
    q = np.quantile(np.asarray(vals, float), QUANTILES)
    return f"| {name} | " + " | ".join(f"{v:.3f}" for v in q) + f" | {len(vals)} |"


def _params_text(r: dict[str, Any]) -> str:
    p = json.loads(r.get("params_json") or "{}")
    parts = []
    for k, v in p.items():
        if k == "controller":
            parts += [f"controller.{ck}={cv}" for ck, cv in (v or {}).items()]
        elif isinstance(v, list):
            if any(v):
                parts.append(f"{k}=[{', '.join(f'{a:.3g}' for a in v)}]")
        elif isinstance(v, str):  # a named level (plant); the default "model" is no news
            if v != "model":
                parts.append(f"{k}={v}")
        elif v:
            parts.append(f"{k}={v:.3g}")
    return ", ".join(parts) or "(no disturbance)"


def worst_trials(rows: list[dict[str, Any]], k: int) -> list[dict[str, Any]]:
    """The k worst: errored/timeout first, then unsuccessful, then by RMSE (largest first)."""
    def key(r: dict[str, Any]) -> tuple[int, int, float]:
        rm = r.get("rmse_m")
        return (0 if r["status"] != "ok" else 1, 0 if not r["success"] else 1,
                -(rm if rm is not None else math.inf))
    return sorted(rows, key=key)[:k]


def _figures(out: Path, rows: list[dict[str, Any]], factors: list[str]) -> list[str]:
    import matplotlib  # lazy: matplotlib (heavy) only when the figures are drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: after matplotlib.use("Agg"), a headless backend

    names: list[str] = []
    ok = [r for r in rows if r["status"] == "ok"]
    rm = [r["rmse_m"] for r in ok if r["rmse_m"] is not None]
    if rm:
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.hist(rm, bins=min(30, max(5, len(rm) // 3)), color="tab:blue")
        ax.set_xlabel("RMSE (m)")
        ax.set_ylabel("trials")
        ax.set_title("Tracking RMSE per trial")
        fig.tight_layout()
        fig.savefig(out / "rmse_hist.png", dpi=110)
        plt.close(fig)
        names.append("rmse_hist.png")
    cl = [r["min_clearance_m"] for r in ok if r["min_clearance_m"] is not None]
    if cl:
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.hist(cl, bins=min(30, max(5, len(cl) // 3)), color="tab:green")
        ax.axvline(0.0, color="tab:red", lw=1, label="obstacle surface")
        ax.set_xlabel("min clearance to the obstacle surface (m)")
        ax.set_ylabel("trials")
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "clearance_hist.png", dpi=110)
        plt.close(fig)
        names.append("clearance_hist.png")
    num = [c for c in factors if c != "mission" and all(
        isinstance(r.get(c), int | float) and not isinstance(r.get(c), bool) for r in ok)]
    if num and rm:
        n = len(num)
        cols = min(3, n)
        nrows = math.ceil(n / cols)
        fig, axes = plt.subplots(nrows, cols, figsize=(4 * cols, 3 * nrows), squeeze=False)
        for ax, c in zip(axes.flat, num, strict=False):
            for good, color, label in ((True, "tab:blue", "success"),
                                       (False, "tab:red", "not within limits")):
                sel = [r for r in ok if bool(r["success"]) == good and r["rmse_m"] is not None]
                ax.scatter([r[c] for r in sel], [r["rmse_m"] for r in sel], s=10, color=color,
                           label=label)
            ax.set_xlabel(c)
            ax.set_ylabel("RMSE (m)")
        for ax in list(axes.flat)[n:]:
            ax.axis("off")
        axes.flat[0].legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "factors.png", dpi=110)
        plt.close(fig)
        names.append("factors.png")
    return names


def write_report(out_dir: str | Path, spec: Any, rows: list[dict[str, Any]]) -> Path:
    """Write ``report.md`` and the figures into ``out_dir``; returns the report's path.
    ``spec`` (a :class:`campaign.spec.CampaignSpec`, or None: the counts are over ``rows``
    alone) gives the name, mode, description, total trial count and ranged factors."""
    out = Path(out_dir)
    total = len(rows) if spec is None else None
    if spec is not None:
        total = len(expand(spec))
    s = summarize(rows, int(total or len(rows)))
    ok = [r for r in rows if r["status"] == "ok"]
    factors = _factor_columns(rows) if rows else []
    figs = _figures(out, rows, factors) if rows else []
    name = spec.name if spec is not None else out.name
    mode = spec.mode if spec is not None else "?"
    lines = [f"# Campaign `{name}` ({mode} mode)", ""]
    if spec is not None and spec.description:
        lines += [spec.description, ""]
    lines += _counts_section(s, ok)
    lines += _distributions_section(ok)
    if factors:
        lines += _factors_section(ok, factors, spec)
    lines += _classes_section(rows)
    lines += _worst_section(rows, spec, mode, out)
    lines += _errored_section(rows)
    if figs:
        lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figs]
    lines += ["", f"Results table: `results.sqlite` ({len(rows)} rows; table `trials`).", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def _counts_section(s: dict[str, Any], ok: list[dict[str, Any]]) -> list[str]:
    """Trial counts, the success rate with its interval, u_max violations, fallbacks, deadline
    misses and missed control periods (``s``: :func:`summarize`; ``ok``: the flown rows)."""
    ci = s["success_ci95"]
    sr = (f"**{100 * s['success_rate']:.1f} %** (95 % Wilson interval "
          f"{100 * ci[0]:.1f}–{100 * ci[1]:.1f} %)") if s["success_rate"] is not None else "–"
    fallbacks = [int(r["fallbacks"] or 0) for r in ok]
    deadl = [int(r["missed_deadlines"] or 0) for r in ok]
    periods = [int(r["missed_periods"]) for r in ok if r["missed_periods"] is not None]
    return [
        f"Trials: {s['trials']} — completed within limits {s['completed']}, failed "
        f"{s['failed']} (aborted, failed or outside limits), errored {s['errored']} (of which "
        f"timed out {s['timeouts']}), not run yet {s['pending']}.",
        "",
        f"Success rate (completed / flown): {sr}.",
        "",
        f"u_max violations (must be 0): **{s['u_max_violations']}**"
        + ("" if s["u_max_violations"] == 0 else "  ← VIOLATED"),
        "",
        f"Fallbacks: {sum(fallbacks)} steps in {sum(1 for f in fallbacks if f)} trials. "
        f"Deadline misses: {sum(deadl)} steps in {sum(1 for d in deadl if d)} trials."
        + (f" Missed control periods: {sum(periods)} in {sum(1 for p in periods if p)} trials."
           if periods else ""),
        "",
    ]


def _distributions_section(ok: list[dict[str, Any]]) -> list[str]:
    """Quantiles (m) of RMSE, max error and the clearances over the flown rows."""
    lines = [
        "## Distributions (m)",
        "",
        "| metric | min | p5 | p25 | median | p75 | p95 | max | n |",
        "|---|---|---|---|---|---|---|---|---|",
        _quantile_row("RMSE", [r["rmse_m"] for r in ok if r["rmse_m"] is not None]),
        _quantile_row("max error", [r["max_err_m"] for r in ok if r["max_err_m"] is not None]),
        _quantile_row("min clearance (tracking)",
                      [r["min_clearance_m"] for r in ok if r["min_clearance_m"] is not None]),
    ]
    flight = [r["min_clearance_flight_m"] for r in ok if r.get("min_clearance_flight_m")
              is not None]
    if flight:
        lines.append(_quantile_row("min clearance (whole flight, true)", flight))
    lines.append("")
    return lines


def _factors_section(ok: list[dict[str, Any]], factors: list[str], spec: Any) -> list[str]:
    """Per level of each varying factor: trials, success rate and interval, RMSE."""
    lines = ["## Which factors matter", "",
             "Per level (listed values, or quartile bins of drawn ranges): trials flown, "
             "success rate with its 95 % Wilson interval, RMSE median and mean.", "",
             "| factor | level | n | success | 95 % CI | RMSE median | RMSE mean |",
             "|---|---|---|---|---|---|---|"]
    ranged = _range_columns(spec)
    for c in factors:
        for label, sel in _levels(ok, c, c in ranged):
            n = len(sel)
            k = sum(1 for r in sel if r["success"])
            lo, hi = wilson_interval(k, n)
            rm = [r["rmse_m"] for r in sel if r["rmse_m"] is not None]
            lines.append(
                f"| {c} | {label} | {n} | {100 * k / n:.0f} % | {100 * lo:.0f}–{100 * hi:.0f}"
                f" % | {_fmt(float(np.median(rm)) if rm else None)} | "
                f"{_fmt(float(np.mean(rm)) if rm else None)} |" if n else
                f"| {c} | {label} | 0 | – | – | – | – |")
    lines.append("")
    return lines


def _worst_section(rows: list[dict[str, Any]], spec: Any, mode: str, out: Path) -> list[str]:
    """The worst trials (at least five, or ``keep_worst``), each with its parameters, reason,
    run directory and the command reproducing it."""
    kw = max(5, spec.keep_worst if spec is not None else 5)
    lines = ["## Worst trials", "",
             "Each is reproduced on the full station against the bundled mock by its command "
             "(from the campaign's output directory; the mission file is the exact variant "
             "flown)." + (" In sim mode the campaign flew it offline; the command flies the "
                          "same mission, factors and seed on the mock." if mode == "sim"
                          else ""), ""]
    for r in worst_trials(rows, kw):
        head = (f"- **{r['trial_id']}** — status {r['status']}, result {r['result'] or '–'}, "
                f"RMSE {_fmt(r['rmse_m'])} m, max err {_fmt(r['max_err_m'])} m, "
                f"min clearance {_fmt(r['min_clearance_m'])} m, fallbacks "
                f"{r['fallbacks'] if r['fallbacks'] is not None else '–'}, seed {r['seed']}")
        lines += [head, f"  - parameters: {_params_text(r)}",
                  f"  - reason: {r['reason'] or r['error'] or '–'}",
                  f"  - raw run directory: {r['run_dir'] or '(not kept)'}",
                  f"  - `{r['command']}`"]
        if mode == "sim" and spec is not None:
            lines.append(f"  - this row exactly (sim): `gcs campaign {spec.path} --only "
                         f"{r['trial_id']} --out {out / 'repro' / r['trial_id']}`")
    return lines


def _classes_section(rows: list[dict[str, Any]]) -> list[str]:
    """Every trial that did not succeed by class (:mod:`campaign.classify`), and the safety
    figures computed from the records."""
    f = record_figures(rows)
    lines = ["## From the records", "",
             f"Flown: {f['flown']}; u_max exceeded: **{f['u_max_excess']}**; trials with a "
             f"true-state sample inside an obstacle: **{f['obstacle_trials']}**; least "
             f"clearance {_fmt(f['min_clearance_m'])} m (armed, from the vehicle's log: "
             f"{_fmt(f['min_clearance_armed_m'])} m); incomplete records: "
             f"{f['incomplete_records']}.", ""]
    counts = failure_counts(rows)
    if counts:
        lines += ["## Failures by class", "", "| class | trials |", "|---|---|"]
        lines += [f"| {c} | {n} |" for c, n in counts.most_common()]
        lines.append("")
    return lines


def _errored_section(rows: list[dict[str, Any]]) -> list[str]:
    """The errored and timed-out trials with their errors (the first 50)."""
    errs = [r for r in rows if r["status"] != "ok"]
    if not errs:
        return []
    lines = ["", "## Errored trials", ""]
    for r in errs[:50]:
        lines.append(f"- {r['trial_id']} ({r['status']}): {r['error']}")
    if len(errs) > 50:
        lines.append(f"- ... and {len(errs) - 50} more (see the table)")
    return lines
