"""Fuzzed input files (issue 26, item 5): mission, fleet and campaign documents that match
their schemas (every bundled file, plus documents assembled from each schema's own key names)
are mutated by hypothesis (a key deleted, a value replaced by one of another type or out of
range, an unknown key added, a table turned into a scalar, the TOML text cut or garbled) and
given to the loaders in-process: each either loads or raises its ConfigError (MissionError,
SpecError) with one line naming the file and, for a key, its path; never another exception.
A handful go through `gcs check` / `gcs campaign` as processes: exit 2, one line, no
traceback, nothing flown (the mock never started: no run directory).

The number of examples is modest (the suite's ``ci`` profile derandomizes them): the whole
file runs in seconds."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from campaign.spec import SpecError, parse_spec
from gcs.fleet.schema import parse_fleet
from gcs.mission import MissionError, parse_mission
from gcs.validation import ConfigError

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = sorted((ROOT / "missions").glob("*.toml"))
FLEETS = sorted((ROOT / "fleets").glob("*.toml"))
CAMPAIGNS = sorted((ROOT / "campaigns").glob("*.toml"))

FUZZ = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _doc(path: Path) -> dict[str, Any]:
    return tomllib.loads(path.read_text(encoding="utf-8"))


def _schema_keys(model: Any) -> list[str]:
    """Every field name of a pydantic model and of the models it nests (its own key names,
    to aim mutations at keys the schema knows)."""
    schema = model.model_json_schema()
    names: set[str] = set(schema.get("properties", {}))
    for d in schema.get("$defs", {}).values():
        names.update(d.get("properties", {}))
    return sorted(names)


def _paths(doc: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every key path of a TOML document (tables and arrays descended)."""
    out = [prefix] if prefix else []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, (*prefix, i))
    return out


def _get(doc: Any, path: tuple[Any, ...]) -> Any:
    for p in path:
        doc = doc[p]
    return doc


#: values of every TOML type, many out of any sensible range
VALUES = st.one_of(
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1e308, -1e308, 1e-308, math.nan, math.inf, -math.inf]),
    st.text(max_size=12),
    st.booleans(),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=5),
    st.lists(st.integers(min_value=-5, max_value=5), max_size=5),
    st.dictionaries(st.text(min_size=1, max_size=6), st.integers(), max_size=3),
)


@st.composite
def mutated(draw: st.DrawFn, base: dict[str, Any], keys: list[str]) -> str:
    """``base`` (a valid document) with one to three mutations, as TOML text (or the text
    itself cut or garbled)."""
    import copy

    doc = copy.deepcopy(base)
    for _ in range(draw(st.integers(min_value=1, max_value=3))):
        paths = _paths(doc)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = _get(doc, path[:-1])
        kind = draw(st.sampled_from(["delete", "replace", "add", "scalar"]))
        if kind == "delete":
            del parent[path[-1]]
        elif kind == "replace":
            parent[path[-1]] = draw(VALUES)
        elif kind == "add" and isinstance(parent, dict):
            parent[draw(st.sampled_from(keys))] = draw(VALUES)
        elif kind == "scalar" and isinstance(parent[path[-1]], dict | list):
            parent[path[-1]] = draw(st.sampled_from([1, "x", 2.5, True]))
    text = tomli_w.dumps(doc)
    cut = draw(st.sampled_from(["none", "none", "none", "truncate", "garble"]))
    if cut == "truncate":
        text = text[: draw(st.integers(min_value=0, max_value=len(text)))]
    elif cut == "garble":
        i = draw(st.integers(min_value=0, max_value=max(len(text) - 1, 0)))
        text = text[:i] + draw(st.sampled_from(["=", "[", "\"", "]]", "\x00", "é"])) + text[i + 1:]
    return text


def _one_line_error(exc: ConfigError, path: Path) -> None:
    text = str(exc)
    assert "\n" not in text and text.startswith(str(path)), text
    if exc.key:
        assert f": {exc.key}: " in text, text
    assert exc.message.strip(), text


def _load_or_config_error(parse: Any, text: str, path: Path, error: type[ConfigError]) -> None:
    try:
        parse(text, path)
    except error as exc:
        _one_line_error(exc, path)


def _mission_keys() -> list[str]:
    from gcs.mission import MissionFile

    return _schema_keys(MissionFile)


def _fleet_keys() -> list[str]:
    from gcs.fleet.schema import FleetFile

    return _schema_keys(FleetFile)


def _campaign_keys() -> list[str]:
    from campaign.spec import SpecFile

    return _schema_keys(SpecFile)


@pytest.mark.parametrize("path", MISSIONS, ids=lambda p: p.stem)
def test_a_mutated_mission_loads_or_is_refused_in_one_line(path: Path) -> None:
    base, keys = _doc(path), _mission_keys()

    @FUZZ
    @given(text=mutated(base, keys))
    def run(text: str) -> None:
        _load_or_config_error(parse_mission, text, path, MissionError)

    run()


@pytest.mark.parametrize("path", FLEETS, ids=lambda p: p.stem)
def test_a_mutated_fleet_loads_or_is_refused_in_one_line(path: Path) -> None:
    base, keys = _doc(path), _fleet_keys()

    @settings(FUZZ, max_examples=30)
    @given(text=mutated(base, keys))
    def run(text: str) -> None:
        _load_or_config_error(parse_fleet, text, path, MissionError)

    run()


@pytest.mark.parametrize("path", CAMPAIGNS, ids=lambda p: p.stem)
def test_a_mutated_campaign_spec_loads_or_is_refused_in_one_line(path: Path) -> None:
    base, keys = _doc(path), _campaign_keys()

    @FUZZ
    @given(text=mutated(base, keys))
    def run(text: str) -> None:
        _load_or_config_error(parse_spec, text, path, SpecError)

    run()


@FUZZ
@given(doc=st.dictionaries(st.sampled_from(_mission_keys()), VALUES, max_size=6))
def test_a_document_of_schema_keys_and_random_values_is_refused_in_one_line(
        doc: dict[str, Any]) -> None:
    """Documents assembled from the schemas' own key names with values of any type."""
    text = tomli_w.dumps(doc)
    path = ROOT / "missions" / "fuzz.toml"
    for parse, error in ((parse_mission, MissionError), (parse_fleet, MissionError),
                         (parse_spec, SpecError)):
        _load_or_config_error(parse, text, path, error)


# ---------------------------------------------------------------- a handful as processes

BAD_FILES = {
    "mission_no_trajectory.toml": (ROOT / "missions" / "circle.toml",
                                   lambda d: d.pop("trajectory")),
    "mission_nan_u_max.toml": (ROOT / "missions" / "hover.toml",
                               lambda d: d["vehicle"].__setitem__("u_max", math.nan)),
    "fleet_vehicles_scalar.toml": (ROOT / "fleets" / "four_cross.toml",
                                   lambda d: d.__setitem__("vehicles", 3)),
    "fleet_home_text.toml": (ROOT / "fleets" / "swap.toml",
                             lambda d: d["vehicles"][0].__setitem__("home", "east")),
}


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "gcs.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_gcs_check_refuses_a_broken_file_with_exit_2(tmp_path: Path, name: str) -> None:
    src, mutate = BAD_FILES[name]
    doc = _doc(src)
    mutate(doc)
    bad = tmp_path / name  # these originals name no other file
    bad.write_text(tomli_w.dumps(doc), encoding="utf-8")
    proc = _cli("check", str(bad), cwd=tmp_path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(bad) in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    assert not (tmp_path / "runs").exists()


def test_gcs_campaign_refuses_a_broken_spec_with_exit_2(tmp_path: Path) -> None:
    doc = _doc(ROOT / "campaigns" / "mock_small.toml")
    doc["missions"] = [str(ROOT / "missions" / "hover.toml")]
    doc["factors"]["wind"] = {"values": "strong"}
    bad = tmp_path / "spec.toml"
    bad.write_text(tomli_w.dumps(doc), encoding="utf-8")
    proc = _cli("campaign", str(bad), "--out", str(tmp_path / "out"), cwd=tmp_path)
    if "ray" in proc.stderr.lower() and "install" in proc.stderr.lower():
        pytest.skip("Ray is not installed: gcs campaign stops before reading the spec")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"invalid campaign spec: {bad}: factors.wind")
    assert "Traceback" not in proc.stderr and not (tmp_path / "out").exists()
