"""``kp_controller``: runs the learned skill on the Panda (the control phase, section IV).

Interface (names relative to the node, ``kp_controller``)
---------------------------------------------------------
srv ``~/start``   std_srvs/Trigger: begin, once there is a model, a joint state younger than
                  ``start_state_timeout`` and a pose of every task frame of the model stamped
                  at most ``object_pose_timeout`` before it.
srv ``~/stop``    std_srvs/Trigger: stop commanding.
pub ``/effort_controller/commands`` std_msgs/Float64MultiArray: 7 joint torques (Nm), gravity
                  excluded, one per new joint state while running. Never non-finite, always
                  within the torque and torque-rate limits (kp_promp.safety).
pub ``~/reference`` geometry_msgs/PoseStamped: the skill's planned pose now, the mean of the
                  fused trajectory distribution and the interpolated key orientation (every
                  ``reference_divider``-th cycle).
pub ``~/events``  std_msgs/String: JSON events (started, gripper, done, stopped, stale_pose,
                  refused) so that runs can be scored from a bag.
sub ``/joint_states`` (reliable), ``/<frame>/pose`` for the model's frames (best effort: a camera),
    ``/kp_learner/model`` (latched; a new model is used from the next start).
client ``/gripper/command`` std_srvs/SetBool, called (asynchronously) at the key positions where
    the model's gripper state changes.

Timing: each joint state with a newer stamp is one cycle, ``dt`` the stamp difference (a
lockstep sim republishing an unchanged state is not answered twice). Joint states that stop
for ``joint_state_timeout`` (steady clock), or whose stamps leap by more than that, stop the
run (the phase never jumps ahead with the clock); so do cycles that refuse to command (a
non-finite result) for that long, reported once per reason as a ``refused`` event. An object pose whose stamp is more
than ``object_pose_timeout`` behind the latest joint state's is kept and reported once
(stamps, not the wall clock: a lockstep sim's time stands still while it waits); poses are
ignored while the gripper holds the object (it moves with the hand).
"""

from __future__ import annotations

import json
import time

from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger

from kp_promp.model import KPModel
from kp_promp.robot import BASE_FRAME, PandaModel
from kp_promp.ros.common import (LATCHED, RELIABLE, SENSOR, ThrottledLog, arm_state, declare_parameters,
                                 frame_pose_from_msg, pose_to_msg, run_node, stamp_seconds)
from kp_promp.skill import ControllerGains, SkillController
from kp_promp.transforms import Pose, PoseFilter

__all__ = ["PARAMETERS", "ControllerNode", "main"]

_GAINS = ControllerGains()
PARAMETERS: dict[str, tuple[object, str]] = {
    "model_topic": ("/kp_learner/model", "topic of the model document"),
    "frames": (["drill"], "task frames to subscribe to (/<frame>/pose); the model's frames must be among them"),
    "control_period": (0.001, "s: dt of the first cycle and the torque-rate limit's period"),
    "joint_state_timeout": (0.5, "s (steady clock) without a new joint state after which the run stops"),
    "start_state_timeout": (0.5, "s: ~/start needs a joint state at most this old (a waiting lockstep sim "
                                 "republishes every 0.2 s)"),
    "object_pose_timeout": (0.5, "s after which an object pose counts as stale (kept, and reported)"),
    "pose_filter_time_constant": (0.1, "s: low-pass filter of the object poses (camera noise); 0: none"),
    "reference_divider": (10, "publish ~/reference every n-th cycle"),
    "stiffness": (_GAINS.stiffness, "K of eq. 7 (1/s^2)"),
    "damping": (-1.0, "D of eq. 7 (1/s); negative: critical, 2 sqrt(K)"),
    "tracking_std": (_GAINS.tracking_std, "m: expected position tracking error, Sigma_y = std^2 I"),
    "velocity_tracking_std": (_GAINS.velocity_tracking_std, "m/s: expected velocity tracking error"),
    "orientation_error_std": (_GAINS.orientation_error_std, "rad: expected orientation control error (eq. 10)"),
    "orientation_gain": (_GAINS.orientation_gain, "K_ori of eq. 10 (1/s)"),
    "orientation_damping": (_GAINS.orientation_damping, "D_ori (1/s)"),
    "max_angular_velocity": (_GAINS.max_angular_velocity, "rad/s: clipping of eq. 10"),
    "gripper_dwell": (_GAINS.gripper_dwell, "s the arm rests at a key position while the gripper acts"),
    "payload_mass": (_GAINS.payload_mass, "kg carried after a grasp (the robot's load setting)"),
    "friction_compensation": (_GAINS.friction_compensation, "fraction of the nominal joint friction fed forward"),
}


class ControllerNode(Node):
    """See the module docstring."""

    def __init__(self):
        super().__init__("kp_controller")
        declare_parameters(self, PARAMETERS)
        damping = self.get_parameter("damping").value
        self.gains = ControllerGains(
            stiffness=self.get_parameter("stiffness").value, damping=None if damping < 0 else damping,
            tracking_std=self.get_parameter("tracking_std").value,
            velocity_tracking_std=self.get_parameter("velocity_tracking_std").value,
            orientation_gain=self.get_parameter("orientation_gain").value,
            orientation_error_std=self.get_parameter("orientation_error_std").value,
            orientation_damping=self.get_parameter("orientation_damping").value,
            max_angular_velocity=self.get_parameter("max_angular_velocity").value,
            gripper_dwell=self.get_parameter("gripper_dwell").value,
            payload_mass=self.get_parameter("payload_mass").value,
            friction_compensation=self.get_parameter("friction_compensation").value)
        for name in ("stiffness", "control_period", "joint_state_timeout", "start_state_timeout", "reference_divider"):
            if not self.get_parameter(name).value > 0:
                raise ValueError(f"{name} must be positive, got {self.get_parameter(name).value!r}")
        self.robot = PandaModel()
        self._log = ThrottledLog(self)
        self.model: KPModel | None = None
        self.skill: SkillController | None = None
        self._joint_state = None  # (ArmState, steady receive time, header stamp)
        try:  # per frame the filtered pose and its capture stamp (s)
            self._filters = {name: PoseFilter(self.get_parameter("pose_filter_time_constant").value)
                             for name in self.get_parameter("frames").value}
        except ValueError as error:
            raise ValueError(f"pose_filter_time_constant: {error}") from None
        self._last_stamp: float | None = None
        self._last_cycle = 0.0  # steady time of the last cycle: the watchdog's reference
        self._last_command = 0.0  # steady time of the last command sent
        self._refusal: str | None = None  # the reason of the current run of refused cycles
        self._cycles = 0
        self._stale_reported: set[str] = set()
        self._command_pub = self.create_publisher(Float64MultiArray, "/effort_controller/commands", RELIABLE)
        self._reference_pub = self.create_publisher(PoseStamped, "~/reference", RELIABLE)
        self._event_pub = self.create_publisher(String, "~/events", RELIABLE)
        self._gripper = self.create_client(SetBool, "/gripper/command")
        self.create_subscription(String, self.get_parameter("model_topic").value, self._on_model, LATCHED)
        self.create_subscription(JointState, "/joint_states", self._on_joint_state, RELIABLE)
        for name in self.get_parameter("frames").value:
            self.create_subscription(PoseStamped, f"/{name}/pose", lambda m, n=name: self._on_pose(n, m), SENSOR)
        self.create_service(Trigger, "~/start", self._on_start)
        self.create_service(Trigger, "~/stop", self._on_stop)
        self.create_timer(0.02, self._watch)
        self.get_logger().info("waiting for a model, joint states and object poses; call ~/start")

    # -- inputs ----------------------------------------------------------------------------

    def _on_model(self, message: String) -> None:
        try:
            model = KPModel.from_json(message.data, "model message")
        except Exception as error:  # noqa: BLE001 - the core raises ValueError; anything else must not kill the node
            self.get_logger().error(f"ignored a model: {error}")
            self._event("refused", what="model", reason=str(error))
            return
        missing = [f for f in model.frames if f != "base" and f not in self.get_parameter("frames").value]
        if missing:
            self.get_logger().error(f"ignored a model learned in frames {missing} this node does not subscribe to")
            return
        self.model = model
        note = " (used from the next start)" if self.skill is not None else ""
        self.get_logger().info(f"model received: {model.n_key_positions} key positions, T = "
                               f"{model.timing.total:.2f} s{note}")

    def _on_pose(self, name: str, message: PoseStamped) -> None:
        try:
            pose = frame_pose_from_msg(message, name)
        except ValueError as error:
            self._log.warn(f"pose_{name}", f"ignored a pose of {name}: {error}")
            return
        stamp = stamp_seconds(message.header)
        self._filters[name].update(pose, stamp)
        self._stale_reported.discard(name)
        if self.skill is not None:
            try:
                self.skill.set_frames(self._current_poses())
            except ValueError as error:
                self._log.warn("frames", f"frames not updated: {error}")

    def _on_joint_state(self, message: JointState) -> None:
        try:
            state = arm_state(message)
        except ValueError as error:
            self._log.warn("joint_state", f"ignored a joint state: {error}")
            return
        self._joint_state = (state, time.monotonic(), message.header.stamp)
        if self.skill is None:
            return
        if self._last_stamp is not None and state.stamp <= self._last_stamp:
            return  # a republished (or older) state: answered already
        self._cycle(state, message.header.stamp)

    def _cycle(self, state, stamp) -> None:
        """One control cycle for a new joint state: command, gripper, reference, end."""
        dt = self.get_parameter("control_period").value if self._last_stamp is None else state.stamp - self._last_stamp
        if dt > self.get_parameter("joint_state_timeout").value:  # the phase must not leap with the stamps
            self._finish("stopped", f"the joint state stamps jumped by {dt:.3f} s (more than joint_state_timeout): "
                                    "stopped commanding")
            return
        self._last_stamp, self._last_cycle = state.stamp, time.monotonic()
        result = self.skill.step(state.q, state.dq, dt, state.finger_width)
        if result.torque is None:
            self._log.warn("refused", f"no command: {result.reason}")
            if result.reason != self._refusal:  # one event per run of refusals, not one per cycle
                self._refusal = result.reason
                self._event("refused", what="command", reason=result.reason)
            return
        self._command_pub.publish(Float64MultiArray(data=result.torque.tolist()))
        self._last_command, self._refusal = time.monotonic(), None
        for event in result.events:
            self._command_gripper(event.action == "close", event.key)
        self._cycles += 1
        if self._cycles % self.get_parameter("reference_divider").value == 0:
            self._publish_reference(result, stamp)
        if result.done:
            self._finish("done", f"skill finished at phase {result.phase:.3f} s")

    # -- services --------------------------------------------------------------------------

    def _on_start(self, request, response: Trigger.Response) -> Trigger.Response:
        try:
            if self.skill is not None:
                raise ValueError("already running: call ~/stop first")
            if self.model is None:
                raise ValueError(f"no model received on {self.get_parameter('model_topic').value}")
            if self._joint_state is None:
                raise ValueError("no joint state received on /joint_states")
            state, received, _ = self._joint_state
            if time.monotonic() - received > self.get_parameter("start_state_timeout").value:
                raise ValueError(f"the latest joint state is {time.monotonic() - received:.2f} s old")
            self._check_fresh_poses(state.stamp)
            skill = SkillController(self.model, self.gains, self.robot, dt=self.get_parameter("control_period").value)
            events = skill.start(state.q, state.dq, self._current_poses())
        except ValueError as error:
            response.success, response.message = False, f"not started: {error}"
            self.get_logger().warning(response.message)
            return response
        self.skill, self._last_stamp, self._cycles = skill, None, 0
        self._last_command, self._refusal = time.monotonic(), None
        self._event("started", duration=self.model.timing.total)
        for event in events:
            self._command_gripper(event.action == "close", event.key)
        # answer the latest state at once: a lockstep sim waits for this command to step
        self._cycle(state, self._joint_state[2])
        response.success, response.message = True, f"started: T = {self.model.timing.total:.2f} s"
        self.get_logger().info(response.message)
        return response

    def _on_stop(self, request, response: Trigger.Response) -> Trigger.Response:
        if self.skill is None:
            response.success, response.message = False, "not running"
        else:
            self._finish("stopped", "stopped on request")
            response.success, response.message = True, "stopped"
        return response

    # -- helpers ---------------------------------------------------------------------------

    def _check_fresh_poses(self, now: float) -> None:
        """Refuse to start on a missing, old, or pre-reset (later than ``now``) object pose."""
        timeout = self.get_parameter("object_pose_timeout").value
        for name in self.model.frames:
            if name == "base":
                continue
            pose_filter = self._filters.get(name)
            if pose_filter is None or pose_filter.pose is None:
                raise ValueError(f"no pose of {name} received on /{name}/pose")
            age = now - pose_filter.stamp
            # a pose may be a little ahead of the joint state (another topic); far ahead it is
            # from before a reset of the clock
            if not -0.1 <= age <= timeout:
                raise ValueError(f"the pose of {name} is stamped {age:.3f} s before the joint state (needs -0.1 to "
                                 f"{timeout} s; far negative: from before a reset)")

    def _current_poses(self) -> dict[str, Pose]:
        return {name: f.pose for name, f in self._filters.items() if f.pose is not None}

    def _watch(self) -> None:
        """Stop on stale joint states; report stale object poses (kept) once."""
        if self.skill is None:
            return
        age = time.monotonic() - self._last_cycle
        if age > self.get_parameter("joint_state_timeout").value:
            self._finish("stopped", f"no new joint state for {age:.2f} s: stopped commanding")
            return
        silent = time.monotonic() - self._last_command
        if silent > self.get_parameter("joint_state_timeout").value:
            self._finish("stopped", f"no command could be sent for {silent:.2f} s ({self._refusal}): stopped")
            return
        timeout = self.get_parameter("object_pose_timeout").value
        now = self._joint_state[0].stamp  # robot time: sim time in simulation, where a waiting sim stands still
        for name, pose_filter in self._filters.items():
            if pose_filter.pose is None:  # none yet: ~/start refused to run without it
                continue
            age = now - pose_filter.stamp
            if name in self.model.frames and age > timeout and name not in self._stale_reported:
                self._stale_reported.add(name)
                self.get_logger().warning(f"pose of {name} is {age:.2f} s old (more than {timeout} s): "
                                          "keeping the last one")
                self._event("stale_pose", frame=name, age=age)

    def _finish(self, event: str, message: str) -> None:
        self.skill = None
        self.get_logger().info(message)
        self._event(event, message=message)

    def _command_gripper(self, close: bool, key: int) -> None:
        self._event("gripper", action="close" if close else "open", key=key)
        if not self._gripper.service_is_ready():
            self.get_logger().error("gripper service /gripper/command is not available")
            return
        future = self._gripper.call_async(SetBool.Request(data=close))
        future.add_done_callback(lambda f: None if f.result() is None or f.result().success else
                                 self.get_logger().error(f"gripper refused: {f.result().message}"))

    def _publish_reference(self, result, stamp) -> None:
        message = PoseStamped()
        message.header.frame_id = BASE_FRAME
        message.header.stamp = stamp
        message.pose = pose_to_msg(Pose(result.planned_position, result.reference_orientation))
        self._reference_pub.publish(message)

    def _event(self, event: str, **fields) -> None:
        # stamped with the latest joint state's time (sim time in simulation)
        record = {"event": event, "stamp": None if self._joint_state is None else self._joint_state[0].stamp, **fields}
        self._event_pub.publish(String(data=json.dumps(record, default=float)))


def main(argv: list[str] | None = None) -> int:
    return run_node(ControllerNode, "kp_controller", argv)
