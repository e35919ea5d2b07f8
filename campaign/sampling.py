"""Trials of a campaign: grid or seeded random draws of the factors, per mission.

Deterministic: the same spec (same seed) gives the same trials, ids, parameters and per-trial
seeds, in the same order, whatever the number of workers — which is what ``--resume`` and the
determinism test rely on.

* ``grid``: for each mission, every combination of the factors' listed values (Cartesian
  product, factors in spec order), each repeated ``repeats`` times with different seeds.
* ``random``: for each mission, ``trials`` draws; a factor with ``values`` draws one level
  uniformly, one with ``min``/``max`` draws uniformly in the range (per component for
  vectors). Draws come from ``numpy.random.default_rng([seed, mission index])``.

Each trial's own seed (gusts, noise, loss; the mock's ``--seed``) is
``SeedSequence([seed, mission index, trial number]).generate_state(1)[0]`` (a uint32).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np

from campaign.spec import FACTOR_DEFAULTS, CampaignSpec, FactorSpec, SamplingMethod


@dataclass(frozen=True)
class Trial:
    """One trial: id (stable, ``<mission>-<number>``), its mission (index into the spec's
    missions), parameters (every factor; controller overrides under ``"controller"``), seed."""

    trial_id: str
    index: int  # position in the campaign's trial list
    mission_index: int
    mission: str
    params: dict[str, Any]
    seed: int


def _trial_seed(seed: int, mission_index: int, number: int) -> int:
    ss = np.random.SeedSequence([seed, mission_index, number])
    return int(ss.generate_state(1)[0])


def _params(assign: dict[str, Any]) -> dict[str, Any]:
    p: dict[str, Any] = {k: (list(v) if isinstance(v, list) else v)
                         for k, v in FACTOR_DEFAULTS.items()}
    ctrl: dict[str, Any] = {}
    for name, v in assign.items():
        if name.startswith("ctrl."):
            ctrl[name.split(".", 1)[1]] = v
        elif isinstance(v, str):  # a named level (plant)
            p[name] = v
        else:
            p[name] = list(v) if isinstance(v, list | tuple) else float(v)
    p["controller"] = ctrl
    return p


def _draw(f: FactorSpec, rng: np.random.Generator) -> Any:
    if f.values is not None:
        return f.values[int(rng.integers(len(f.values)))]
    if isinstance(f.low, list):
        return [float(rng.uniform(a, b)) for a, b in zip(f.low, f.high, strict=True)]
    return float(rng.uniform(f.low, f.high))


def expand(spec: CampaignSpec) -> list[Trial]:
    """Every trial of ``spec``, in a fixed order (see the module docstring)."""
    trials: list[Trial] = []
    for mi, ms in enumerate(spec.missions):
        assigns: list[dict[str, Any]] = []
        if spec.method == SamplingMethod.GRID:
            levels = [f.values or () for f in spec.factors]
            for combo in itertools.product(*levels):
                for _ in range(spec.repeats):
                    assigns.append({f.name: v for f, v in zip(spec.factors, combo, strict=True)})
        else:
            rng = np.random.default_rng([spec.seed, mi])
            for _ in range(int(spec.trials or 0)):
                assigns.append({f.name: _draw(f, rng) for f in spec.factors})
        for number, a in enumerate(assigns):
            trials.append(
                Trial(
                    trial_id=f"{ms.name}-{number:05d}",
                    index=len(trials),
                    mission_index=mi,
                    mission=ms.name,
                    params=_params(a),
                    seed=_trial_seed(spec.seed, mi, number),
                )
            )
    return trials
