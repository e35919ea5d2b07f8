"""Re-create ``fast_path_recorded.npz``: closed loops of the fast path on the bench scenario.

The committed file was recorded with the fast path as it was before issue 14 (main c533b4d:
per-step Python reference sampling, h(x), checks; HPIPM on the stage-wise QP). Each run stores
the plant states x_k, times t_k and the flown inputs u_k, the (1d) mode per step and the
fallback flags; ``tests/controller/test_fast_regression.py`` replays the states in order
through today's controller and compares u_k. Run from the repository root:
``PYTHONPATH=$PWD python tests/controller/data/record_fast_path.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controller.model import QuadModel
from controller.nmpc import NmpcConfig, NmpcController
from controller.obstacles import Obstacle
from controller.simulate import simulate
from controller.trajectories import Circle, Trajectory, YawTangent

RUNS = {
    # the bench's setting: (1d) as the paper writes it
    "paper": {"constraint_near_obstacles": "enforce", "infeasible_constraint": "fallback"},
    # the product defaults: release near obstacles, relax when infeasible
    "defaults": {},
    # far start (h(x) saturated for seconds): relaxed steps / the infeasible-(1d) fallback
    "far_relax": {"far": True},
    "far_fallback": {"far": True, "infeasible_constraint": "fallback"},
}
#: The far start's offset from the reference start: position (m) and yaw (rad).
FAR_OFFSET = (3.0, -2.0, 1.0, 2.5)


class _Spy:
    """Keeps the (1d) mode of every step."""

    def __init__(self, ctrl: NmpcController, modes: list[str]) -> None:
        self.ctrl, self.model, self.modes = ctrl, ctrl.model, modes

    def step(self, x: np.ndarray, t: float, reference: Trajectory) -> object:
        rec = self.ctrl.step(x, t, reference)
        self.modes.append(rec.constraint)
        return rec


def main() -> None:
    model = QuadModel()
    ref = Trajectory(Circle((0.0, 0.0, 1.5), 2.0, 20.0, phase=0.0), YawTangent())
    r0 = ref.sample(0.0)
    x0 = np.concatenate([r0.eta + np.r_[0.5, -0.5, 0.5, 0.0], np.zeros(4)])
    obstacle = Obstacle((2.0, 0.0, 1.5), radius=0.3, safety_radius=0.8, name="sphere")
    out: dict[str, np.ndarray] = {}
    for name, kw in RUNS.items():
        kw = dict(kw)
        start = x0
        if kw.pop("far", False):
            start = np.concatenate([r0.eta + np.array(FAR_OFFSET), np.zeros(4)])
        ctrl = NmpcController(model, NmpcConfig(N=20, solver="fast", **kw), (obstacle,))
        modes: list[str] = []

        res = simulate(_Spy(ctrl, modes), ref, None, start, 20.0, 0.05, obstacles=(obstacle,),
                       substeps=10)
        out[f"{name}_x"] = res.x
        out[f"{name}_t"] = res.t
        out[f"{name}_u"] = res.u
        out[f"{name}_fallback"] = res.fallback
        out[f"{name}_mode"] = np.array(modes)
    np.savez_compressed(Path(__file__).with_name("fast_path_recorded.npz"), **out)


if __name__ == "__main__":
    main()
