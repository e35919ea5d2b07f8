"""The committed study (results/): results.md is exactly what ``study.results_md`` renders from
results/results.json, so the markdown, its discussion and the numbers cannot drift apart (a
change of wording in study/results_md.py or study/discussion.py re-renders it:
``render_markdown(json.load(open("results/results.json")), figures)``, figures as below)."""

from __future__ import annotations

import json
from pathlib import Path

from study.results_md import render_markdown

RESULTS = Path(__file__).resolve().parents[2] / "results"
KINDS = ("topdown", "errors", "lyapunov", "inputs")


def test_committed_results_md_is_rendered_from_committed_results_json() -> None:
    payload = json.loads((RESULTS / "results.json").read_text(encoding="utf-8"))
    figures = [f"{case}_{kind}.png" for case in payload["settings"]["cases"] for kind in KINDS]
    missing = [f for f in figures if not (RESULTS / f).is_file()]
    assert not missing, f"results/ lacks the figures {missing}"
    rendered = render_markdown(payload, figures)
    committed = (RESULTS / "results.md").read_text(encoding="utf-8")
    assert rendered.splitlines() == committed.splitlines()
    assert rendered == committed


def test_the_rendering_follows_the_numbers() -> None:
    """The check above can fail: one changed number in results.json changes the markdown."""
    payload = json.loads((RESULTS / "results.json").read_text(encoding="utf-8"))
    figures = [f"{case}_{kind}.png" for case in payload["settings"]["cases"] for kind in KINDS]
    before = render_markdown(payload, figures)
    payload["rows"][0]["rmse_m"] += 1.0
    assert render_markdown(payload, figures) != before
