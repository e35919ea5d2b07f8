"""Spec validation (key paths, exit 2), sampling, mission variants, the sim link, Wilson CI."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, SHORT_MISSION, write_spec
from typer.testing import CliRunner

from campaign.runner import wilson_interval
from campaign.sampling import expand
from campaign.spec import SpecError, load_spec, mission_variant, parse_spec
from campaign.trial import SimLink, sim_delay_steps
from gcs.mission import parse_mission

HEAD = 'name = "t"\nmode = "sim"\nmissions = ["mission.toml"]\nseed = 3\n'
RND = '[sampling]\nmethod = "random"\ntrials = 2\n'
MOCK = 'name = "t"\nmode = "mock"\nmissions = ["mission.toml"]\nseed = 3\n'


@pytest.mark.parametrize(
    ("body", "key", "fragment"),
    [
        (HEAD + "[factors]\nwind = { values = [[0.1, 0.2]] }\n", "factors.wind.values[0]",
         "3 finite numbers"),
        (HEAD + "[factors]\nsnow = { values = [1] }\n", "factors.snow", "unknown factor"),
        (HEAD + "[factors]\nloss = { values = [0.0, 1.0] }\n", "factors.loss.values[1]", "< 1"),
        (HEAD + "[factors]\ngust = { values = [-0.1] }\n", "factors.gust.values[0]", ">= 0"),
        (HEAD + "[factors]\nmismatch = { min = 0.2 }\n", "factors.mismatch", "both min and max"),
        (HEAD + RND + "[factors]\nnoise = { min = 0.2, max = 0.1 }\n", "factors.noise.max",
         ">= min"),
        (HEAD + "[factors]\ngust = { min = 0.0, max = 0.1 }\n", "factors.gust.min",
         "grid sampling needs values"),
        (HEAD + "[factors.controller]\nhorizon = { values = [10, 0] }\n",
         "factors.controller.horizon.values[1]", "greater than or equal to 1"),
        (HEAD + "[factors.controller]\nsolver = { values = [\"fast\", \"magic\"] }\n",
         "factors.controller.solver.values[1]", "fast"),
        (HEAD + "[sampling]\nmethod = \"random\"\n", "sampling", "needs trials"),
        (HEAD + "[factors]\nstart_offset = { values = [[0, 0, 0], [0, 0, -1.6]] }\n",
         "factors.start_offset.values[1]", "takeoff_altitude"),
        (HEAD + "timeout_s = -1\n", "timeout_s", "greater than 0"),
        (HEAD + "colour = 1\n", "colour", "unknown key"),
        ('name = "t"\nmode = "fly"\nmissions = ["mission.toml"]\n', "mode", "'sim' or 'mock'"),
        ('name = "t"\nmode = "sim"\nmissions = ["nope.toml"]\n', "missions[0]", "cannot read"),
        # plant: mock mode only, named presets, not with mismatch
        (HEAD + '[factors]\nplant = { values = ["px4"] }\n', "factors.plant", 'mode "mock" only'),
        (MOCK + '[factors]\nplant = { values = ["model", "pX4"] }\n', "factors.plant.values[1]",
         "unknown plant 'pX4'"),
        (MOCK + '[factors]\nplant = { values = [4] }\n', "factors.plant.values[0]",
         "plant name"),
        (MOCK + '[factors]\nplant = { values = ["my.toml"] }\n', "factors.plant.values[0]",
         "preset name"),
        (MOCK + '[factors]\nplant = { min = 0, max = 1 }\n', "factors.plant", "list of names"),
        (MOCK + '[factors]\nplant = { values = ["model", "racer"] }\n'
         "mismatch = { values = [0.0, 0.2] }\n", "factors.mismatch", 'plant "model" only'),
    ],
)
def test_invalid_specs_name_the_key(tmp_path: Path, body: str, key: str, fragment: str) -> None:
    p = write_spec(tmp_path, body)
    with pytest.raises(SpecError) as ei:
        load_spec(p)
    assert ei.value.key == key, str(ei.value)
    assert fragment in ei.value.message, str(ei.value)
    assert str(ei.value).startswith(f"{p}: {key}: ")


def test_invalid_mission_in_spec_names_mission_key(tmp_path: Path) -> None:
    p = write_spec(tmp_path, HEAD, mission=SHORT_MISSION.replace("radius = 0.3", "radius = -0.3"))
    with pytest.raises(SpecError) as ei:
        load_spec(p)
    assert ei.value.key == "missions[0]"
    assert "obstacles[0].radius" in ei.value.message


def test_cli_exit_2_on_invalid_spec(tmp_path: Path) -> None:
    from gcs.cli import app

    p = write_spec(tmp_path, HEAD + "[factors]\nwind = { values = [1.0] }\n")
    res = CliRunner().invoke(app, ["campaign", str(p), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert "factors.wind.values[0]" in res.output
    assert not (tmp_path / "o").exists()  # nothing was run


def test_shipped_specs_are_valid() -> None:
    for name, mode in (("paper_wind_mismatch", "sim"), ("mock_small", "mock")):
        s = load_spec(REPO / "campaigns" / f"{name}.toml")
        assert s.mode == mode
    assert len(expand(load_spec(REPO / "campaigns" / "paper_wind_mismatch.toml"))) == 100


def test_grid_is_the_product_times_repeats(tmp_path: Path) -> None:
    body = HEAD + ("[sampling]\nrepeats = 2\n[factors]\ngust = { values = [0.0, 0.1, 0.2] }\n"
                   "wind = { values = [[0, 0, 0], [0.5, 0, 0]] }\n"
                   "[factors.controller]\nhorizon = { values = [5, 10] }\n")
    trials = expand(load_spec(write_spec(tmp_path, body)))
    assert len(trials) == 3 * 2 * 2 * 2
    combos = {(t.params["gust"], tuple(t.params["wind"]), t.params["controller"]["horizon"])
              for t in trials}
    assert len(combos) == 12
    assert len({t.seed for t in trials}) == len(trials)  # repeats differ by seed
    assert len({t.trial_id for t in trials}) == len(trials)


def test_random_draws_are_seeded_and_in_range(tmp_path: Path) -> None:
    body = HEAD + ("[sampling]\nmethod = \"random\"\ntrials = 200\n[factors]\n"
                   "wind = { min = [-0.5, 0.0, 0.1], max = [0.5, 0.2, 0.1] }\n"
                   "noise = { values = [0.0, 0.02] }\n")
    s = load_spec(write_spec(tmp_path, body))
    a, b = expand(s), expand(s)
    assert [t.params for t in a] == [t.params for t in b]
    w = np.array([t.params["wind"] for t in a])
    assert np.all(w[:, 0] >= -0.5) and np.all(w[:, 0] <= 0.5) and np.all(w[:, 2] == 0.1)
    assert w[:, 0].std() > 0.2  # spread over the range (uniform: 0.29)
    assert {t.params["noise"] for t in a} == {0.0, 0.02}
    other = parse_spec(s.text.replace("seed = 3", "seed = 4"), s.path)
    assert [t.params for t in expand(other)] != [t.params for t in a]


def test_start_offset_moves_the_vehicle_relative_to_the_scene() -> None:
    base = parse_mission(SHORT_MISSION, "m.toml")
    var = parse_mission(mission_variant(SHORT_MISSION, {"start_offset": [0.3, -0.2, 0.1]}),
                        "m.toml")
    # the vehicle takes off at home (0, 0): relative to the reference start it is +offset
    p0, v0 = base.reference.sample(0.0).eta[:3], var.reference.sample(0.0).eta[:3]
    assert np.allclose(p0[:2] - v0[:2], [0.3, -0.2])
    assert var.vehicle.takeoff_altitude == pytest.approx(1.6)
    # obstacle and geofence moved with the reference
    assert np.allclose(np.asarray(base.obstacles[0].center) - var.obstacles[0].center,
                       [0.3, -0.2, 0.0])
    assert np.allclose(base.safety.geofence_min - var.safety.geofence_min, [0.3, -0.2, 0.0])
    over = parse_mission(mission_variant(SHORT_MISSION, {"controller": {"horizon": 7}}), "m")
    assert over.controller.N == 7


class _Echo:
    """A controller returning u = [x, t, k, 0]: shows what state/time it was given."""

    def __init__(self) -> None:
        from controller.model import QuadModel

        self.model = QuadModel.from_time_constants((0.5, 0.5, 0.33, 0.2))
        self.k = 0

    def reset(self) -> None:
        self.k = 0

    def step(self, x: np.ndarray, t: float, reference: object) -> object:
        self.k += 1

        class R:
            u = np.array([x[0], t, self.k, 0.0])

        return R()


def test_sim_link_delay_noise_and_loss() -> None:
    assert sim_delay_steps(50.0, 0.05) == 2 and sim_delay_steps(10.0, 0.05) == 0
    link = SimLink(_Echo(), noise=0.0, loss=0.0, delay_steps=2, delta=0.05, seed=1)
    xs = [np.r_[float(k), np.zeros(7)] for k in range(6)]
    us = [link.step(x, 0.05 * k, None).u for k, x in enumerate(xs)]
    # the controller saw the state and time of 2 periods before (the first state until then)
    assert [u[0] for u in us] == [0.0, 0.0, 0.0, 1.0, 2.0, 3.0]
    assert us[5][1] == pytest.approx(0.15)
    noisy = SimLink(_Echo(), noise=0.1, loss=0.0, delay_steps=0, delta=0.05, seed=1)
    e = [noisy.step(np.zeros(8), 0.0, None).u[0] for _ in range(2000)]
    assert np.std(e) == pytest.approx(0.1, rel=0.1) and abs(np.mean(e)) < 0.01
    lossy = SimLink(_Echo(), noise=0.0, loss=0.25, delay_steps=0, delta=0.05, seed=2)
    out = [lossy.step(np.zeros(8), 0.0, None) for _ in range(4000)]
    frac = lossy.lost_setpoints / 4000
    assert frac == pytest.approx(0.25, abs=0.03)
    assert lossy.lost_states / 4000 == pytest.approx(0.25, abs=0.03)
    # a lost setpoint: the plant keeps the previous input (k of the previous step)
    for prev, cur in zip(out, out[1:], strict=False):
        if cur.lost_setpoint:
            assert np.array_equal(cur.u, prev.u)


def test_wilson_interval_known_values() -> None:
    lo, hi = wilson_interval(8, 10)
    assert (round(lo, 4), round(hi, 4)) == (0.4902, 0.9433)
    lo, hi = wilson_interval(0, 20)
    assert lo == 0.0 and hi == pytest.approx(0.1611, abs=1e-4)
    assert math.isclose(sum(wilson_interval(50, 100)), 1.0)


def test_plant_factor_reaches_the_mock_command_line(tmp_path: Path) -> None:
    from campaign.store import flatten_row
    from campaign.trial import gcs_run_args

    body = MOCK + '[factors]\nplant = { values = ["model", "px4", "racer"] }\n'
    body += "mismatch = { values = [0.0] }\n"  # zero mismatch goes with any plant
    trials = expand(load_spec(write_spec(tmp_path, body)))
    assert [t.params["plant"] for t in trials] == ["model", "px4", "racer"]
    for t in trials:
        args = gcs_run_args("m.toml", 4.0, t.params, t.seed, "out")
        opts = [args[i + 1] for i, a in enumerate(args) if a == "--mock-option"]
        # the default plant adds no option (the command lines of older campaigns stay as they
        # were); the others are passed as sitl-mock's --plant
        want = [] if t.params["plant"] == "model" else [f"plant={t.params['plant']}"]
        assert [o for o in opts if o.startswith("plant=")] == want
        assert flatten_row(t, {}, (), {})["plant"] == t.params["plant"]
    # every option line is one the mock accepts
    from gcs.bundled_mock import mock_options

    args = gcs_run_args("m.toml", 4.0, trials[1].params, trials[1].seed, "out")
    mock_options([args[i + 1] for i, a in enumerate(args) if a == "--mock-option"])
