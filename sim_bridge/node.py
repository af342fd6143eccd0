"""``sim_bridge``: the MuJoCo scene (:class:`sim_bridge.sim.PandaScene`) as a ROS 2 node.

Interface (names relative to the node's namespace, so ``__ns:=/robot1`` moves them all;
``/clock`` stays absolute, as ROS requires; ``~/`` is the node's own)
-----------------------------------------------------------------------------------------
pub ``joint_states``    sensor_msgs/JointState, panda_joint1..7 and the two fingers, position,
                        velocity and effort (motor torque incl. gravity compensation), one per
                        control period (1 kHz by default), stamped with sim time.
pub ``drill/pose``      geometry_msgs/PoseStamped in ``panda_link0``: the wrist camera's drill
                        estimate (30 Hz, noise, latency, drop-outs, optional field of view),
                        stamped with its capture time.
pub ``/clock``          rosgraph_msgs/Clock, sim time, once per control period, before the joint
                        state of that time.
sub ``effort_controller/commands``  std_msgs/Float64MultiArray, 7 arm torques (Nm), gravity
                        excluded. Wrong length or non-finite values: rejected, logged (throttled),
                        never applied. Torques are saturated at the Panda's limits.
sub ``sim/hand_wrench`` geometry_msgs/WrenchStamped: a person's hand at the TCP (kinesthetic
                        teaching). ``frame_id`` ``panda_link0`` (or empty) or ``panda_hand_tcp``
                        gives the axes; held for ``hand_wrench_hold`` s of sim time. Refused
                        (throttled warning, nothing applied) in another frame, with a non-finite
                        value, or beyond ``max_hand_force`` N / ``max_hand_torque`` Nm (norms).
pub ``sim/drill/true_pose`` geometry_msgs/PoseStamped, the drill's true pose, and
pub ``sim/drill/status`` std_msgs/String, one JSON object: ``stamp``, ``held`` (between the
                        fingers), ``box`` (T1, T2 or null), ``tilt`` (rad), ``toppled``,
                        ``off_table``, ``touching`` (bodies), ``gripper_width`` (m), ``grasping``,
                        ``diverged``, ``divergence`` (its reason or null) and ``divergences``
                        (how many since the last reset): ground truth for scoring runs, at
                        ``ground_truth_rate`` (sim time); a divergence publishes one at once
                        (even with the rate 0) with ``diverged`` true.
pub ``sim/peg_in_hole/status`` std_msgs/String, in a peg-in-hole scenario (``peg*``), with the drill's
                        status: one JSON object, ``stamp``, the peg's ``tip`` (3 floats, m),
                        ``depth`` (m below the block's top), ``lateral_error`` (m from the hole's
                        axis), ``inserted`` (to full depth), ``touching_obstacle`` (the peg),
                        ``arm_touching_obstacle``, and the steps with such contacts since the
                        reset, ``obstacle_contacts`` and ``arm_obstacle_contacts``
                        (:class:`sim_bridge.peg_in_hole.PegStatus`). The task has no frame: no
                        hole pose is published (the skill runs in the base frame).
pub ``sim/plate_pushing/status`` std_msgs/String, in a plate-pushing scenario (``plate*``): JSON
                        ``stamp``, ``plate`` (x, y), ``distance`` (m from the centre), ``dragged``;
pub ``plate/pose``      geometry_msgs/PoseStamped in ``panda_link0``: the plate's true pose (its x, y
                        are the task's context), both at ``ground_truth_rate``.
sub ``sim/plate_pushing/drag`` geometry_msgs/PointStamped: a hand drags the plate towards the point's
                        x, y (``frame_id`` ``panda_link0`` or empty) for ``DRAG_DURATION`` (2 s) of
                        sim time (:meth:`sim_bridge.plate_pushing.PlatePushingScene.drag`; a new one
                        replaces it). Refused (throttled warning) outside a plate-pushing scenario, in
                        another frame, non-finite or more than 0.3 m from the table's centre.
srv ``gripper/command`` std_srvs/SetBool: true = grasp (close with the force limit), false =
                        open. Answers at once; the fingers move over the following periods.
srv ``~/reset``         std_srvs/Trigger: back to the ``scenario``, ``seed`` and ``camera_*``
                        parameters (read at each reset, so they can be changed at run time first).
                        A scenario of another task (:mod:`sim_bridge.tasks`) builds that task's
                        scene (refused while the viewer is open). Sim time runs on: the scene
                        restarts one control period after the current time (see "One clock" below).

One clock: sim time starts at 0 with the node and never goes back while it lives, across ``~/reset``
(also one that builds another task's scene: the new scene takes the clock on) and divergences: every
stamp and ``/clock`` run on, the state after a reset has a new stamp (one control period on; a
republished state keeps its stamp, a new state never does), so a bag recorded over several resets
with ``mcap_recorder``'s ``log_time:=sim`` has monotonic log times equal to the header stamps. What
happens within a scenario (the pusher's push, the camera's captures, the ground-truth rate) is timed
from its reset, so the same seed and commands give the same run after a reset as from a fresh node
(to the rounding of the time: its stamps are shifted by the reset's time).

Divergence: if the physics diverges anyway (MuJoCo's bad-state warnings, see
:mod:`sim_bridge.sim`), the scene restarts at the scenario's start with the clock running on,
the arm braked; it is logged as an error and published on ``sim/drill/status``. The next valid
effort command or ``~/reset`` releases the brakes, as after the watchdog.

Parameters (:data:`PARAMETERS`, ``config/sim_bridge.yaml``): each with a descriptor and its
range; an integer is taken where a double is expected. Read-only (read once at start-up, so a
change could not take effect): ``mode``, ``control_period``, ``physics_substeps``, ``viewer``,
``recorder``. Read at the next reset: ``scenario``, ``seed``, ``camera_*``. Every other one
applies at once. Bad values are refused with the reason; at start-up with a one-line
``configuration error`` and exit code 2.

Modes (parameter ``mode``)
--------------------------
``lockstep``: physics advances one control period per valid effort command, then publishes the new
state, in the command's callback; with the same seed and commands a run from a fresh node is
bit-identical (after a reset: the same to rounding, see "One clock"). While no command arrives, the
current state is republished every ``lockstep_republish_period`` s (wall) with an unchanged stamp,
so a controller that starts late finds a state to answer (a controller answers each stamp once).
Teaching rule: while hand wrenches arrive and no effort command has come for
``lockstep_idle_timeout`` s (wall), the sim runs in real time with zero torque, so the hand can move
the arm; the next command returns to strict lockstep. Without hand wrenches and commands time stands
still.

``realtime``: a thread steps the physics on the wall clock and holds the last command. It logs
the real-time factor and overruns every ``report_period`` s and publishes, on
``sim/control_stats`` (std_msgs/String, JSON), how the controller kept up in that ``window``
(begin, end: system clock), measured as a robot's control interface sees it (libfranka counts
the same for its command success rate): ``periods`` (joint states published), ``missed``
(states no command arrived for before the next state) and ``latency_us`` (per answered state:
from its publication to the first command after it, wall clock: two DDS hops and the
controller's cycle, an upper bound of the controller's own latency). Communication watchdog,
as on the real robot: once commands have arrived, a gap longer than ``watchdog_timeout``
engages the brakes (commands ignored, strong joint damping) and logs it; the next valid command
releases them. Until the first command the arm floats in gravity compensation (teaching).

QoS, chosen so that nothing the tests rely on can be lost and any subscriber matches
------------------------------------------------------------------------------------
* ``joint_states``, ``/clock``: reliable, keep last 10, volatile. At 1 kHz on one host reliable
  delivery is cheap and a lockstep controller must see every state; keep-last never blocks.
* ``drill/pose``: reliable, keep last 10. A camera stream could be best effort, but a reliable
  publisher matches both reliable and best-effort subscribers, a best-effort one only the latter.
* ``effort_controller/commands``, ``sim/hand_wrench``: reliable, keep last 10: a lost
  lockstep command would stall the loop. Publishers must be reliable (the ROS default).

Viewer (parameter ``viewer``, or the flag ``sim_bridge --viewer``): MuJoCo's passive viewer on
the scene. With ``mode:=realtime`` a person teaches by dragging the arm with the mouse (double
click a link, then Ctrl + right drag pushes it: MuJoCo's perturbation) and presses Home
(``start_demo``), Insert (``insert_here``) or End (``finish_demo``) to call the services of the
recorder node ``recorder``. Without a display (neither ``DISPLAY`` nor ``WAYLAND_DISPLAY``), with
``MUJOCO_GL`` other than ``glfw``, or when the window cannot open, the node says why in a warning
and runs headless.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped, PoseStamped, WrenchStamped
from rclpy.exceptions import NameValidationException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.validate_topic_name import validate_topic_name
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger

from kp_promp.robot import BASE_FRAME, JOINT_NAMES, TORQUE_LIMITS
from kp_promp.ros.common import CPU_AFFINITY_SPEC, CPU_LATENCY_SPEC, ThrottledLog, hold_cpu_latency, pin_node, run_node
from kp_promp.ros.dedicated import DedicatedSubscriptions, Topic
from kp_promp.ros.parameters import Spec, declare_parameters
from kp_promp.runtime import realtime_scheduling
from sim_bridge.camera import CameraConfig
from sim_bridge.plate_pushing import DRAG_DURATION, PlatePushingScene
from sim_bridge.sim import Divergence, PandaScene, SimState
from sim_bridge.tasks import ALL_SCENARIO_NAMES, TASKS, scene_class

__all__ = ["PARAMETERS", "SimBridgeNode", "main"]


def _below(limit: float):
    """A check that a number is strictly below ``limit`` (ROS ranges are closed)."""
    return lambda value: None if value < limit else f"must be < {limit:g}, got {value!r}"


def _service_name(name: str) -> str | None:
    try:
        validate_topic_name(name, is_service=True)
    except NameValidationException as error:
        return str(error).splitlines()[0]
    return None


_MODES = ("lockstep", "realtime")
_POSITIVE = {"low": 0.0, "low_open": True}

#: Parameters: name -> Spec (default, description, range). ``config/sim_bridge.yaml`` holds the same
#: defaults. Which ones change at run time, and when, is said in the module docstring.
PARAMETERS: dict[str, Spec] = {
    "mode": Spec("realtime", "lockstep (one control period per command) or realtime (wall-clock pacing)",
                 choices=_MODES, read_only=True),
    "scenario": Spec("demo1", "scenario preset of any task: drill demo1.., test1.., handover, random; peg-in-hole "
                              "peg1.., pegtest1..; plate pushing plate1.. (read at each reset)",
                     choices=ALL_SCENARIO_NAMES),
    "seed": Spec(0, "seed of every random element: camera noise and drop-outs, the random layout (read at each "
                    "reset)", low=0),
    "control_period": Spec(0.001, "s of physics per step, i.e. per command in lockstep and per joint state",
                           low=1e-4, high=0.02, read_only=True,
                           constraints="control_period / physics_substeps within 1e-05..0.01 s"),
    "physics_substeps": Spec(1, "MuJoCo steps per control period", low=1, high=1000, read_only=True),
    "joint_friction": Spec(True, "model the arm joints' Coulomb friction"),
    "grasp_force": Spec(30.0, "N, force limit of a grasp", low=1.0, high=140.0),
    "gripper_speed": Spec(0.1, "m/s, opening width speed of the fingers", low=0.001, high=0.5),
    "camera_rate": Spec(30.0, "Hz, drill pose estimates (read at each reset)", **_POSITIVE),
    "camera_position_noise": Spec(0.002, "m, standard deviation per axis (read at each reset)", low=0.0),
    "camera_orientation_noise": Spec(0.01, "rad, standard deviation per axis (read at each reset)", low=0.0),
    "camera_latency": Spec(0.04, "s between capture and publication, sim time (read at each reset)", low=0.0),
    "camera_dropout": Spec(0.05, "probability that an estimate is lost (read at each reset)", low=0.0, high=1.0,
                           check=_below(1.0), constraints="value < 1"),
    "camera_fov_check": Spec(False, "lose estimates when the drill is out of the wrist camera's view (read at "
                                    "each reset)"),
    "camera_hfov_deg": Spec(69.0, "degrees, horizontal field of view of the wrist camera (read at each reset)",
                            high=180.0, check=_below(180.0), constraints="value < 180", **_POSITIVE),
    "camera_vfov_deg": Spec(42.0, "degrees, vertical field of view of the wrist camera (read at each reset)",
                            high=180.0, check=_below(180.0), constraints="value < 180", **_POSITIVE),
    "hand_wrench_hold": Spec(0.1, "s of sim time a hand wrench stays applied after its message", **_POSITIVE),
    "max_hand_force": Spec(200.0, "N, largest hand force accepted (norm); a person pushes with well under "
                                  "200 N, and 1e6 N make the physics diverge", high=1000.0, **_POSITIVE),
    "max_hand_torque": Spec(20.0, "Nm, largest hand torque accepted (norm); a twisting hand gives a few Nm, "
                                  "the Panda's wrist motors 12 Nm", high=100.0, **_POSITIVE),
    "watchdog_timeout": Spec(0.1, "s without effort command after which the arm brakes (realtime)", **_POSITIVE),
    "brake_damping": Spec(500.0, "Nm s/rad, joint damping while braked", low=1.0, high=1e5),
    "lockstep_republish_period": Spec(0.2, "s (wall) between republications of an unchanged state (lockstep)",
                                      **_POSITIVE),
    "lockstep_idle_timeout": Spec(0.2, "s (wall) without command after which hand wrenches make the sim run in "
                                       "real time (lockstep); 0 disables", low=0.0),
    "report_period": Spec(5.0, "s (wall) between real-time factor reports (realtime)", **_POSITIVE),
    "ground_truth_rate": Spec(30.0, "Hz (sim time) of sim/drill/true_pose and sim/drill/status; 0 disables",
                              low=0.0),
    "realtime_priority": Spec(0, "SCHED_FIFO priority (1-99) of the physics thread and of the thread that takes "
                                 "the effort commands, as on a real arm's controller (a PREEMPT_RT kernel and an "
                                 "rtprio limit for the user); 0: the normal policy. Not permitted by the system: "
                                 "a warning, and the normal policy", low=0, high=99, read_only=True),
    "cpu_dma_latency": CPU_LATENCY_SPEC,
    "cpu_affinity": CPU_AFFINITY_SPEC,
    "viewer": Spec(False, "open MuJoCo's passive viewer (needs a display; headless with a warning without)",
                   read_only=True),
    "recorder": Spec("kp_recorder", "the recorder node whose start_demo, insert_here and finish_demo the "
                                    "viewer's Home, Insert and End keys call", check=_service_name, read_only=True),
}
_CAMERA = {"camera_rate": "rate", "camera_position_noise": "position_noise",
           "camera_orientation_noise": "orientation_noise", "camera_latency": "latency", "camera_dropout": "dropout",
           "camera_fov_check": "fov_check", "camera_hfov_deg": "hfov_deg", "camera_vfov_deg": "vfov_deg"}
#: Viewer keys (GLFW key codes, which MuJoCo's viewer passes on) -> the recorder's service
_VIEWER_KEYS = {268: ("Home", "start_demo"), 260: ("Insert", "insert_here"), 269: ("End", "finish_demo")}
_RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
_THROTTLE = 1.0  # s between repeated warnings of the same kind


class ConfigurationError(ValueError):
    """A parameter value the node cannot work with."""


@dataclass
class _Inputs:
    """What arrived from outside, guarded by the node's lock."""

    command: np.ndarray | None = None
    last_command_wall: float | None = None
    last_wrench_wall: float | None = None
    wrench_expiry: float = -1.0
    wrench_active: bool = False
    rejected: int = 0


class SimBridgeNode(Node):
    """Publishes the scene's state and applies effort commands; see the module docstring.

    ``viewer=True`` is the ``--viewer`` flag (it overrides the parameter); ``node_options`` go
    to :class:`rclpy.node.Node` (``context``, ``namespace``, ``parameter_overrides``, ...).
    """

    def __init__(self, viewer: bool = False, **node_options: Any):
        if viewer:
            node_options["parameter_overrides"] = [*node_options.get("parameter_overrides", ()),
                                                   Parameter("viewer", value=True)]
        super().__init__("sim_bridge", **node_options)
        declare_parameters(self, PARAMETERS, on_set=self._check_changes)
        # every parameter's current value, guarded by the lock; the post-set callback keeps it in step
        self._settings = {name: self.get_parameter(name).value for name in PARAMETERS}
        self.mode = self._settings["mode"]
        self.scene = self._make_scene()
        self._lock = threading.Lock()
        self._inputs = _Inputs()
        self._refusals = ThrottledLog(self, _THROTTLE)  # per kind: a flood of one kind hides no other
        self._last_step_wall = time.monotonic()
        self._joint_state = JointState(name=list(JOINT_NAMES))
        self._joint_pub = self.create_publisher(JointState, "joint_states", _RELIABLE)
        self._clock_pub = self.create_publisher(Clock, "/clock", _RELIABLE)
        self._drill_pub = self.create_publisher(PoseStamped, "drill/pose", _RELIABLE)
        self._truth_pub = self.create_publisher(PoseStamped, "sim/drill/true_pose", _RELIABLE)
        self._status_pub = self.create_publisher(String, "sim/drill/status", _RELIABLE)
        self._task_pubs = {task: self.create_publisher(String, f"sim/{task}/status", _RELIABLE)
                           for task in TASKS if task != PandaScene.task}
        self._object_pubs = {name: self.create_publisher(PoseStamped, f"{name}/pose", _RELIABLE)
                             for _, scene in TASKS.values() for name in scene.task_objects}
        self._truth_period = self._period_of(self._settings["ground_truth_rate"])
        self._next_truth = 0.0
        self._divergences = 0  # of the scene's, reported so far
        pin_node(self, self._settings["cpu_affinity"])  # before the threads below: they inherit it
        self._cpu_latency = hold_cpu_latency(self, self._settings["cpu_dma_latency"])
        # the 1 kHz path on a thread of its own (kp_promp.ros.dedicated); _on_command takes the lock itself
        self._commands = DedicatedSubscriptions(
            self, [Topic(Float64MultiArray, "effort_controller/commands", self._on_command, _RELIABLE)],
            priority=self._settings["realtime_priority"])
        self.create_subscription(WrenchStamped, "sim/hand_wrench", self._on_wrench, _RELIABLE)
        self.create_subscription(PointStamped, "sim/plate_pushing/drag", self._on_plate_drag, _RELIABLE)
        self.create_service(SetBool, "gripper/command", self._on_gripper)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self._recorder_clients = ({service: self.create_client(Trigger, f"{self._settings['recorder']}/{service}")
                                   for _, service in _VIEWER_KEYS.values()} if self._settings["viewer"] else {})
        self._viewer = self._open_viewer() if self._settings["viewer"] else None
        self._last_sync = 0.0
        self._stop = threading.Event()
        self._publish(self.scene.state())
        self._republish_timer = (self.create_timer(self._settings["lockstep_republish_period"], self._republish)
                                 if self.mode == "lockstep" else None)
        self._report = _PacingReport(self.get_logger(), self._settings["report_period"], self.scene.control_period)
        self._command_timing = _CommandTiming()
        self._stats_pub = (self.create_publisher(String, "sim/control_stats", _RELIABLE)
                           if self.mode == "realtime" else None)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._pacer = threading.Thread(target=self._pace, name="sim_bridge_pacer", daemon=True)
        self._pacer.start()
        self.get_logger().info(
            f"{self.mode} sim of scenario {self.scene.scenario.name!r} (seed {self.scene.seed}), "
            f"{1.0 / self.scene.control_period:.0f} Hz, {self.scene.substeps} substep(s)")
        if self._viewer is not None and self.mode == "lockstep":
            self.get_logger().warn("viewer in lockstep mode: time only passes with effort commands or hand "
                                   "wrenches; use mode:=realtime to drag the arm with the mouse")

    # ------------------------------------------------------------------ configuration
    def _camera_config(self, settings: dict[str, Any]) -> CameraConfig:
        return CameraConfig(**{field: settings[name] for name, field in _CAMERA.items()})

    def _make_scene(self, start_time: float = 0.0) -> PandaScene:
        """The scene of the ``scenario`` parameter's task, its clock starting at ``start_time`` (s)."""
        settings = self._settings
        timestep = settings["control_period"] / settings["physics_substeps"]
        if not 1e-5 <= timestep <= 0.01:
            raise ConfigurationError(f"control_period / physics_substeps = {timestep:g} s per MuJoCo step: "
                                     "expected 1e-05..0.01 s")
        try:
            return scene_class(settings["scenario"])(
                settings["scenario"], seed=settings["seed"], control_period=settings["control_period"],
                substeps=settings["physics_substeps"], grasp_force=settings["grasp_force"],
                gripper_speed=settings["gripper_speed"], camera=self._camera_config(settings),
                brake_damping=settings["brake_damping"], joint_friction=settings["joint_friction"],
                max_hand_force=settings["max_hand_force"],
                max_hand_torque=settings["max_hand_torque"], start_time=start_time)
        except (TypeError, ValueError) as error:
            raise ConfigurationError(str(error)) from error

    @staticmethod
    def _period_of(rate: float) -> float | None:
        return 1.0 / rate if rate > 0.0 else None

    def _check_changes(self, changes: dict[str, Any]) -> str | None:
        """Run-time rule beyond each value's own range: the camera model takes the set as a whole."""
        if any(name in _CAMERA for name in changes):
            try:
                self._camera_config({**self._settings, **changes})
            except ValueError as error:
                return str(error)
        return None

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        """Post-set: make accepted changes take effect (camera, scenario and seed wait for the reset)."""
        scene = self.scene
        with self._lock:
            for parameter in parameters:
                name, value = parameter.name, parameter.value
                if name not in PARAMETERS:
                    continue
                self._settings[name] = value
                if name in ("grasp_force", "gripper_speed", "brake_damping", "joint_friction", "max_hand_force",
                            "max_hand_torque"):
                    setattr(scene, name, value)
                    if name == "grasp_force":
                        scene.gripper(scene.grasping)  # the new force limit, same opening target
                    elif name == "brake_damping" and scene.braked:
                        scene.brake(True)
                elif name == "ground_truth_rate":
                    self._truth_period, self._next_truth = self._period_of(value), scene.time
                elif name == "lockstep_republish_period" and self._republish_timer is not None:
                    self._republish_timer.timer_period_ns = int(round(value * 1e9))
                elif name == "report_period":
                    self._report.period = value

    # ------------------------------------------------------------------ inputs
    def _on_command(self, message: Float64MultiArray) -> None:
        torque = np.asarray(message.data, dtype=float)
        if torque.shape != (7,) or not np.all(np.isfinite(torque)):
            reason = (f"{torque.size} values instead of 7" if torque.shape != (7,) else
                      f"non-finite values at joints {np.flatnonzero(~np.isfinite(torque)) + 1}")
            with self._lock:
                self._inputs.rejected += 1
                count = self._inputs.rejected
            self.get_logger().warn(f"rejected effort command ({reason}); not applied ({count} rejected so far)",
                                   throttle_duration_sec=_THROTTLE)
            return
        if np.any(np.abs(torque) > TORQUE_LIMITS):
            joints = np.flatnonzero(np.abs(torque) > TORQUE_LIMITS) + 1
            self.get_logger().warn(f"effort command saturated at the torque limits (joints {joints})",
                                   throttle_duration_sec=5.0)
        with self._lock:
            self._inputs.command = torque
            self._inputs.last_command_wall = time.monotonic()
            self._command_timing.command_arrived(self._inputs.last_command_wall)
            if self.scene.braked:
                self.scene.brake(False)
                self.get_logger().info("effort commands resumed: brakes released")
            if self.mode == "lockstep":
                self._step_and_publish(torque)

    def _on_wrench(self, message: WrenchStamped) -> None:
        force, torque = message.wrench.force, message.wrench.torque
        with self._lock:
            try:  # the scene checks the frame, the values and their bounds before it changes anything
                self.scene.set_hand_wrench([force.x, force.y, force.z], [torque.x, torque.y, torque.z],
                                           message.header.frame_id or BASE_FRAME)
            except ValueError as error:  # the kind: what the scene found wrong (frame, force, torque)
                self._refusals.warn(f"wrench {str(error).partition(':')[0]}",
                                    f"rejected hand wrench: {error}; not applied")
                return
            self._inputs.wrench_expiry = self.scene.time + self._settings["hand_wrench_hold"]
            self._inputs.wrench_active = True
            self._inputs.last_wrench_wall = time.monotonic()

    def _on_plate_drag(self, message: PointStamped) -> None:
        target = (message.point.x, message.point.y)
        with self._lock:
            try:
                if not isinstance(self.scene, PlatePushingScene):
                    raise ValueError(f"scenario: {self.scene.scenario.name!r} has no plate")
                if message.header.frame_id not in ("", BASE_FRAME):
                    raise ValueError(f"frame: {message.header.frame_id!r}, expected {BASE_FRAME!r}")
                self.scene.drag(target, self.scene.time + DRAG_DURATION)
            except ValueError as error:
                self._refusals.warn(f"plate drag {str(error).partition(':')[0]}",
                                    f"rejected plate drag: {error}; not applied")
                return
        self.get_logger().info(f"dragging the plate towards ({target[0]:.3f}, {target[1]:.3f}) for {DRAG_DURATION:g} s")

    def _on_gripper(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        with self._lock:
            self.scene.gripper(request.data)
        response.success = True
        response.message = (f"grasping with up to {self.scene.grasp_force:g} N" if request.data else "opening")
        self.get_logger().info(f"gripper: {response.message}")
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            scenario, seed = self._settings["scenario"], self._settings["seed"]
            if scene_class(scenario) is not type(self.scene):  # another task: its own scene
                if self._viewer is not None:
                    response.success = False
                    response.message = (f"scenario {scenario!r} is a task of its own: the viewer shows this scene, "
                                        "restart the node with the new scenario")
                    return response
                self.scene = self._make_scene(start_time=self.scene.time)  # its clock runs on
            self.scene.camera_config = self._camera_config(self._settings)
            state = self.scene.reset(scenario, seed)
            self._inputs = _Inputs()
            self._next_truth = state.time
            self._divergences = 0
            self._publish(state)
        response.success = True
        response.message = f"reset to scenario {scenario!r} (seed {seed})"
        self.get_logger().info(response.message)
        return response

    def _on_viewer_key(self, key: int) -> None:
        """MuJoCo's viewer thread: Home, Insert, End call the recorder's services (asynchronously)."""
        if key not in _VIEWER_KEYS:
            return
        label, service = _VIEWER_KEYS[key]
        client = self._recorder_clients[service]
        if not client.service_is_ready():
            self.get_logger().warn(f"viewer key {label}: service {self.resolve_service_name(client.srv_name)} "
                                   "is not available")
            return

        def done(future) -> None:
            response = future.result()
            text = f"viewer key {label}: {service}: {response.message or ('done' if response.success else 'refused')}"
            if response.success:  # (rclpy wants one severity per call site)
                self.get_logger().info(text)
            else:
                self.get_logger().warn(text)

        client.call_async(Trigger.Request()).add_done_callback(done)

    # ------------------------------------------------------------------ stepping
    def _step_and_publish(self, torque: np.ndarray | None) -> None:
        """One control period with the lock held."""
        if self._inputs.wrench_active and self.scene.time >= self._inputs.wrench_expiry:
            self.scene.set_hand_wrench(np.zeros(3))
            self._inputs.wrench_active = False
        self._publish(self.scene.step(torque))
        if len(self.scene.divergences) > self._divergences:
            self._report_divergence(self.scene.divergences[-1])
        elif self._truth_period is not None and self.scene.time + 1e-9 >= self._next_truth:
            self._next_truth = self.scene.time + self._truth_period
            self._publish_ground_truth()
        if self._viewer is not None and time.monotonic() - self._last_sync > 1 / 60:  # the viewer draws at 60 Hz
            self._last_sync = time.monotonic()
            if self._viewer.is_running():
                self._viewer.sync()
            else:
                self._viewer = None
                self.get_logger().info("viewer closed: running headless")

    def _report_divergence(self, divergence: Divergence) -> None:
        self._divergences = len(self.scene.divergences)
        self._inputs.wrench_active = False  # the scene dropped it
        self.get_logger().error(f"physics diverged at t = {divergence.time:.3f} s: {divergence.reason}; the next "
                                "valid effort command or ~/reset releases the brakes")
        if self._truth_period is not None:
            self._next_truth = self.scene.time + self._truth_period
        self._publish_ground_truth(divergence)

    def _publish_ground_truth(self, divergence: Divergence | None = None) -> None:
        status = self.scene.drill_status()
        self._truth_pub.publish(_pose_message(self.scene.time, status.pose))
        self._status_pub.publish(String(data=json.dumps({
            "stamp": self.scene.time, "held": status.held, "box": status.box, "tilt": status.tilt,
            "toppled": status.toppled, "off_table": status.off_table, "touching": sorted(status.touching),
            "gripper_width": self.scene.gripper_width, "grasping": self.scene.grasping,
            "diverged": divergence is not None, "divergence": None if divergence is None else divergence.reason,
            "divergences": len(self.scene.divergences)})))
        task = self.scene.task_status()
        if task is not None:
            self._task_pubs[self.scene.task].publish(String(data=json.dumps({"stamp": self.scene.time, **task})))
        for name, pose in self.scene.task_poses().items():
            self._object_pubs[name].publish(_pose_message(self.scene.time, pose))

    def _publish(self, state: SimState) -> None:
        stamp = _stamp(state.time)
        message = self._joint_state
        message.header.stamp = stamp
        message.position, message.velocity, message.effort = (state.position.tolist(), state.velocity.tolist(),
                                                              state.effort.tolist())
        # the clock first, then what happened at that time: a node on sim time (a recorder logging at
        # it) has the state's time when the state arrives
        self._clock_pub.publish(Clock(clock=stamp))
        self._joint_pub.publish(message)
        for measurement in self.scene.camera_measurements():  # delivered since the last state
            self._drill_pub.publish(_pose_message(measurement.stamp, measurement.pose))
        self._last_step_wall = time.monotonic()

    def _republish(self) -> None:
        with self._lock:
            if time.monotonic() - self._last_step_wall >= self._settings["lockstep_republish_period"]:
                self._publish(self.scene.state())

    def _hand_idle(self, now: float) -> bool:
        """Lockstep teaching rule: hand wrenches arriving, no effort commands lately."""
        timeout = self._settings["lockstep_idle_timeout"]
        inputs = self._inputs
        return (timeout > 0.0 and inputs.last_wrench_wall is not None and now - inputs.last_wrench_wall < timeout
                and (inputs.last_command_wall is None or now - inputs.last_command_wall >= timeout))

    def _pace(self) -> None:
        """Wall-clock stepping: always in realtime mode, under the teaching rule in lockstep."""
        if (problem := realtime_scheduling(self._settings["realtime_priority"])) is not None:
            self.get_logger().warning(f"physics thread: {problem}; it runs under the normal policy")
        period = self.scene.control_period
        self._report.restart()
        deadline = time.monotonic()
        while not self._stop.is_set() and self.context.ok():
            now = time.monotonic()
            with self._lock:
                running = self.mode == "realtime" or self._hand_idle(now)
                if running:
                    self._watchdog(now)
                    command = None if self.mode == "lockstep" else self._inputs.command
                    try:
                        self._step_and_publish(command)
                    except RuntimeError:  # rclpy's RCLError
                        if self.context.ok():
                            raise
                        return  # shut down between the check and the publication
                    if self._stats_pub is not None:
                        self._command_timing.state_published(self._last_step_wall)
            if not running:
                deadline = time.monotonic()
                self._stop.wait(0.01)
                continue
            if self._report.step(time.monotonic() - deadline) and self._stats_pub is not None:
                with self._lock:
                    window = self._command_timing.take_window()
                self._stats_pub.publish(String(data=json.dumps(window)))
            deadline += period
            delay = deadline - time.monotonic()
            if delay > 0.0:
                time.sleep(delay)
            elif delay < -100 * period:  # far behind: do not try to catch up, restart the clock
                deadline = time.monotonic()

    def _watchdog(self, now: float) -> None:
        last = self._inputs.last_command_wall
        if self.mode != "realtime" or last is None or self.scene.braked:
            return
        limit = self._settings["watchdog_timeout"]
        if now - last > limit:
            self.scene.brake(True)
            self.get_logger().error(f"communication watchdog: no effort command for {1e3 * (now - last):.0f} ms "
                                    f"(limit {1e3 * limit:.0f} ms): brakes engaged")

    # ------------------------------------------------------------------ viewer
    def _open_viewer(self):
        """MuJoCo's passive viewer on the scene, or None after a warning saying why not."""
        reason = None
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            reason = "no display (neither DISPLAY nor WAYLAND_DISPLAY is set)"
        elif os.environ.get("MUJOCO_GL", "glfw") != "glfw":
            reason = f"MuJoCo's viewer needs MUJOCO_GL=glfw (or unset), not {os.environ['MUJOCO_GL']!r}"
        else:
            try:
                import glfw
                import mujoco.viewer
                # MuJoCo's viewer exits the process when GLFW cannot start: try it here first
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", glfw.GLFWError)
                    if not glfw.init():
                        reason = f"cannot open the display {os.environ.get('DISPLAY', '')!r}"
                if reason is None:
                    glfw.terminate()
                    return mujoco.viewer.launch_passive(self.scene.model, self.scene.data,
                                                        key_callback=self._on_viewer_key)
            except Exception as error:  # the viewer's failures (GLFW, OpenGL) are not typed
                reason = f"MuJoCo's viewer did not open: {error}"
        self.get_logger().warn(f"viewer: {reason}; running headless")
        return None

    def close(self) -> None:
        self._stop.set()
        self._commands.destroy()
        self._pacer.join(timeout=2.0)
        if self._cpu_latency is not None:
            self._cpu_latency.close()
        if self._viewer is not None:
            self._viewer.close()


class _PacingReport:
    """Real-time factor and overruns of the wall-clock loop, logged every ``period`` s (settable)."""

    def __init__(self, logger, period: float, control_period: float):
        self._logger, self.period, self._control_period = logger, period, control_period
        self.restart()

    def restart(self) -> None:
        self._start = time.monotonic()
        self._steps = self._overruns = 0
        self._worst = 0.0

    def step(self, lateness: float) -> bool:
        """Count one step that began ``lateness`` s after its deadline; True when it reported."""
        self._steps += 1
        if lateness > self._control_period:
            self._overruns += 1
        self._worst = max(self._worst, lateness)
        elapsed = time.monotonic() - self._start
        if elapsed >= self.period:
            factor = self._steps * self._control_period / elapsed
            text = (f"real-time factor {factor:.3f}, {self._overruns} overrun(s) of {self._steps} steps, "
                    f"worst lateness {1e3 * self._worst:.1f} ms")
            if factor < 0.95 or self._overruns > 0.01 * self._steps:
                self._logger.warn(text)
            else:
                self._logger.info(text)
            self.restart()
            return True
        return False


class _CommandTiming:
    """How the controller keeps up, as the robot sees it: per published joint state, whether a command
    arrived before the next state and how long after the state the first one came (wall clock, s)."""

    def __init__(self):
        self._state_wall: float | None = None
        self._latency: float | None = None  # of the current state, once a command answered it
        self._periods = self._missed = 0
        self._latencies: list[float] = []
        self._since = time.time()

    def state_published(self, wall: float) -> None:
        """A new state closes the previous one's period: answered (its latency counts) or missed."""
        if self._state_wall is not None:
            self._periods += 1
            if self._latency is None:
                self._missed += 1
            else:
                self._latencies.append(self._latency)
        self._state_wall, self._latency = wall, None

    def command_arrived(self, wall: float) -> None:
        if self._state_wall is not None and self._latency is None:
            self._latency = wall - self._state_wall

    def take_window(self) -> dict[str, Any]:
        """The window since the last call, and start a new one.

        ``window``: its begin and end (s, system clock, for other processes to align), ``periods``,
        ``missed``, ``latency_us``.
        """
        now = time.time()
        window = {"window": [self._since, now], "periods": self._periods, "missed": self._missed,
                  "latency_us": [round(1e6 * latency, 1) for latency in self._latencies]}
        self._periods = self._missed = 0
        self._latencies = []
        self._since = now
        return window


def _stamp(t: float) -> Time:
    """Sim time ``t`` (s) as a stamp, rounded to the nanosecond."""
    sec, nanosec = divmod(int(round(t * 1e9)), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def _pose_message(t: float, pose) -> PoseStamped:
    message = PoseStamped()
    message.header.stamp = _stamp(t)
    message.header.frame_id = BASE_FRAME
    position, orientation = message.pose.position, message.pose.orientation
    position.x, position.y, position.z = map(float, pose.position)
    orientation.x, orientation.y, orientation.z, orientation.w = map(float, pose.orientation)
    return message


def main(argv: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM (exit code 0); 2 on a configuration error.

    ``--viewer`` (anywhere before ``--ros-args``) is the parameter ``viewer:=true``.
    """
    argv = list(sys.argv if argv is None else argv)
    viewer = "--viewer" in argv
    return run_node(lambda: SimBridgeNode(viewer=viewer), "sim_bridge", [arg for arg in argv if arg != "--viewer"])


if __name__ == "__main__":
    sys.exit(main())
