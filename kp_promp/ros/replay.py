"""Replay a recorded control run into the core controller, cycle by cycle, as kp_controller feeds it.

For looking at a bag offline (what the controller commands with other settings, re-timing on or
off) and for the tests that compare a replay with the recorded commands (``test_bag_replay``).
The stream is a run's messages in log order, as :func:`kp_promp.ros.bag.read_messages` gives them:
before the run the object poses are taken as they come (the pose filter restarts on each), during
it they are filtered and fused; the run starts at the first joint state stamped ``start`` (the
state its ``started`` event names) once a pose is in, and every state with a newer stamp is one
cycle (a republished state is answered once).
"""

from __future__ import annotations

from typing import Callable, Iterable, Iterator

from numpy.typing import NDArray

from kp_promp.model import KPModel
from kp_promp.robot import PandaModel
from kp_promp.ros.common import arm_state, frame_pose_from_msg, stamp_seconds
from kp_promp.skill import ControllerGains, SkillController, StepResult
from kp_promp.transforms import PoseFilter

__all__ = ["replay_cycles"]


def replay_cycles(stream: Iterable[tuple[str, object]], model: KPModel, start: float, gains: ControllerGains,
                  *, frame: str = "drill", pose_filter_time_constant: float = 0.1, retiming: bool = False,
                  perturb: Callable[[NDArray], NDArray] | None = None) -> Iterator[tuple[SkillController, StepResult]]:
    """Yield the skill and its result after each cycle of the run; ends after the cycle that is done.

    ``stream``: ``(topic, message)`` of ``/<frame>/pose`` and ``/joint_states``, in log order.
    ``start``: the stamp (s) of the run's first state. ``perturb`` is applied to each cycle's ``q``
    and ``dq`` (a test of how rounding travels).
    """
    pose_topic = f"/{frame}/pose"
    poses, skill, started, last = PoseFilter(pose_filter_time_constant), None, False, None
    for topic, message in stream:
        if topic == pose_topic:
            pose, stamp = frame_pose_from_msg(message, frame), stamp_seconds(message.header)
            if skill is None:  # idle: taken as it comes, filtered during the run (as kp_controller does)
                poses.restart(pose, stamp)
            else:
                skill.set_frames({frame: poses.update(pose, stamp)})
            continue
        state = arm_state(message)
        started = started or state.stamp == start
        if skill is None and started and poses.pose is not None:
            skill = SkillController(model, gains, PandaModel(), retiming=retiming)
            skill.start(state.q, state.dq, {frame: poses.pose})
        if skill is None or (last is not None and state.stamp <= last):
            continue
        q, dq = (state.q, state.dq) if perturb is None else (perturb(state.q), perturb(state.dq))
        result = skill.step(q, dq, 0.001 if last is None else state.stamp - last, state.finger_width)
        last = state.stamp
        yield skill, result
        if result.done:
            return
