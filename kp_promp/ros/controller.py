"""``kp_controller``: runs the learned skill on the Panda (the control phase, section IV).

Interface (``~/`` names are the node's; every other name is relative to its namespace: in the
root namespace ``/joint_states``, ``/effort_controller/commands``, ...; all remappable)
---------------------------------------------------------------------------------------------
srv ``~/start``   std_srvs/Trigger: begin, once there is a model, a joint state younger than
                  ``start_state_timeout`` that a Panda can be in (kp_promp.safety) and a pose of
                  every task frame of the model and every object of its context stamped at most
                  ``object_pose_timeout`` before it.
                  The gains are read now: a gain set at run time is used from the next start.
srv ``~/stop``    std_srvs/Trigger: end the run (with the safe stop below).
pub ``effort_controller/commands`` std_msgs/Float64MultiArray: 7 joint torques (Nm), gravity
                  excluded, one per new joint state while running. Never non-finite, always
                  within the torque and torque-rate limits (kp_promp.safety).
pub ``~/reference`` geometry_msgs/PoseStamped: the skill's planned pose now, the mean of the
                  fused trajectory distribution and the interpolated key orientation (every
                  ``reference_divider``-th cycle).
pub ``~/phase``   std_msgs/Float64: the skill's phase (s), after each reference (unstamped: a
                  plot takes its log time; with phase slowing it lags the clock).
pub ``~/events``  std_msgs/String: JSON events (started, gripper, component, retimed, done, stopped,
                  idle, stale_pose, refused) so that runs can be scored from a bag.
sub ``joint_states`` (reliable), ``<object>/pose`` for each name in ``frames`` (best effort: a
    camera), ``model_topic`` (``kp_learner/model``, latched; a new model is used from the next
    start).
client ``gripper/command`` std_srvs/SetBool, called (asynchronously) at the key positions
    where the model's gripper state changes.

Timing: each joint state with a newer stamp is one cycle, ``dt`` the stamp difference (a
lockstep sim republishing an unchanged state is not answered twice). During a run (and its
stop) a state stamped more than ``joint_state_timeout`` after the previous cycle's is
implausible (a clock glitch; the phase must never leap ahead): it is dropped with a throttled
warning. When idle, a state is dropped when its stamp is ahead of the previous state's by more
than ``joint_state_timeout`` plus the steady time between the two (a robot that paused is
fine), unless the next state confirms the leap: then it is the robot's new clock (the start
state is never a lone outlier). The run ends when no plausible new joint
state came for ``joint_state_timeout`` (steady clock), or when no command could be sent (a
refused state, a non-finite result) for that long, reported once per reason as a ``refused``
event. An object pose whose stamp is more than ``object_pose_timeout`` behind the latest joint
state's is kept and reported once (stamps, not the wall clock: a lockstep sim's time stands
still while it waits); poses are ignored from the run's first grasp to its next start (while the
gripper holds the object and after the release: :meth:`kp_promp.skill.SkillController.set_frames`).
The low-pass filter of the poses (``pose_filter_time_constant``) smooths them during a run only: while idle each pose
is taken as it comes, so a run starts from where the object is now, also after a sim's reset put
it elsewhere (the sim's clock runs on across a reset, so time going back cannot tell).

Task context (eq. 5, :mod:`kp_promp.context`): a model whose context names components of object
poses (``context_names``, e.g. ``plate.x``) is conditioned on them live: ``~/start`` reads them
from the latest (filtered) poses of their objects, and every new pose of such an object fuses
again with the new context (:meth:`kp_promp.skill.SkillController.set_context`, in the callback
or on the worker as a new frame pose is), which also chooses the mixture component again
(section III-B, with hysteresis: event ``component`` when it switches; ``started`` gives the
context and the component chosen for the start position). The objects must be among ``frames``
(the subscriptions); a model with an unnamed context, or naming objects this node does not
subscribe to, is refused. A missing, stale or non-finite context is an object pose like any
other: a non-finite pose is ignored, a stale one kept and reported once (``stale_pose``, with the
``context`` components it feeds), and ``~/start`` refuses without a fresh one.

Safe stop
---------
A ros2_control forward command controller applies the last command until a new one comes, so
a controller that merely goes silent leaves its last torque on the arm. Every end of a run
(``done``, ``~/stop``, stale or only implausible joint states, refused commands for too long,
an error in a cycle, SIGINT/SIGTERM) therefore first publishes its ``done``/``stopped`` event
(``reason``: ``finished``, ``request``, ``stale_joint_states``, ``implausible_stamps`` (states
came, but every stamp leapt), ``refused``, ``error``, ``shutdown``; and ``message``), then

1. ramps the torque on the wire to zero at the torque-rate limit: each command moves every
   joint by at most ``torque_rate * control_period`` (1000 Nm/s x 1 ms = 1 Nm) towards zero
   (:class:`kp_promp.safety.TorqueGuard` rate-limiting towards a zero target), so a joint at
   87 Nm is at zero after 87 commands;
2. then keeps publishing zero torques for ``stop_hold_time`` s (steady clock; 0: one zero
   command), and publishes ``idle`` (``reason``, ``commands`` the stop sent, ``zeros`` of them
   zero, ``held`` s between the first and the last zero, ``published`` commands since start-up).

Commands of the stop answer each new joint state, as while running (a lockstep sim steps on
them). When joint states have stopped (none for 10 control periods), a steady timer at the
control period sends them instead, never two within less than a control period, so a stop never
hangs on missing states. A run that never commanded after a finished stop has nothing to ramp:
its ``idle`` follows at once. ``~/start`` during a stop takes over: the new run's first command
is rate-limited from the torque on the wire; a refused start leaves the stop running. SIGINT or
SIGTERM stops the run this way and exits when ``idle``; a second signal cuts the hold short (the
ramp is always completed; SIGKILL is the way out that leaves the last torque on the arm).

Parameters: :data:`PARAMETER_SPECS`. The gains (``stiffness`` ... ``friction_compensation``, and the
opt-in phase slowing ``phase_slowing_distance``, ``phase_rate_time_constant``: kp_promp.phase),
``retiming`` (with ``retiming_threshold``, ``retiming_margin``, ``retiming_max_stretch``:
:class:`kp_promp.skill.RetimingOptions`) and ``reference_divider`` may be set at run time (gains and
re-timing: from the next ``~/start``; the divider at once); every other parameter is read-only.

Re-timing and the fusion (docs/design.md): with ``retiming`` a new object pose that moves the
remaining key positions re-times the rest of the motion (``started`` says whether it is on, event
``retimed`` comes on the first cycle that runs on a new timing, with its ``phase``, the plan's new
``duration`` and the run's count ``retimings`` so far, and the run's end event counts them); with
``background_fusion`` the fusion and the re-timing run on a worker thread (the numba kernels
compiled at start-up) instead of in the pose callback. The control cycle runs on the compiled
kernels of :mod:`kp_promp.kernels` (``SkillController(compiled=True)``, warmed up before the node
subscribes; ``KP_PROMP_NUMBA=0`` keeps numpy), and the executable freezes its start-up objects for
the garbage collector.

Threads (docs/design.md, "Threads of the 1 kHz path"): object poses and joint states are taken by
a thread of their own (:class:`kp_promp.ros.dedicated.DedicatedSubscriptions`, the poses first, so
that a pose that came before a state is fused before its cycle); the executor runs every other
callback; all of them hold one lock.
"""

from __future__ import annotations

import functools
import gc
import json
import math
import signal
import threading
import time
from dataclasses import dataclass

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.exceptions import InvalidTopicNameException
from rclpy.node import Node
from rclpy.signals import uninstall_signal_handlers
from rclpy.validate_topic_name import validate_topic_name
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger

from kp_promp import kernels
from kp_promp.context import context_objects, context_values
from kp_promp.model import KPModel
from kp_promp.robot import PandaModel, panda_limits
from kp_promp.ros.common import (CPU_AFFINITY_SPEC, CPU_LATENCY_SPEC, EVENT_LOG, LATCHED, RELIABLE, SENSOR, STREAM,
                                 ThrottledLog, arm_state, frame_pose_from_msg, hold_cpu_latency, pin_node, pose_to_msg,
                                 run_node, stamp_seconds)
from kp_promp.ros.dedicated import DedicatedSubscriptions, Topic, serialized
from kp_promp.ros.description import DESCRIPTION_SPECS, RobotDescription
from kp_promp.ros.parameters import Spec, declare_parameters
from kp_promp.ros.recorder import frames_problem
from kp_promp.safety import TorqueGuard
from kp_promp.skill import ControllerGains, RetimingOptions, SkillController
from kp_promp.transforms import Pose, PoseFilter

__all__ = ["GAIN_PARAMETERS", "PARAMETERS", "PARAMETER_SPECS", "RETIMING_PARAMETERS", "RUN_TIME_PARAMETERS",
           "ControllerNode", "main"]

#: Without a new joint state for this many control periods, the stop's timer sends its commands.
STATE_GAP_PERIODS = 10
WATCH_PERIOD = 0.02  # s (steady) between checks for stale joint states and poses


def _topic_problem(name: str) -> str | None:
    try:
        validate_topic_name(name)
    except InvalidTopicNameException as error:
        return "not a valid topic name: " + str(error).splitlines()[0]
    return None


_GAINS = ControllerGains()
_RETIMING = RetimingOptions()
_READ_ONLY = " (read at start-up)"
#: The parameters (docs/design.md, kp_controller); config/kp_controller.yaml holds the same defaults.
PARAMETER_SPECS: dict[str, Spec] = {
    "model_topic": Spec("kp_learner/model", "topic of the model document", check=_topic_problem, read_only=True),
    "frames": Spec(["drill"], "objects to subscribe to (<object>/pose); the model's task frames and the objects of "
                              "its context must be among them",
                   check=frames_problem, constraints="names [A-Za-z_][A-Za-z0-9_]*", read_only=True),
    "control_period": Spec(0.001, "s: dt of the first cycle, the torque-rate limit's period (a step of "
                                  "1000 Nm/s times this per command) and the stop timer's period",
                           low=0.0001, high=0.01, read_only=True),
    "joint_state_timeout": Spec(0.5, "s (steady clock) without a plausible new joint state after which the run "
                                     "stops; a state stamped more than this after the previous one is dropped",
                                low=0.0, high=10.0, low_open=True, constraints="larger than control_period",
                                read_only=True),
    "start_state_timeout": Spec(0.5, "s: ~/start needs a joint state at most this old (a waiting lockstep sim "
                                     "republishes every 0.2 s)", low=0.0, high=10.0, low_open=True, read_only=True),
    "object_pose_timeout": Spec(0.5, "s after which an object pose counts as stale (kept, and reported)",
                                low=0.0, high=60.0, low_open=True, read_only=True),
    "pose_filter_time_constant": Spec(0.1, "s: low-pass filter of the object poses (camera noise); 0: none",
                                      low=0.0, high=10.0, read_only=True),
    "reference_divider": Spec(10, "publish ~/reference every n-th cycle (a change applies at once)",
                              low=1, high=1_000_000),
    "stop_hold_time": Spec(0.5, "s (steady clock) of zero torques published after the stop's ramp to zero; "
                                "0: one zero command", low=0.0, high=10.0, read_only=True),
    "stiffness": Spec(_GAINS.stiffness, "K of eq. 7 (1/s^2); used from the next ~/start",
                      low=0.0, high=10_000.0, low_open=True),
    "damping": Spec(-1.0, "D of eq. 7 (1/s); negative: critical, 2 sqrt(K); used from the next ~/start",
                    low=-1.0, high=1000.0),
    "tracking_std": Spec(_GAINS.tracking_std, "m: expected position tracking error, Sigma_y = std^2 I",
                         low=0.0, high=1.0, low_open=True),
    "velocity_tracking_std": Spec(_GAINS.velocity_tracking_std, "m/s: expected velocity tracking error",
                                  low=0.0, high=10.0, low_open=True),
    "orientation_error_std": Spec(_GAINS.orientation_error_std, "rad: expected orientation control error (eq. 10)",
                                  low=0.0, high=math.pi, low_open=True),
    "orientation_gain": Spec(_GAINS.orientation_gain, "K_ori of eq. 10 (1/s)", low=0.0, high=100.0),
    "orientation_damping": Spec(_GAINS.orientation_damping, "D_ori (1/s)", low=0.0, high=1000.0),
    "max_angular_velocity": Spec(_GAINS.max_angular_velocity, "rad/s: clipping of eq. 10",
                                 low=0.0, high=10.0, low_open=True),
    "gripper_dwell": Spec(_GAINS.gripper_dwell, "s the arm rests at a key position while the gripper acts",
                          low=0.0, high=60.0),
    "payload_mass": Spec(_GAINS.payload_mass, "kg carried after a grasp (the robot's load setting)",
                         low=0.0, high=3.0, constraints="the Panda carries at most 3 kg"),
    "friction_compensation": Spec(_GAINS.friction_compensation, "fraction of the nominal joint friction fed forward",
                                  low=0.0, high=1.0),
    "phase_slowing_distance": Spec(_GAINS.phase_slowing_distance,
                                   "Mahalanobis distance d_0 of the TCP from the reference's distribution (with "
                                   "Sigma_y) at which the skill's phase runs at half speed, rate 1 / (1 + (d / "
                                   "d_0)^2): the reference waits while the arm is pushed off (phase slowing, "
                                   "kp_promp.phase; an extension); 0: off, the phase runs with the clock as in the "
                                   "paper; used from the next ~/start", low=0.0, high=100.0),
    "phase_rate_time_constant": Spec(_GAINS.phase_rate_time_constant,
                                     "s: low-pass filter of the phase rate (it changes by at most 1/T per s, the "
                                     "reference's acceleration by at most v / T); used from the next ~/start",
                                     low=0.001, high=10.0),
    "retiming": Spec(False, "re-time the rest of the motion from the current reference when a new object pose "
                            "moves the remaining key positions (eq. 3's exact limits; kp_promp.retiming); false: "
                            "the offline timing, as in the paper; used from the next ~/start"),
    "retiming_threshold": Spec(_RETIMING.threshold, "m: a remaining key position moved this far (on some axis) "
                                                    "from those the timing was computed for re-times the rest; set "
                                                    "it large against what camera noise and the skill itself move "
                                                    "the keys by (a live context, the plate: 1.0, only the limits "
                                                    "re-time); used from the next ~/start",
                               low=0.0, high=1.0),
    "retiming_margin": Spec(_RETIMING.margin, "fraction: the re-timed rest keeps the limits times 1 - margin, so "
                                              "that a noisy pose does not break a re-timed plan (on its limits) "
                                              "again and re-time it at every frame (a live context: 0.03); costs "
                                              "about that fraction of the rest's time; used from the next ~/start",
                            low=0.0, high=0.5),
    "retiming_max_stretch": Spec(_RETIMING.max_stretch, "a re-timing whose rest would be longer than this times "
                                                        "the offline timing's rest from the same point of the "
                                                        "motion is not used (the current timing is kept); used "
                                                        "from the next ~/start", low=1.0, high=100.0),
    "background_fusion": Spec(False, "fuse a new object pose (eq. 5-6, the key orientations) and re-time on a "
                                     "worker thread, the latest pose winning, used from the first cycle after it "
                                     "is ready: every cycle within budget (a real arm); false: in the pose callback, "
                                     "so that lockstep runs and replays are deterministic",
                              read_only=True),
    "realtime_priority": Spec(0, "SCHED_FIFO priority of the thread that takes the joint states and object poses and "
                                 "runs the cycle (1-99), as a real arm's control loop runs (libfranka, franka_ros2: "
                                 "a PREEMPT_RT kernel and an rtprio limit for the user); 0: the normal policy. Not "
                                 "permitted by the system: a warning, and the normal policy",
                              low=0, high=99, read_only=True),
    "cpu_dma_latency": CPU_LATENCY_SPEC,
    "cpu_affinity": CPU_AFFINITY_SPEC,
    **DESCRIPTION_SPECS,
}
#: ``name -> (default, description)``, as test_nodes reads it.
PARAMETERS: dict[str, tuple[object, str]] = {name: (spec.default, spec.description)
                                             for name, spec in PARAMETER_SPECS.items()}
#: The parameters of :class:`ControllerGains`, read at each ~/start (``damping`` < 0: critical).
GAIN_PARAMETERS = ("stiffness", "damping", "tracking_std", "velocity_tracking_std", "orientation_error_std",
                   "orientation_gain", "orientation_damping", "max_angular_velocity", "gripper_dwell", "payload_mass",
                   "friction_compensation", "phase_slowing_distance", "phase_rate_time_constant")
#: The parameters of :class:`RetimingOptions` (besides ``retiming`` itself), read at each ~/start.
RETIMING_PARAMETERS = {"retiming_threshold": "threshold", "retiming_margin": "margin",
                       "retiming_max_stretch": "max_stretch"}
#: Parameters that may be set at run time; all others are read-only.
RUN_TIME_PARAMETERS = (*GAIN_PARAMETERS, "reference_divider", "retiming", *RETIMING_PARAMETERS)
assert all(PARAMETER_SPECS[name].read_only == (name not in RUN_TIME_PARAMETERS) for name in PARAMETER_SPECS)


@dataclass
class _Stop:
    """A stop in progress: the ramp to zero and the hold (see the module docstring)."""

    reason: str
    guard: TorqueGuard  # rate-limits from the torque on the wire towards zero
    zero_since: float | None = None  # steady time of the first zero command
    commands: int = 0
    zeros: int = 0
    by_timer: bool = False  # whether the latest command came from the timer


class ControllerNode(Node):
    """See the module docstring."""

    def __init__(self, context: Context | None = None, handle_signals: bool = False):
        """``context``: rclpy's context of the node (None: the global one), e.g. a test's own.
        ``handle_signals``: SIGINT and SIGTERM stop a run safely (the process's node), from before the
        node subscribes to anything on: a signal that comes once it can be seen on the graph is one."""
        super().__init__("kp_controller", context=context)
        self._previous_handlers: dict[int, object] = {}  # signal: rclpy's handler, while this node's is installed
        try:
            self._set_up(handle_signals)
        except BaseException:
            # not left to the garbage collector: finalised at some later allocation, after its context was shut
            # down, the node's rmw teardown spun forever under the interpreter lock (seen in a test worker)
            self._restore_signal_handlers()
            self.destroy_node()
            raise

    def _set_up(self, handle_signals: bool) -> None:
        """Parameters, robot model, publishers, services, timers, then the subscriptions (see __init__)."""
        # joint states and object poses arrive on a thread of their own (the 1 kHz path, kp_promp.ros.dedicated);
        # every other callback holds this lock as they do, so that the node's state is only ever touched by one at
        # a time
        self._callback_lock = threading.RLock()
        locked = functools.partial(serialized, self._callback_lock)
        declare_parameters(self, PARAMETER_SPECS, on_set=locked(self._check_change))
        value = self._value
        self._period = value("control_period")
        self._state_timeout = value("joint_state_timeout")
        if not self._state_timeout > self._period:
            raise ValueError(f"parameter joint_state_timeout: must be larger than control_period ({self._period} s), "
                             f"got {self._state_timeout}")
        self._start_timeout, self._pose_timeout = value("start_state_timeout"), value("object_pose_timeout")
        self._divider, self._hold_time = value("reference_divider"), value("stop_hold_time")
        self._frames = tuple(f for f in value("frames") if f)
        self._background = value("background_fusion")
        # the compiled cycle (and fusion) kernels: compiled (or loaded from numba's cache) now, before any subscription
        self._compiled = kernels.warm_up()
        self.gains = self._read_gains()
        self.robot = RobotDescription(self, on_change=locked(self._use_robot))
        # the limits of the model in use (an FR3 waiting for its description: the Panda's until then)
        self._use_robot(self.robot.model)
        self._zero = np.zeros(7)
        self._log = ThrottledLog(self)
        self.model: KPModel | None = None
        self.skill: SkillController | None = None
        self._joint_state = None  # (ArmState, steady receive time, header stamp) of the latest plausible state
        self._filters = {name: PoseFilter(value("pose_filter_time_constant")) for name in self._frames}
        self._latest_stamp: float | None = None  # of the latest plausible joint state
        self._leap_stamp: float | None = None  # of the latest dropped one (a second confirms a new clock)
        self._dropped = 0  # implausible stamps dropped since the last plausible cycle
        self._last_stamp: float | None = None  # of the latest cycle (run or stop)
        self._last_cycle = 0.0  # steady time of the latest cycle: the watchdog's reference
        self._last_command = 0.0  # steady time of the latest command sent
        self._wire: np.ndarray | None = None  # the torque last sent, until a stop has held zero
        self._published = 0
        self._stop: _Stop | None = None
        self._refusal: str | None = None  # the reason of the current run of refused cycles
        self._cycles = 0
        self._stale_reported: set[str] = set()
        self._signals, self._shutting_down = 0, False
        self._command_pub = self.create_publisher(Float64MultiArray, "effort_controller/commands", STREAM)
        self._reference_pub = self.create_publisher(PoseStamped, "~/reference", RELIABLE)
        self._phase_pub = self.create_publisher(Float64, "~/phase", RELIABLE)
        self._event_pub = self.create_publisher(String, "~/events", EVENT_LOG)
        self._gripper = self.create_client(SetBool, "gripper/command")
        self._gripper_name = self.resolve_service_name("gripper/command")
        self._model_topic = self.create_subscription(String, value("model_topic"), locked(self._on_model),
                                                     LATCHED).topic_name
        self.create_service(Trigger, "~/start", locked(self._on_start))
        self.create_service(Trigger, "~/stop", locked(self._on_stop))
        steady = Clock(clock_type=ClockType.STEADY_TIME)  # not sim time: a waiting lockstep sim's clock stands still
        self.create_timer(WATCH_PERIOD, locked(self._watch), clock=steady)
        self._stop_timer = self.create_timer(self._period, locked(self._on_stop_timer), clock=steady, autostart=False)
        self._signal_guard = self.create_guard_condition(locked(self._on_signal))
        if handle_signals:
            self._handle_signals()
        self.add_post_set_parameters_callback(locked(self._on_parameters_set))
        # the poses first: one that came before a joint state is fused before that state's cycle
        topics = [Topic(PoseStamped, f"{name}/pose", functools.partial(self._on_pose, name), SENSOR)
                  for name in self._frames]
        pin_node(self, value("cpu_affinity"))  # before the threads below: they inherit it
        self._cpu_latency = hold_cpu_latency(self, value("cpu_dma_latency"))
        self._dedicated = DedicatedSubscriptions(
            self, [*topics, Topic(JointState, "joint_states", self._on_joint_state, RELIABLE)], self._callback_lock,
            priority=value("realtime_priority"))
        *pose_topics, self._joint_topic = self._dedicated.topic_names
        self._pose_topics = dict(zip(self._frames, pose_topics))
        self.get_logger().info(f"waiting for a model on {self._model_topic}, joint states on {self._joint_topic} "
                               "and object poses; call ~/start")

    def _value(self, name: str):
        return self.get_parameter(name).value

    # -- parameters ------------------------------------------------------------------------

    def _read_gains(self) -> ControllerGains:
        values = {name: self._value(name) for name in GAIN_PARAMETERS}
        damping = values.pop("damping")
        return ControllerGains(**values, damping=None if damping < 0 else damping)

    def _check_change(self, changes: dict) -> str | None:
        fixed = [name for name in changes if name not in RUN_TIME_PARAMETERS]
        return f"{fixed[0]} is read at start-up only" if fixed else None  # (read-only ones do not get here)

    def _on_parameters_set(self, parameters) -> None:
        for parameter in parameters:
            if parameter.name == "reference_divider":
                self._divider = parameter.value
            if parameter.name in RUN_TIME_PARAMETERS:
                when = " (used from the next ~/start)" if parameter.name in GAIN_PARAMETERS else ""
                self.get_logger().info(f"parameter {parameter.name} = {parameter.value!r}{when}")

    # -- inputs ----------------------------------------------------------------------------

    def _on_model(self, message: String) -> None:
        try:
            model = KPModel.from_json(message.data, "model message")
        except Exception as error:  # noqa: BLE001 - the core raises ValueError; anything else must not kill the node
            self.get_logger().error(f"ignored a model: {error}")
            self._event("refused", what="model", reason=str(error))
            return
        problem = self._model_problem(model)
        if problem is not None:
            self.get_logger().error(f"ignored a model: {problem}")
            self._event("refused", what="model", reason=problem)
            return
        self.model = model
        note = " (used from the next start)" if self.skill is not None else ""
        self.get_logger().info(f"model received: {model.n_key_positions} key positions, T = "
                               f"{model.timing.total:.2f} s{note}")

    def _model_problem(self, model: KPModel) -> str | None:
        """Why this node cannot run ``model`` (None: it can)."""
        if model.context_dim and not model.context_names:
            return (f"its context of {model.context_dim} values has no component names (learned from "
                    "demonstrations without context_names): this node cannot read it")
        missing = [f for f in model.frames if f != "base" and f not in self._frames]
        if missing:
            return f"it was learned in frames {missing} this node does not subscribe to (parameter frames)"
        missing = [o for o in context_objects(model.context_names) if o not in self._frames]
        if missing:
            return (f"its context {list(model.context_names)} reads objects {missing} this node does not subscribe "
                    "to (parameter frames)")
        return None

    def _needed(self, name: str) -> bool:
        """Whether the model in use needs the pose of object ``name`` (a task frame or its context)."""
        return name in self.model.frames or name in context_objects(self.model.context_names)

    def _task_context(self, model: KPModel):
        """``model``'s context from the latest (filtered) object poses, None without one; ValueError if missing."""
        if not model.context_dim:
            return None
        return context_values(model.context_names, self._current_poses())

    def _on_pose(self, name: str, message: PoseStamped) -> None:
        try:
            pose = frame_pose_from_msg(message, name, self.robot.names.base_frame)
        except ValueError as error:
            self._log.warn(f"pose_{name}", f"ignored a pose of {name}: {error}")
            return
        stamp = stamp_seconds(message.header)
        if self.skill is None:
            self._filters[name].restart(pose, stamp)  # idle: the object where it is now (module docstring)
        else:
            self._filters[name].update(pose, stamp)
        self._stale_reported.discard(name)
        if self.skill is not None:
            try:
                if name in context_objects(self.skill.model.context_names):  # (a new model waits for the next start)
                    previous = self.skill.component
                    self.skill.set_context(self._task_context(self.skill.model), self._current_poses())
                    if self.skill.component != previous:
                        self._event("component", component=self.skill.component, previous=previous,
                                    context=self.skill.context.tolist())
                else:
                    self.skill.set_frames(self._current_poses())
            except Exception as error:  # noqa: BLE001 - ValueError expected; the run goes on with the last fusion
                self._log.warn("frames", f"frames not updated: {error}")

    def _on_joint_state(self, message: JointState) -> None:
        try:
            state = arm_state(message, self.robot.names)
        except ValueError as error:
            self._log.warn("joint_state", f"ignored a joint state: {error}")
            return
        now, stamp = time.monotonic(), state.stamp
        active = self.skill is not None or self._stop is not None
        if active and self._last_stamp is not None:  # the phase must never leap ahead
            jump = leap = stamp - self._last_stamp
        elif self._latest_stamp is not None:  # idle: ahead of the previous state by more than the time since
            jump = stamp - self._latest_stamp
            leap = jump - (now - self._joint_state[1])
        else:
            jump = leap = 0.0
        if leap > self._state_timeout and not self._confirms_leap(stamp, active):
            self._dropped += 1
            self._log.warn("stamp_leap", f"dropped a joint state: its stamp jumped by {jump:.3f} s (more than "
                                         f"joint_state_timeout, {self._state_timeout} s)")
            return
        self._latest_stamp, self._leap_stamp = stamp, None
        self._joint_state = (state, now, message.header.stamp)
        if not active or (self._last_stamp is not None and stamp <= self._last_stamp):
            return  # idle, or a republished (or older) state: answered already
        if self.skill is not None:
            self._cycle(state, message.header.stamp, now)
        else:
            self._last_stamp, self._last_cycle = stamp, now
            self._stop_step(now, by_timer=False)

    def _confirms_leap(self, stamp: float, active: bool) -> bool:
        """While idle, whether ``stamp`` continues the previous dropped leap: the robot's clock jumped."""
        previous, self._leap_stamp = self._leap_stamp, stamp
        return not active and previous is not None and 0.0 <= stamp - previous <= self._state_timeout

    def _cycle(self, state, stamp, now: float) -> None:
        """One control cycle for a new joint state: command, gripper, reference, end."""
        dt = self._period if self._last_stamp is None else state.stamp - self._last_stamp
        self._last_stamp, self._last_cycle, self._dropped = state.stamp, now, 0
        try:
            result = self.skill.step(state.q, state.dq, dt, state.finger_width)
        except Exception as error:  # noqa: BLE001 - never leave the last torque on the arm because of a bug
            self.get_logger().error(f"control cycle failed: {error!r}")
            self._end_run("stopped", "error", f"the control cycle failed ({error!r})")
            return
        if result.retimed:
            self._event("retimed", phase=result.phase, duration=self.skill.plan.duration,
                        retimings=self.skill.retimings)
        if result.torque is None:
            self._log.warn("refused", f"no command: {result.reason}")
            if result.reason != self._refusal:  # one event per run of refusals, not one per cycle
                self._refusal = result.reason
                self._event("refused", what="command", reason=result.reason)
            return
        self._publish(result.torque, now)
        self._refusal = None
        for event in result.events:
            self._command_gripper(event.action == "close", event.key)
        self._cycles += 1
        if self._cycles % self._divider == 0:
            self._publish_reference(result, stamp)
        if result.done:
            self._end_run("done", "finished", f"skill finished at phase {result.phase:.3f} s")

    def _publish(self, torque: np.ndarray, now: float) -> None:
        self._command_pub.publish(Float64MultiArray(data=torque.tolist()))
        self._wire, self._last_command = torque, now
        self._published += 1

    # -- services --------------------------------------------------------------------------

    def _use_robot(self, model: PandaModel | None) -> None:
        """Take the limits (and so the state checks) of a new robot model; runs use it from their start."""
        self._limits = panda_limits() if model is None else model.limits
        self._state_check = TorqueGuard(self._limits, self._period)  # its check of joint states, for ~/start

    def _on_start(self, request, response: Trigger.Response) -> Trigger.Response:
        try:
            if self.skill is not None:
                raise ValueError("already running: call ~/stop first")
            robot = self.robot.model
            if robot is None:
                raise ValueError(f"no robot model yet: waiting for a URDF on "
                                 f"{self.resolve_topic_name('robot_description')}")
            if self.model is None:
                raise ValueError(f"no model received on {self._model_topic}")
            if self._joint_state is None:
                raise ValueError(f"no joint state received on {self._joint_topic}")
            state, received, header_stamp = self._joint_state
            if time.monotonic() - received > self._start_timeout:
                raise ValueError(f"the latest joint state is {time.monotonic() - received:.2f} s old")
            implausible = self._state_check.check_state(state.q, state.dq, self._period)
            if implausible is not None:
                raise ValueError(f"the latest joint state is not one of a Panda: {implausible}")
            self._check_fresh_poses(state.stamp)
            gains = self._read_gains()
            retiming = RetimingOptions(enabled=self.get_parameter("retiming").value,
                                       **{field: self._value(name) for name, field in RETIMING_PARAMETERS.items()})
            skill = SkillController(self.model, gains, robot, self._limits, dt=self._period, retiming=retiming,
                                    background=self._background, compiled=self._compiled)
            events = skill.start(state.q, state.dq, self._current_poses(), self._task_context(self.model))
        except Exception as error:  # noqa: BLE001 - ValueError expected; a refused start must not end a stop
            response.success, response.message = False, f"not started: {error}"
            self.get_logger().warning(response.message)
            return response
        if self._stop is not None:
            self.get_logger().info(f"the stop in progress ({self._stop.reason}) hands over to the new run")
            self._stop = None
            self._stop_timer.cancel()
        skill.guard.reset(self._wire)  # rate-limited from the torque on the wire (zero after a finished stop)
        self.skill, self.gains, self._last_stamp, self._cycles = skill, gains, None, 0
        self._last_command, self._last_cycle, self._refusal, self._dropped = time.monotonic(), time.monotonic(), None, 0
        self._event("started", duration=self.model.timing.total,
                    gains={**{name: getattr(gains, name) for name in GAIN_PARAMETERS if name != "damping"},
                           "damping": gains.position_damping},
                    retiming=skill.retiming.enabled, background_fusion=self._background,
                    retiming_options={field: getattr(skill.retiming, field) for field in RETIMING_PARAMETERS.values()},
                    context=None if skill.context is None else skill.context.tolist(), component=skill.component)
        for event in events:
            self._command_gripper(event.action == "close", event.key)
        # answer the latest state at once: a lockstep sim waits for this command to step
        self._cycle(state, header_stamp, time.monotonic())
        response.success, response.message = True, f"started: T = {self.model.timing.total:.2f} s"
        self.get_logger().info(response.message)
        return response

    def _on_stop(self, request, response: Trigger.Response) -> Trigger.Response:
        if self.skill is None:
            response.success = False
            response.message = "not running" + (" (a stop is in progress)" if self._stop is not None else "")
        else:
            self._end_run("stopped", "request", "stopped on request")
            response.success = True
            response.message = f"stopping: torques ramp to zero, then zero for {self._hold_time} s"
        return response

    # -- the end of a run: the safe stop ---------------------------------------------------

    def _end_run(self, event: str, reason: str, message: str) -> None:
        """End the run: report why, then ramp the torque to zero and hold it (module docstring)."""
        skill, self.skill = self.skill, None
        skill.close()  # the background worker, if any
        self._event(event, reason=reason, message=message, retimings=skill.retimings)
        if self._wire is None:  # nothing sent since the last stop held zero: nothing to ramp
            self.get_logger().info(f"{message}: no command to ramp down")
            self._settle(_Stop(reason, TorqueGuard(self._limits, self._period)), 0.0)
            return
        self.get_logger().info(f"{message}: ramping the torques to zero, then zero for {self._hold_time} s")
        guard = TorqueGuard(self._limits, self._period)
        guard.reset(self._wire)
        self._stop = _Stop(reason, guard)
        self._stop_timer.reset()

    def _stop_step(self, now: float, by_timer: bool) -> None:
        """One command of the stop: a rate-limited step towards zero, or zero during the hold."""
        stop = self._stop
        if stop.by_timer and not by_timer and now - self._last_command < self._period:
            torque = self._wire  # the timer stepped a moment ago: answer this state without another step
        else:
            torque = stop.guard.apply(self._zero)[0]  # zero is finite: never None
        stop.by_timer = by_timer
        self._publish(torque, now)
        stop.commands += 1
        if torque.any():
            return
        stop.zeros += 1
        if stop.zero_since is None:
            stop.zero_since = now
        if now - stop.zero_since >= (self._hold_time if self._signals < 2 else 0.0):
            self._settle(stop, now - stop.zero_since)

    def _on_stop_timer(self) -> None:
        """While joint states have stopped, the stop's commands at the control period."""
        if self._stop is None:
            self._stop_timer.cancel()
            return
        now = time.monotonic()
        if now - self._last_cycle >= STATE_GAP_PERIODS * self._period and now - self._last_command >= self._period:
            self._stop_step(now, by_timer=True)

    def _settle(self, stop: _Stop, held: float) -> None:
        """The stop is over: zero is on the wire (or nothing was ever sent); report ``idle``."""
        self._stop, self._wire = None, None
        self._stop_timer.cancel()
        self.get_logger().info(f"stopped commanding ({stop.reason}) after {stop.commands} stop commands, "
                               f"zero held for {held:.3f} s")
        self._event("idle", reason=stop.reason, commands=stop.commands, zeros=stop.zeros, held=held,
                    published=self._published)
        if self._shutting_down:
            self._shutdown()

    # -- signals ---------------------------------------------------------------------------

    def _handle_signals(self) -> None:
        """Make SIGINT and SIGTERM stop the run safely before the node exits (replaces rclpy's handlers)."""
        uninstall_signal_handlers()
        for signum in (signal.SIGINT, signal.SIGTERM):
            self._previous_handlers[signum] = signal.signal(signum, self._on_signal_received)

    def _on_signal_received(self, signum, frame) -> None:
        # in the main thread between two bytecodes, perhaps inside a callback: only note it and wake the executor
        self._signals += 1
        self._signal_guard.trigger()

    def _on_signal(self) -> None:
        self._shutting_down = True
        if self.skill is not None:
            self._end_run("stopped", "shutdown", "stopping for a signal")
        elif self._stop is None:
            self._shutdown()
        elif self._signals > 1 and self._stop.zero_since is not None:  # impatient: zero is on the wire, go now
            self._settle(self._stop, time.monotonic() - self._stop.zero_since)
        # else the stop in progress ends the process when it is over (a second signal cuts its hold short)

    def _shutdown(self) -> None:
        for publisher in (self._command_pub, self._event_pub):
            publisher.wait_for_all_acked(Duration(seconds=0.5))
        rclpy.try_shutdown(context=self.context)

    def close(self) -> None:
        self._dedicated.destroy()
        if self._cpu_latency is not None:
            self._cpu_latency.close()
        self._restore_signal_handlers()

    def _restore_signal_handlers(self) -> None:
        for signum, handler in self._previous_handlers.items():
            signal.signal(signum, handler)
        self._previous_handlers = {}

    # -- helpers ---------------------------------------------------------------------------

    def _check_fresh_poses(self, now: float) -> None:
        """Refuse to start on a missing, old, or pre-reset (later than ``now``) object pose (frame or context)."""
        for name in dict.fromkeys([*self.model.frames, *context_objects(self.model.context_names)]):
            if name == "base":
                continue
            pose_filter = self._filters.get(name)
            if pose_filter is None or pose_filter.pose is None:
                raise ValueError(f"no pose of {name} received on {self._pose_topics.get(name, f'{name}/pose')}")
            age = now - pose_filter.stamp
            # a pose may be a little ahead of the joint state (another topic); far ahead it is
            # from before a reset of the clock
            if not -0.1 <= age <= self._pose_timeout:
                raise ValueError(f"the pose of {name} is stamped {age:.3f} s before the joint state (needs -0.1 to "
                                 f"{self._pose_timeout} s; far negative: from before a reset)")

    def _current_poses(self) -> dict[str, Pose]:
        return {name: f.pose for name, f in self._filters.items() if f.pose is not None}

    def _watch(self) -> None:
        """End the run on stale joint states or refused commands; report stale object poses (kept) once."""
        if self.skill is None:
            return
        now = time.monotonic()
        age = now - self._last_cycle
        if age > self._state_timeout:
            dropped = f" ({self._dropped} dropped for implausible stamps)" if self._dropped else ""
            self._end_run("stopped", "implausible_stamps" if self._dropped else "stale_joint_states",
                          f"no plausible new joint state for {age:.2f} s{dropped}")
            return
        silent = now - self._last_command
        if silent > self._state_timeout:
            self._end_run("stopped", "refused", f"no command could be sent for {silent:.2f} s ({self._refusal})")
            return
        stamp = self._joint_state[0].stamp  # robot time: sim time in simulation, where a waiting sim stands still
        for name, pose_filter in self._filters.items():
            if pose_filter.pose is None:  # none yet: ~/start refused to run without it
                continue
            age = stamp - pose_filter.stamp
            if self._needed(name) and age > self._pose_timeout and name not in self._stale_reported:
                self._stale_reported.add(name)
                self.get_logger().warning(f"pose of {name} is {age:.2f} s old (more than {self._pose_timeout} s): "
                                          "keeping the last one")
                feeds = [c for c in self.model.context_names if c.split(".")[0] == name]
                self._event("stale_pose", frame=name, age=age, **({"context": feeds} if feeds else {}))

    def _command_gripper(self, close: bool, key: int) -> None:
        self._event("gripper", action="close" if close else "open", key=key)
        if not self._gripper.service_is_ready():
            self.get_logger().error(f"gripper service {self._gripper_name} is not available")
            return
        future = self._gripper.call_async(SetBool.Request(data=close))
        future.add_done_callback(lambda f: None if f.result() is None or f.result().success else
                                 self.get_logger().error(f"gripper refused: {f.result().message}"))

    def _publish_reference(self, result, stamp) -> None:
        message = PoseStamped()
        message.header.frame_id = self.robot.names.base_frame
        message.header.stamp = stamp
        message.pose = pose_to_msg(Pose(result.planned_position, result.reference_orientation))
        self._reference_pub.publish(message)
        self._phase_pub.publish(Float64(data=float(result.phase)))  # after its reference, as often

    def _event(self, event: str, **fields) -> None:
        # stamped with the latest joint state's time (sim time in simulation)
        record = {"event": event, "stamp": None if self._joint_state is None else self._joint_state[0].stamp, **fields}
        self._event_pub.publish(String(data=json.dumps(record, default=float)))


def _node() -> ControllerNode:
    node = ControllerNode(handle_signals=True)
    # what start-up made (modules, kernels, rclpy) is never garbage: frozen, a full collection in a run
    # scans only the run's objects (a pause of milliseconds otherwise)
    gc.collect()
    gc.freeze()
    return node


def main(argv: list[str] | None = None) -> int:
    return run_node(_node, "kp_controller", argv)
