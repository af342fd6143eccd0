"""``sim_bridge``: the MuJoCo scene (:class:`sim_bridge.sim.PandaScene`) as a ROS 2 node.

Interface (names relative to the node, ``sim_bridge``, unless absolute)
-----------------------------------------------------------------------
pub ``/joint_states``   sensor_msgs/JointState, panda_joint1..7 and the two fingers, position,
                        velocity and effort (motor torque incl. gravity compensation), one per
                        control period (1 kHz by default), stamped with sim time.
pub ``/drill/pose``     geometry_msgs/PoseStamped in ``panda_link0``: the wrist camera's drill
                        estimate (30 Hz, noise, latency, drop-outs, optional field of view),
                        stamped with its capture time.
pub ``/clock``          rosgraph_msgs/Clock, sim time, once per control period.
sub ``/effort_controller/commands``  std_msgs/Float64MultiArray, 7 arm torques (Nm), gravity
                        excluded. Wrong length or non-finite values: rejected, logged (throttled),
                        never applied. Torques are saturated at the Panda's limits.
sub ``/sim/hand_wrench`` geometry_msgs/WrenchStamped: a person's hand at the TCP (kinesthetic
                        teaching). ``frame_id`` ``panda_link0`` (or empty) or ``panda_hand_tcp``
                        gives the axes; held for ``hand_wrench_hold`` s of sim time.
pub ``/sim/drill/true_pose`` geometry_msgs/PoseStamped, the drill's true pose, and
pub ``/sim/drill/status`` std_msgs/String, one JSON object: ``stamp``, ``held`` (between the
                        fingers), ``box`` (T1, T2 or null), ``tilt`` (rad), ``toppled``,
                        ``off_table``, ``touching`` (bodies), ``gripper_width`` (m), ``grasping``:
                        ground truth for scoring runs, at ``ground_truth_rate`` (sim time).
srv ``/gripper/command`` std_srvs/SetBool: true = grasp (close with the force limit), false =
                        open. Answers at once; the fingers move over the following periods.
srv ``~/reset``         std_srvs/Trigger: back to the ``scenario`` and ``seed`` parameters (read
                        at each reset, so they can be changed at run time first).

Modes (parameter ``mode``)
--------------------------
``lockstep``: physics advances one control period per valid effort command, then publishes
the new state, in the command's callback; with the same seed and commands a run is
bit-identical. While no command arrives, the current state is republished every
``lockstep_republish_period`` s (wall) with an unchanged stamp, so a controller that starts
late finds a state to answer (a controller answers each stamp once). Teaching rule: while
hand wrenches arrive and no effort command has come for ``lockstep_idle_timeout`` s (wall),
the sim runs in real time with zero torque, so the hand can move the arm; the next command
returns to strict lockstep. Without hand wrenches and commands time stands still.

``realtime``: a thread steps the physics on the wall clock and holds the last command. It logs
the real-time factor and overruns every ``report_period`` s. Communication watchdog, as on the
real robot: once commands have arrived, a gap longer than ``watchdog_timeout`` engages the
brakes (commands ignored, strong joint damping) and logs it; the next valid command releases
them. Until the first command the arm floats in gravity compensation (teaching).

QoS, chosen so that nothing the tests rely on can be lost and any subscriber matches
------------------------------------------------------------------------------------
* ``/joint_states``, ``/clock``: reliable, keep last 10, volatile. At 1 kHz on one host reliable
  delivery is cheap and a lockstep controller must see every state; keep-last never blocks.
* ``/drill/pose``: reliable, keep last 10. A camera stream could be best effort, but a reliable
  publisher matches both reliable and best-effort subscribers, a best-effort one only the latter.
* ``/effort_controller/commands``, ``/sim/hand_wrench``: reliable, keep last 10: a lost
  lockstep command would stall the loop. Publishers must be reliable (the ROS default).

``sim_bridge --viewer`` opens MuJoCo's passive viewer (needs a display; Ctrl + right drag
pushes a link); without a display it exits with a message.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
import warnings
from dataclasses import dataclass

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger

from kp_promp.robot import BASE_FRAME, JOINT_NAMES, TORQUE_LIMITS
from sim_bridge.camera import CameraConfig
from sim_bridge.scenarios import SCENARIO_NAMES, make_scenario
from sim_bridge.sim import PandaScene, SimState

__all__ = ["PARAMETERS", "SimBridgeNode", "main"]

#: Parameters: name -> (default, description). ``config/sim_bridge.yaml`` holds the same defaults.
PARAMETERS: dict[str, tuple[object, str]] = {
    "mode": ("realtime", "lockstep (one control period per command) or realtime (wall-clock pacing)"),
    "scenario": ("demo1", f"scenario preset, one of {', '.join(SCENARIO_NAMES)} (read at each reset)"),
    "seed": (0, "seed of every random element: camera noise and drop-outs, the random layout (read at reset)"),
    "control_period": (0.001, "s of physics per step, i.e. per command in lockstep and per joint state"),
    "physics_substeps": (1, "MuJoCo steps per control period"),
    "joint_friction": (True, "model the arm joints' Coulomb friction"),
    "grasp_force": (30.0, "N, force limit of a grasp"),
    "gripper_speed": (0.1, "m/s, opening width speed of the fingers"),
    "camera_rate": (30.0, "Hz, drill pose estimates"),
    "camera_position_noise": (0.002, "m, standard deviation per axis"),
    "camera_orientation_noise": (0.01, "rad, standard deviation per axis"),
    "camera_latency": (0.04, "s between capture and publication (sim time)"),
    "camera_dropout": (0.05, "probability that an estimate is lost"),
    "camera_fov_check": (False, "lose estimates when the drill is out of the wrist camera's view"),
    "camera_hfov_deg": (69.0, "degrees, horizontal field of view of the wrist camera"),
    "camera_vfov_deg": (42.0, "degrees, vertical field of view of the wrist camera"),
    "hand_wrench_hold": (0.1, "s of sim time a hand wrench stays applied after its message"),
    "watchdog_timeout": (0.1, "s without effort command after which the arm brakes (realtime)"),
    "brake_damping": (500.0, "Nm s/rad, joint damping while braked"),
    "lockstep_republish_period": (0.2, "s (wall) between republications of an unchanged state (lockstep)"),
    "lockstep_idle_timeout": (0.2, "s (wall) without command after which hand wrenches make the sim run in real "
                                   "time (lockstep); 0 disables"),
    "report_period": (5.0, "s (wall) between real-time factor reports (realtime)"),
    "ground_truth_rate": (30.0, "Hz (sim time) of /sim/drill/true_pose and /sim/drill/status; 0 disables"),
}
_MODES = ("lockstep", "realtime")
_TIMING_PARAMETERS = ("hand_wrench_hold", "watchdog_timeout", "lockstep_republish_period", "lockstep_idle_timeout",
                      "report_period")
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
    """Publishes the scene's state and applies effort commands; see the module docstring."""

    def __init__(self, viewer: bool = False):
        super().__init__("sim_bridge")
        for name, (default, description) in PARAMETERS.items():
            self.declare_parameter(name, default, ParameterDescriptor(description=description))
        self.mode = self._param("mode")
        if self.mode not in _MODES:
            raise ConfigurationError(f"mode: expected one of {_MODES}, got {self.mode!r}")
        self.scene = self._make_scene()
        # read once: only scenario and seed may change at run time (they are read at each reset)
        self._timing = {name: self._param(name) for name in _TIMING_PARAMETERS}
        self.add_on_set_parameters_callback(self._check_parameters)
        self._lock = threading.Lock()
        self._inputs = _Inputs()
        self._last_step_wall = time.monotonic()
        self._joint_state = JointState(name=list(JOINT_NAMES))
        self._joint_pub = self.create_publisher(JointState, "/joint_states", _RELIABLE)
        self._clock_pub = self.create_publisher(Clock, "/clock", _RELIABLE)
        self._drill_pub = self.create_publisher(PoseStamped, "/drill/pose", _RELIABLE)
        self._truth_pub = self.create_publisher(PoseStamped, "/sim/drill/true_pose", _RELIABLE)
        self._status_pub = self.create_publisher(String, "/sim/drill/status", _RELIABLE)
        rate = self._param("ground_truth_rate")
        self._truth_period = 1.0 / rate if rate > 0 else None
        self._next_truth = 0.0
        self.create_subscription(Float64MultiArray, "/effort_controller/commands", self._on_command, _RELIABLE)
        self.create_subscription(WrenchStamped, "/sim/hand_wrench", self._on_wrench, _RELIABLE)
        self.create_service(SetBool, "/gripper/command", self._on_gripper)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self._viewer = _open_viewer(self.scene) if viewer else None
        self._last_sync = 0.0
        self._stop = threading.Event()
        self._publish(self.scene.state())
        if self.mode == "lockstep":
            self.create_timer(self._timing["lockstep_republish_period"], self._republish)
        self._pacer = threading.Thread(target=self._pace, name="sim_bridge_pacer", daemon=True)
        self._pacer.start()
        self.get_logger().info(
            f"{self.mode} sim of scenario {self.scene.scenario.name!r} (seed {self.scene.seed}), "
            f"{1.0 / self.scene.control_period:.0f} Hz, {self.scene.substeps} substep(s)")
        if viewer and self.mode == "lockstep":
            self.get_logger().warn("viewer in lockstep mode: time only passes with effort commands or hand "
                                   "wrenches; use mode:=realtime to drag the arm with the mouse")

    # ------------------------------------------------------------------ configuration
    def _param(self, name: str):
        return self.get_parameter(name).value

    def _make_scene(self) -> PandaScene:
        try:
            camera = CameraConfig(rate=self._param("camera_rate"), position_noise=self._param("camera_position_noise"),
                                  orientation_noise=self._param("camera_orientation_noise"),
                                  latency=self._param("camera_latency"), dropout=self._param("camera_dropout"),
                                  fov_check=self._param("camera_fov_check"), hfov_deg=self._param("camera_hfov_deg"),
                                  vfov_deg=self._param("camera_vfov_deg"))
            for name in ("hand_wrench_hold", "watchdog_timeout", "lockstep_republish_period", "report_period"):
                if not self._param(name) > 0.0:
                    raise ValueError(f"{name}: must be positive, got {self._param(name)}")
            for name in ("lockstep_idle_timeout", "ground_truth_rate"):
                if not self._param(name) >= 0.0:
                    raise ValueError(f"{name}: must be zero or positive, got {self._param(name)}")
            return PandaScene(self._param("scenario"), seed=self._param("seed"),
                              control_period=self._param("control_period"),
                              substeps=self._param("physics_substeps"), grasp_force=self._param("grasp_force"),
                              gripper_speed=self._param("gripper_speed"), camera=camera,
                              brake_damping=self._param("brake_damping"),
                              joint_friction=self._param("joint_friction"))
        except (TypeError, ValueError) as error:
            raise ConfigurationError(str(error)) from error

    def _check_parameters(self, parameters) -> SetParametersResult:
        for parameter in parameters:
            if parameter.name == "scenario":
                try:
                    make_scenario(parameter.value)  # the check the next reset makes
                except ValueError as error:
                    return SetParametersResult(successful=False, reason=str(error))
            if parameter.name == "seed" and not (isinstance(parameter.value, int) and parameter.value >= 0):
                return SetParametersResult(successful=False, reason="seed: expected a non-negative integer")
            if parameter.name not in ("scenario", "seed"):
                return SetParametersResult(successful=False, reason=f"{parameter.name}: read at start-up only")
        return SetParametersResult(successful=True)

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
            if self.scene.braked:
                self.scene.brake(False)
                self.get_logger().info("effort commands resumed: brakes released")
            if self.mode == "lockstep":
                self._step_and_publish(torque)

    def _on_wrench(self, message: WrenchStamped) -> None:
        force, torque = message.wrench.force, message.wrench.torque
        with self._lock:
            try:  # the scene checks the frame and the values before it changes anything
                self.scene.set_hand_wrench([force.x, force.y, force.z], [torque.x, torque.y, torque.z],
                                           message.header.frame_id or BASE_FRAME)
            except ValueError as error:
                self.get_logger().warn(f"rejected hand wrench: {error}", throttle_duration_sec=_THROTTLE)
                return
            self._inputs.wrench_expiry = self.scene.time + self._timing["hand_wrench_hold"]
            self._inputs.wrench_active = True
            self._inputs.last_wrench_wall = time.monotonic()

    def _on_gripper(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        with self._lock:
            self.scene.gripper(request.data)
        response.success = True
        response.message = (f"grasping with up to {self.scene.grasp_force:g} N" if request.data else "opening")
        self.get_logger().info(f"gripper: {response.message}")
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        scenario, seed = self._param("scenario"), self._param("seed")
        with self._lock:
            state = self.scene.reset(scenario, seed)
            self._inputs = _Inputs()
            self._next_truth = 0.0
            self._publish(state)
        response.success = True
        response.message = f"reset to scenario {scenario!r} (seed {seed})"
        self.get_logger().info(response.message)
        return response

    # ------------------------------------------------------------------ stepping
    def _step_and_publish(self, torque: np.ndarray | None) -> None:
        """One control period with the lock held."""
        if self._inputs.wrench_active and self.scene.time >= self._inputs.wrench_expiry:
            self.scene.set_hand_wrench(np.zeros(3))
            self._inputs.wrench_active = False
        self._publish(self.scene.step(torque))
        if self._truth_period is not None and self.scene.time + 1e-9 >= self._next_truth:
            self._next_truth = self.scene.time + self._truth_period
            self._publish_ground_truth()
        if self._viewer is not None and time.monotonic() - self._last_sync > 1 / 60:  # the viewer draws at 60 Hz
            self._last_sync = time.monotonic()
            if self._viewer.is_running():
                self._viewer.sync()

    def _publish_ground_truth(self) -> None:
        status = self.scene.drill_status()
        self._truth_pub.publish(_pose_message(self.scene.time, status.pose))
        self._status_pub.publish(String(data=json.dumps({
            "stamp": self.scene.time, "held": status.held, "box": status.box, "tilt": status.tilt,
            "toppled": status.toppled, "off_table": status.off_table, "touching": sorted(status.touching),
            "gripper_width": self.scene.gripper_width, "grasping": self.scene.grasping})))

    def _publish(self, state: SimState) -> None:
        stamp = _stamp(state.time)
        message = self._joint_state
        message.header.stamp = stamp
        message.position, message.velocity, message.effort = (state.position.tolist(), state.velocity.tolist(),
                                                              state.effort.tolist())
        self._joint_pub.publish(message)
        self._clock_pub.publish(Clock(clock=stamp))
        for measurement in self.scene.camera_measurements():  # delivered since the last state
            self._drill_pub.publish(_pose_message(measurement.stamp, measurement.pose))
        self._last_step_wall = time.monotonic()

    def _republish(self) -> None:
        with self._lock:
            if time.monotonic() - self._last_step_wall >= self._timing["lockstep_republish_period"]:
                self._publish(self.scene.state())

    def _hand_idle(self, now: float) -> bool:
        """Lockstep teaching rule: hand wrenches arriving, no effort commands lately."""
        timeout = self._timing["lockstep_idle_timeout"]
        inputs = self._inputs
        return (timeout > 0.0 and inputs.last_wrench_wall is not None and now - inputs.last_wrench_wall < timeout
                and (inputs.last_command_wall is None or now - inputs.last_command_wall >= timeout))

    def _pace(self) -> None:
        """Wall-clock stepping: always in realtime mode, under the teaching rule in lockstep."""
        period = self.scene.control_period
        report = _PacingReport(self.get_logger(), self._timing["report_period"], period)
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
            if not running:
                deadline = time.monotonic()
                self._stop.wait(0.01)
                continue
            report.step(time.monotonic() - deadline)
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
        limit = self._timing["watchdog_timeout"]
        if now - last > limit:
            self.scene.brake(True)
            self.get_logger().error(f"communication watchdog: no effort command for {1e3 * (now - last):.0f} ms "
                                    f"(limit {1e3 * limit:.0f} ms): brakes engaged")

    def close(self) -> None:
        self._stop.set()
        self._pacer.join(timeout=2.0)
        if self._viewer is not None:
            self._viewer.close()


class _PacingReport:
    """Real-time factor and overruns of the wall-clock loop, logged every ``period`` s."""

    def __init__(self, logger, period: float, control_period: float):
        self._logger, self._period, self._control_period = logger, period, control_period
        self._start = time.monotonic()
        self._steps = self._overruns = 0
        self._worst = 0.0

    def step(self, lateness: float) -> None:
        self._steps += 1
        if lateness > self._control_period:
            self._overruns += 1
        self._worst = max(self._worst, lateness)
        elapsed = time.monotonic() - self._start
        if elapsed >= self._period:
            factor = self._steps * self._control_period / elapsed
            text = (f"real-time factor {factor:.3f}, {self._overruns} overrun(s) of {self._steps} steps, "
                    f"worst lateness {1e3 * self._worst:.1f} ms")
            if factor < 0.95 or self._overruns > 0.01 * self._steps:
                self._logger.warn(text)
            else:
                self._logger.info(text)
            self._start, self._steps, self._overruns, self._worst = time.monotonic(), 0, 0, 0.0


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


def _open_viewer(scene: PandaScene):
    """MuJoCo's passive viewer on the scene, or ``ConfigurationError`` with the reason."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ConfigurationError("--viewer needs a display (DISPLAY or WAYLAND_DISPLAY is not set)")
    if os.environ.get("MUJOCO_GL", "glfw") != "glfw":
        raise ConfigurationError(f"--viewer needs MUJOCO_GL=glfw (or unset), not {os.environ['MUJOCO_GL']!r}")
    try:
        import glfw
        import mujoco.viewer
        # MuJoCo's viewer exits the process when GLFW cannot start: try it here first
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", glfw.GLFWError)
            if not glfw.init():
                raise ConfigurationError(f"--viewer: cannot open the display {os.environ.get('DISPLAY', '')!r}")
        glfw.terminate()
        return mujoco.viewer.launch_passive(scene.model, scene.data)
    except ConfigurationError:
        raise
    except Exception as error:  # the viewer's failures (GLFW, OpenGL) are not typed
        raise ConfigurationError(f"--viewer: could not open MuJoCo's viewer: {error}") from error


def main(argv: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM (exit code 0); 2 on a configuration error."""
    argv = list(sys.argv if argv is None else argv)
    viewer = "--viewer" in argv
    argv = [arg for arg in argv if arg != "--viewer"]
    rclpy.init(args=argv)
    node = None
    try:
        node = SimBridgeNode(viewer=viewer)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (ConfigurationError, ParameterException) as error:
        rclpy.logging.get_logger("sim_bridge").fatal(f"configuration error: {error}")
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:  # rclpy's RCLError when a signal shuts the context down during a callback
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
