"""Number formatting and row look-ups shared by the study's markdown (``study.results_md``) and
its discussion (``study.discussion``): rows are results.json rows (dicts)."""

from __future__ import annotations

from typing import Any

#: A run "performs badly" in the discussion if its final error exceeds this (m).
BAD_FINAL_ERR_M = 0.5


def fmt(v: Any, nd: int = 3) -> str:
    """A table cell: "–" for None, yes/no for a bool, ``nd`` decimals for a float."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def fmt_g(v: float | None) -> str:
    """Two significant digits, "–" for None."""
    return "–" if v is None else f"{v:.2g}"


def span(values: list[float]) -> str:
    """"lo–hi" at three decimals, one number if both print alike."""
    lo, hi = min(values), max(values)
    return f"{lo:.3f}" if f"{lo:.3f}" == f"{hi:.3f}" else f"{lo:.3f}–{hi:.3f}"


def rows_of(payload: dict[str, Any], case: str) -> list[dict[str, Any]]:
    """The rows of one case, in run order."""
    return [r for r in payload["rows"] if r["case"] == case]


def find(rows: list[dict[str, Any]], controller: str,
         horizon: int | None) -> dict[str, Any] | None:
    """The row of ``controller`` at ``horizon`` (None for lbsc), or None."""
    for r in rows:
        if r["controller"] == controller and r["horizon"] == horizon:
            return r
    return None


def bad(r: dict[str, Any]) -> bool:
    """The run diverged or ended more than BAD_FINAL_ERR_M m off the reference."""
    return bool(r["diverged"]) or (r["final_err_m"] or 0.0) > BAD_FINAL_ERR_M
