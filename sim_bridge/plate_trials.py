"""Plate pushing with a live context: the skill restarted after each disturbance, conditioned on the plate.

A session runs in a :class:`~sim_bridge.plate_pushing.PlatePushingScene` lockstep at 1 kHz without
ROS, with the model learned from the bundled demonstrations (``kp_promp/data/plate_pushing``, context
= the plate's x, y): :data:`DISTURBANCES` times a scripted disturbance drags the plate to a point drawn
(seeded) in the area the demonstrations covered, then the skill starts from where the arm is with the
plate's current x, y as its context (eq. 5), pushes and retracts. Recovered: the plate's centre ends
within :data:`SUCCESS_RADIUS` of :data:`~sim_bridge.plate_pushing.CENTRE` within the skill's run.

Command line (prints the table of the README)::

    python -m sim_bridge.plate_trials [--seed 0] [--disturbances 4]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from kp_promp.demonstration import load_demonstrations
from kp_promp.model import KPModel, learn
from kp_promp.skill import ControllerGains, SkillController
from sim_bridge.plate_pushing import CENTRE, PlatePushingScene
from sim_bridge.study.scene import panda_model

__all__ = ["DISTURBANCES", "Recovery", "SUCCESS_RADIUS", "learn_plate_model", "main", "run_session"]

V_MAX, A_MAX = 0.15, 2.0
DISTURBANCES = 4
SUCCESS_RADIUS = 0.03
#: Where the disturbance drags the plate to: x range, y range (m), the demonstrations' area.
DRAG_AREA = ((0.50, 0.60), (-0.21, -0.12))
DRAG_TIME = 2.0
SETTLE = 0.5


def learn_plate_model(folder: str | Path | None = None) -> KPModel:
    """The skill learned from the demonstrations: base frame, context (plate x, y), one component."""
    if folder is None:
        folder = Path(__file__).resolve().parents[1] / "kp_promp" / "data" / "plate_pushing"
    paths = sorted(Path(folder).glob("*.json"))
    if not paths:
        raise ValueError(f"{folder}: no demonstration files (*.json)")
    return learn(load_demonstrations(paths), V_MAX, A_MAX)


@dataclass(frozen=True)
class Recovery:
    """One disturbance and the skill's push after it (m, s)."""

    dragged_to: tuple[float, float]
    context: tuple[float, float]
    final_distance: float
    duration: float
    reason: str = ""

    @property
    def recovered(self) -> bool:
        return not self.reason and self.final_distance <= SUCCESS_RADIUS


class _ObservedScene(PlatePushingScene):
    """The scene calling ``observe`` (if set) after each step."""

    observe: Callable[[PlatePushingScene], None] | None = None

    def step(self, torque=None):
        state = super().step(torque)
        if self.observe is not None:
            self.observe(self)
        return state


def _run_skill(scene: PlatePushingScene, controller: SkillController, model: KPModel) -> tuple[float, str]:
    """Run the skill from the current state with the plate's position as context; (duration, reason)."""
    state = scene.state()
    started = scene.time
    context = scene.plate_position()
    for event in controller.start(state.position[:7], state.velocity[:7], {}, context=context):
        scene.gripper(event.action == "close")
    limit = started + model.basis.duration + 10.0
    while scene.time < limit:
        result = controller.step(state.position[:7], state.velocity[:7], scene.control_period, scene.gripper_width)
        if result.torque is None:
            return scene.time - started, f"controller refused: {result.reason}"
        state = scene.step(result.torque)
        if result.done:
            return scene.time - started, ""
    return scene.time - started, "not done"


def _hold(scene: PlatePushingScene, controller: SkillController, seconds: float) -> None:
    """Keep commanding the skill's last key position (it holds there) for ``seconds``."""
    state = scene.state()
    for _ in range(int(round(seconds / scene.control_period))):
        result = controller.step(state.position[:7], state.velocity[:7], scene.control_period, scene.gripper_width)
        state = scene.step(result.torque)


def run_session(model: KPModel, seed: int = 0, disturbances: int = DISTURBANCES,
                observe: Callable[[PlatePushingScene], None] | None = None) -> list[Recovery]:
    """One session: the skill pushes the plate back after each of ``disturbances`` drags.

    ``observe`` is called with the scene after every step (e.g. to render it).
    """
    rng = np.random.default_rng(seed)
    scene = _ObservedScene("plate2", seed=seed)
    scene.observe = observe
    scene.set_plate(CENTRE)
    controller = SkillController(model, ControllerGains(), robot=panda_model(), dt=scene.control_period)
    recoveries = []
    for k in range(disturbances):
        target = tuple(float(rng.uniform(*axis)) for axis in DRAG_AREA)
        scene.drag(target, scene.time + DRAG_TIME)
        if k == 0:
            for _ in range(int(round((DRAG_TIME + SETTLE) / scene.control_period))):
                scene.step()
        else:
            _hold(scene, controller, DRAG_TIME + SETTLE)
        context = tuple(scene.plate_position().tolist())
        duration, reason = _run_skill(scene, controller, model)
        _hold(scene, controller, SETTLE)
        distance = float(np.linalg.norm(scene.plate_position() - CENTRE))
        recoveries.append(Recovery(target, context, distance, duration, reason))
    return recoveries


def format_table(recoveries: Sequence[Recovery]) -> str:
    lines = ["| disturbance | dragged to (x, y) m | context at the start (x, y) m | plate's final distance mm "
             "| skill's run s | recovered |", "|---|---|---|---|---|---|"]
    for k, r in enumerate(recoveries):
        lines.append(f"| {k + 1} | {r.dragged_to[0]:.3f}, {r.dragged_to[1]:.3f} | {r.context[0]:.3f}, "
                     f"{r.context[1]:.3f} | {1e3 * r.final_distance:.0f} | {r.duration:.1f} | "
                     f"{'yes' if r.recovered else 'no ' + r.reason} |")
    lines += ["", f"{sum(r.recovered for r in recoveries)} of {len(recoveries)} disturbances recovered "
              f"(plate within {1e3 * SUCCESS_RADIUS:.0f} mm of the centre)."]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_bridge.plate_trials", description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--disturbances", type=int, default=DISTURBANCES)
    args = parser.parse_args(argv)
    if args.disturbances < 1 or args.seed < 0:
        parser.error("--disturbances must be positive and --seed non-negative")
    recoveries = run_session(learn_plate_model(), args.seed, args.disturbances)
    print(format_table(recoveries))
    return 0 if all(r.recovered for r in recoveries) else 1


if __name__ == "__main__":
    sys.exit(main())
