"""The event vocabulary is closed: every kind a module of the station emits (read from the
source, so a new one cannot be forgotten) is a member of gcs.events' enums, the link's kinds
are all in LINK_KINDS, and the members are the strings events.jsonl always had."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest

from gcs.engine.types import Result, RunResult, SessionEvent
from gcs.events import LINK_KINDS, EventKind, SafetyKind, Severity
from gcs.link import mavlink
from gcs.link.commands import ACK_RESULT_NAMES
from gcs.plan.segments import Finding
from gcs.safety import EventAction, GateAction, GateDecision, SafetyEvent
from gcs.terminal import ExitCode
from mavcommon.mav_result import MavResult

GCS = Path(__file__).resolve().parents[2] / "gcs"
#: calls whose first argument is an event kind
SESSION_CALLS = {"emit", "_emit", "note", "SessionEvent"}
SAFETY_CALLS = {"_event", "record_external", "SafetyEvent"}


def _strings(node: ast.AST) -> list[str]:
    """The string constants ``node`` can evaluate to (a constant or a conditional of them)."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return [node.value]
    if isinstance(node, ast.IfExp):
        return _strings(node.body) + _strings(node.orelse)
    return []


def _kinds(names: set[str], under: Path = GCS) -> dict[str, str]:
    """{kind: where} of every literal first argument of a call to one of ``names``."""
    out: dict[str, str] = {}
    for path in sorted(under.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.Call) or not node.args:
                continue
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
            if name in names:
                for kind in _strings(node.args[0]):
                    out[kind] = f"{path.relative_to(GCS.parent)}:{node.lineno}"
    return out


def _event_tuples(node: ast.AST) -> list[ast.Tuple]:
    """(kind, text, data) tuples put in a decoding's events: ``x.events.append((...))`` or
    ``events=[(...), ...]``."""
    if not isinstance(node, ast.Call):
        return []
    f = node.func
    if (isinstance(f, ast.Attribute) and f.attr == "append" and node.args
            and isinstance(f.value, ast.Attribute) and f.value.attr == "events"):
        return [a for a in node.args[:1] if isinstance(a, ast.Tuple)]
    return [
        e for kw in node.keywords if kw.arg == "events" and isinstance(kw.value, ast.List)
        for e in kw.value.elts if isinstance(e, ast.Tuple)
    ]


def _link_kinds() -> dict[str, str]:
    """Kinds the link emits: its ``_emit`` calls and the ``events.append((kind, ...))`` of
    the telemetry decoding (a tuple's first element, or the variable's assigned strings)."""
    out = _kinds({"_emit"}, GCS / "link")
    for path in sorted((GCS / "link").rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        assigned = {
            t.id: _strings(n.value)
            for n in ast.walk(tree) if isinstance(n, ast.Assign)
            for t in n.targets if isinstance(t, ast.Name)
        }
        for node in ast.walk(tree):
            for tup in _event_tuples(node):
                first = tup.elts[0]
                kinds = _strings(first) or (
                    assigned.get(first.id, []) if isinstance(first, ast.Name) else []
                )
                for kind in kinds:
                    out[kind] = f"{path.relative_to(GCS.parent)}:{tup.lineno}"
    return out


def test_every_emitted_session_kind_is_an_event_kind() -> None:
    kinds = _kinds(SESSION_CALLS)
    assert len(kinds) > 40
    unknown = {k: w for k, w in kinds.items() if k not in set(EventKind)}
    assert not unknown, f"add these to gcs.events.EventKind: {unknown}"


def test_every_safety_kind_is_a_safety_kind_and_forwarded_ones_are_event_kinds() -> None:
    kinds = _kinds(SAFETY_CALLS)
    unknown = {k: w for k, w in kinds.items() if k not in set(SafetyKind)}
    assert not unknown, f"add these to gcs.events.SafetyKind: {unknown}"
    gate = set(SafetyKind) - {SafetyKind.LINK_LOST, SafetyKind.OPERATOR_ABORT,
                              SafetyKind.LEFT_OFFBOARD}
    assert {EventKind.of_safety(k) for k in gate} <= set(EventKind)


def test_the_links_kinds_are_link_kinds() -> None:
    kinds = _link_kinds()
    assert {"connected", "mode", "armed", "disarmed", "statustext", "link_lost"} <= set(kinds)
    missing = {k: w for k, w in kinds.items() if k not in LINK_KINDS}
    assert not missing, f"add these to gcs.events.LINK_KINDS and EventKind: {missing}"


def test_events_keep_their_strings_and_refuse_unknown_kinds() -> None:
    ev = SessionEvent("phase", "armed", "warning", 1.0, "", {"phase": "armed"})
    assert ev.kind is EventKind.PHASE and ev.severity is Severity.WARNING
    assert json.dumps({"kind": ev.kind, ev.severity: 1}) == '{"kind": "phase", "warning": 1}'
    with pytest.raises(ValueError):
        SessionEvent("phaze", "typo")
    with pytest.raises(ValueError):
        SafetyEvent("fence", "loud", "no such severity")
    assert SafetyEvent("fence", "critical", "m").as_dict()["kind"] == "fence"
    assert SafetyEvent("u_max_violation", "warning", "m", 1.0, "clip").action is EventAction.CLIP
    with pytest.raises(ValueError):
        SafetyEvent("fence", "critical", "m", 1.0, "explode")
    assert GateDecision(None, "continue", ()).action is GateAction.CONTINUE
    with pytest.raises(ValueError):
        GateDecision(None, "rtl", ())
    assert Finding("warning", "tracking", "t").line() == "WARNING: tracking: t"
    with pytest.raises(ValueError):
        Finding("fatal", "tracking", "t")


def test_command_results_are_mav_results_on_the_wire() -> None:
    for m in MavResult:
        wire = getattr(mavlink, f"MAV_RESULT_{m.name}", None)
        assert wire is None or wire == m, m  # this pymavlink may lack the newest ones
    assert {
        m.value: m.name for m in MavResult if m.value in ACK_RESULT_NAMES
    } == ACK_RESULT_NAMES
    assert MavResult.FAILED == 4 and MavResult(1) is MavResult.TEMPORARILY_REJECTED


def test_a_run_result_exits_with_an_exit_code() -> None:
    def run(result: Result, within: bool) -> RunResult:
        return RunResult(result, "", Path("."), {}, None, within)

    assert run(Result.COMPLETED, True).exit_code is ExitCode.OK
    assert run(Result.COMPLETED, False).exit_code is ExitCode.FAILED
    assert run(Result.ABORTED, True).exit_code is ExitCode.FAILED
