"""``kp_learner``: learns the skill from the demonstration files and publishes the model.

Interface (names relative to the node, ``kp_learner``)
------------------------------------------------------
srv ``~/learn``      std_srvs/Trigger: learn from every ``<prefix>NNN.json`` in ``demo_dir``; on
                     success publish the model. Invalid demonstrations are refused: nothing is
                     published and the response says which file and field is wrong.
pub ``~/model``      std_msgs/String (latched): the model document (JSON, as ``kp-promp learn``
                     writes it), so a controller started later gets it.
pub ``~/mean_path``  nav_msgs/Path (latched): the mean trajectory in ``<joint_prefix>_link0`` for the
                     latest task frame poses (``<frame>/pose``), or those of the last
                     demonstration until one arrives, and the last demonstration's context;
                     updated when a frame moves more than ``path_update_distance``.
sub ``<frame>/pose`` geometry_msgs/PoseStamped for each name in ``frames`` (best effort), in
                     ``<joint_prefix>_link0`` (``joint_prefix`` as the other nodes': panda, fr3).
sub ``kp_recorder/events`` std_msgs/String: with ``learn_on_finish`` the learner learns after
                     every successful ``finish_demo``. Topic names are relative (in the root
                     namespace ``/<frame>/pose``, ``/kp_recorder/events``).

Parameters (:data:`PARAMETER_SPECS`) give the limits of the timing, the frames, the mixture
components and the regulariser, and optionally ``model_path`` where the model is also written
(atomically). Each is checked at start-up and when set; all but ``frames`` (read-only: the pose
subscriptions) are read when used, so a change takes effect at the next ``~/learn`` (or, for
``learn_on_finish``, at the next recorder event; a new ``path_samples`` republishes the mean path).

The task context needs no parameter: the demonstrations name its components (``context_names``,
as the recorder's ``context`` wrote them), the model keeps the names, and demonstrations whose
context differs in names or length from the first file's are refused by file name.
"""

from __future__ import annotations

import math
import re
import time
from pathlib import Path

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path as PathMsg
from rclpy.node import Node
from std_msgs.msg import String
from std_srvs.srv import Trigger

from kp_promp.demonstration import load_demonstrations
from kp_promp.documents import parse_json
from kp_promp.model import KPModel, Regularization, learn
from kp_promp.robot import FrankaNames
from kp_promp.ros.common import LATCHED, RELIABLE, SENSOR, ThrottledLog, frame_pose_from_msg, pose_to_msg, run_node
from kp_promp.ros.parameters import Spec, declare_parameters
from kp_promp.ros.description import DESCRIPTION_SPECS
from kp_promp.ros.recorder import file_prefix_problem, frames_problem
from kp_promp.transforms import Pose

__all__ = ["PARAMETERS", "PARAMETER_SPECS", "LearnerNode", "main"]


def _limits_problem(values: list[float]) -> str | None:
    if len(values) not in (1, 3) or not all(math.isfinite(v) and v > 0 for v in values):
        return f"expected 1 or 3 (per axis) finite positive values, got {list(values)!r}"
    return None


#: The parameters (docs/design.md, kp_learner); config/kp_learner.yaml holds the same defaults. All but
#: ``frames`` (the pose subscriptions) are read when they are used: at each ~/learn, at each mean path.
PARAMETER_SPECS: dict[str, Spec] = {
    "joint_prefix": DESCRIPTION_SPECS["joint_prefix"],
    "demo_dir": Spec("demos", "folder of the demonstration files",
                     check=lambda v: None if v.strip() else "must name a folder"),
    "file_prefix": Spec("demo_", "demonstration files are <prefix>NNN.json", check=file_prefix_problem,
                        constraints="letters, digits, '_', '-', '.'"),
    "v_max": Spec([0.15, 0.15, 0.15], "m/s per axis: velocity limit of the timing (paper: 0.15)",
                  check=_limits_problem, constraints="1 or 3 values > 0"),
    "a_max": Spec([2.0, 2.0, 2.0], "m/s^2 per axis: acceleration limit of the timing (paper: 2)",
                  check=_limits_problem, constraints="1 or 3 values > 0"),
    "frames": Spec(["drill"], "task frames besides the base; empty: every frame all demonstrations carry",
                   read_only=True, check=frames_problem, constraints="names [A-Za-z_][A-Za-z0-9_]*"),
    "components": Spec(1, "Gaussian mixture components (eq. 4)", low=1),
    "regularization": Spec(1.0, "strength of the covariance prior (see kp_promp.distribution)", low=0.0),
    "timing_method": Spec("stretch", "common timing: stretch (paper's maximum, made feasible) or joint",
                          choices=("stretch", "joint")),
    "rest_at_gripper_actions": Spec(True, "rest where the gripper acts instead of passing through"),
    "min_demos": Spec(2, "refuse to learn from fewer demonstrations", low=1),
    "learn_on_finish": Spec(False, "learn after every successful finish_demo of kp_recorder"),
    "model_path": Spec("", "if set, also write the model document there"),
    "path_samples": Spec(200, "poses of the published mean path", low=2, high=100_000),
    "path_update_distance": Spec(0.01, "m: a frame moving more than this updates the mean path", low=0.0),
}
#: ``name -> (default, description)``, as test_nodes reads it.
PARAMETERS: dict[str, tuple[object, str]] = {name: (spec.default, spec.description)
                                             for name, spec in PARAMETER_SPECS.items()}


class LearnerNode(Node):
    """See the module docstring."""

    def __init__(self):
        super().__init__("kp_learner")
        declare_parameters(self, PARAMETER_SPECS)
        self.frames = [f for f in self.get_parameter("frames").value if f]
        self.base_frame = FrankaNames(self.get_parameter("joint_prefix").value).base_frame
        self.model: KPModel | None = None
        self._log = ThrottledLog(self)
        self._frame_poses: dict[str, Pose] = {}
        self._path_poses: dict[str, Pose] = {}
        self._path_context: np.ndarray | None = None
        self._model_pub = self.create_publisher(String, "~/model", LATCHED)
        self._path_pub = self.create_publisher(PathMsg, "~/mean_path", LATCHED)
        self.create_service(Trigger, "~/learn", self._on_learn)
        for name in self.frames:
            self.create_subscription(PoseStamped, f"{name}/pose", lambda m, n=name: self._on_frame(n, m), SENSOR)
        # always subscribed, so that learn_on_finish can be switched at run time
        self.create_subscription(String, "kp_recorder/events", self._on_recorder_event, RELIABLE)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        self.get_logger().info(f"learning from {self.demo_dir}/{self.get_parameter('file_prefix').value}NNN.json")

    @property
    def demo_dir(self) -> Path:
        return Path(self.get_parameter("demo_dir").value).expanduser()

    def _on_parameters_set(self, parameters) -> None:
        """A new ``path_samples`` republishes the mean path at once (the others act at their next use)."""
        if self.model is not None and any(p.name == "path_samples" for p in parameters):
            try:
                self._publish_path()
            except Exception as error:  # noqa: BLE001 - a parameter service must answer whatever happens
                self.get_logger().error(f"could not republish the mean path: {error!r}")

    def _demo_files(self) -> list[Path]:
        pattern = re.compile(re.escape(self.get_parameter("file_prefix").value) + r"\d+\.json")
        demo_dir = self.demo_dir
        if not demo_dir.is_dir():
            return []
        return sorted(p for p in demo_dir.iterdir() if pattern.fullmatch(p.name))

    def learn(self) -> KPModel:
        """Learn from the files and publish; raises ValueError (nothing published) on bad input."""
        files = self._demo_files()
        if len(files) < self.get_parameter("min_demos").value:
            raise ValueError(f"found {len(files)} demonstration(s) in {self.demo_dir}, need at least "
                             f"{self.get_parameter('min_demos').value}")
        start = time.perf_counter()
        demos = load_demonstrations(files)
        v_max, a_max = (list(self.get_parameter(name).value) for name in ("v_max", "a_max"))
        model = learn(demos, v_max[0] if len(v_max) == 1 else v_max, a_max[0] if len(a_max) == 1 else a_max,
                      frames=self.frames or None, components=self.get_parameter("components").value,
                      regularization=Regularization(strength=self.get_parameter("regularization").value),
                      timing_method=self.get_parameter("timing_method").value,
                      rest_at_gripper_actions=self.get_parameter("rest_at_gripper_actions").value)
        elapsed = time.perf_counter() - start
        model_path = self.get_parameter("model_path").value
        if model_path:
            model.save(model_path)
        self.model = model
        self._model_pub.publish(String(data=model.to_json()))
        self._path_poses = {**demos[-1].frames, **self._frame_poses}
        self._path_context = demos[-1].context if model.context_dim else None
        self._publish_path()
        self.get_logger().info(f"learned from {len(demos)} demonstrations in {elapsed * 1e3:.0f} ms: "
                               f"T = {model.timing.total:.2f} s, frames {list(model.frames)}, context "
                               f"{list(model.context_names) or model.context_dim}")
        return model

    def _learn_and_report(self) -> tuple[bool, str]:
        """:meth:`learn`, never raising: success and a message (also logged on failure)."""
        try:
            model = self.learn()
        except ValueError as error:
            message = f"not learned: {error}"
        except Exception as error:  # noqa: BLE001 - bad files or parameters must not kill the node
            message = f"not learned, internal error: {error!r}"
        else:
            return True, (f"learned from {len(model.sources)} demonstrations: durations "
                          f"{np.round(model.timing.durations, 3).tolist()} s")
        self.get_logger().error(message)
        return False, message

    def _on_learn(self, request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self._learn_and_report()
        return response

    def _on_recorder_event(self, message: String) -> None:
        if not self.get_parameter("learn_on_finish").value:
            return
        try:
            event = parse_json(message.data, "recorder event")
            finished = event.get("event") == "finish_demo" and event.get("ok") is True
        except (ValueError, AttributeError):
            self._log.warn("event", f"ignored a recorder event that is not a JSON object: {message.data[:80]!r}")
            return
        if finished and len(self._demo_files()) >= self.get_parameter("min_demos").value:
            self._learn_and_report()

    def _on_frame(self, name: str, message: PoseStamped) -> None:
        try:
            pose = frame_pose_from_msg(message, name, self.base_frame)
        except ValueError as error:
            self._log.warn(f"frame_{name}", f"ignored a pose of {name}: {error}")
            return
        self._frame_poses[name] = pose
        previous = self._path_poses.get(name)
        distance = self.get_parameter("path_update_distance").value
        moved = previous is None or np.linalg.norm(previous.position - pose.position) > distance
        if self.model is not None and moved:
            self._path_poses[name] = pose
            self._publish_path()

    def _publish_path(self) -> None:
        try:
            t = np.linspace(0.0, self.model.timing.total, self.get_parameter("path_samples").value)
            mean, _ = self.model.trajectory_distribution(t, self._path_poses, self._path_context)
        except ValueError as error:
            self._log.warn("path", f"no mean path: {error}")
            return
        message = PathMsg()
        message.header.frame_id = self.base_frame
        message.header.stamp = self.get_clock().now().to_msg()
        for position in mean:
            pose = PoseStamped()
            pose.header = message.header
            pose.pose = pose_to_msg(Pose(position, np.array([0.0, 0.0, 0.0, 1.0])))
            message.poses.append(pose)
        self._path_pub.publish(message)


def main(argv: list[str] | None = None) -> int:
    return run_node(LearnerNode, "kp_learner", argv)
