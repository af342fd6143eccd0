"""``kp_recorder``: records key-position demonstrations with an "insert here" service.

Interface (names relative to the node, ``kp_recorder``)
-------------------------------------------------------
srv ``~/start_demo``   std_srvs/Trigger: begin a demonstration. Fails while one is in progress and
                       without a joint state younger than ``joint_state_timeout``.
srv ``~/insert_here``  std_srvs/Trigger: store the end-effector pose of the latest joint state
                       (forward kinematics with Pinocchio, ``panda_hand_tcp`` in ``panda_link0``)
                       and the gripper state. Fails, with the reason in the response, without a
                       demonstration in progress, without a joint state younger than
                       ``joint_state_timeout`` or without a pose of every task frame younger than
                       ``frame_timeout``. The first key position also takes the task context
                       (``context``), and fails without a pose of each of its objects younger than
                       ``frame_timeout``.
srv ``~/finish_demo``  std_srvs/Trigger: write the demonstration (at least two key positions) to
                       ``demo_dir/<prefix>NNN.json``, atomically; the message gives the path.
srv ``~/discard_demo`` std_srvs/Trigger: drop the demonstration in progress.
pub ``~/key_positions`` geometry_msgs/PoseArray (latched): the key poses of the current (or the
                       last finished) demonstration.
pub ``~/events``       std_msgs/String: one JSON object per service call or command (``event``,
                       ``ok``, ``message``, ``demo``, ``key_positions``, ``stamp``; for
                       ``insert_here`` also ``joint_state_stamp`` and ``frame_stamps``, the stamps of
                       the messages it used, and at the first key position with a context ``context``
                       and ``context_stamps``), so that a bag of a teaching session holds the calls and
                       can be replayed exactly.
sub ``~/command``      std_msgs/String: the same four as words, as a speech front end sends them
                       (``start``, ``insert here``, ``finish``, ``discard``; see :func:`parse_command`).
                       Each is carried out as its service and answered on ``~/events`` with the same
                       event; anything else is refused there (event ``command``, ``ok`` false, the
                       reason) and warned about (throttled).
sub ``joint_states``   sensor_msgs/JointState; ``<object>/pose`` geometry_msgs/PoseStamped for each
                       name in ``frames`` and each object of ``context`` (best effort, like a camera).
                       Both relative: in the root namespace ``/joint_states`` and ``/<object>/pose``.

Parameters: :data:`PARAMETER_SPECS` (``demo_dir``, ``file_prefix``, ``frames`` and ``context`` are read-only:
the folder's lock, journal and numbering and the subscriptions are set up at start-up; the
timeouts, ``gripper_open_width``, ``stop_distance`` and ``stop_angle`` are read at each call, so a change takes
effect at once).

Decisions
---------
* The gripper state of a key position is ``closed`` when the finger width is below
  ``gripper_open_width`` (a grasped drill keeps the fingers apart, but not fully open).
* A stop: the person says "insert here" twice without moving, so that the skill rests there
  (identical consecutive key positions, :mod:`kp_promp.timing`). No two joint states of a real (or
  simulated) arm held by a hand are identical, so an ``insert_here`` whose pose is within
  ``stop_distance`` (2 mm) and ``stop_angle`` (0.02 rad) of the previous key position stores that
  pose again (its own gripper state and stamp), and its message says so. Taught keys closer than
  that are not distinct anyway: the learner's prior on a key position is 5 mm.
* The task frames' poses of a demonstration are those at the last key position before the
  gripper first closes: after that the object moves with the hand.
* The task context (``context``, e.g. ``["plate.x", "plate.y"]``: components of object poses,
  :mod:`kp_promp.context`; only positions, x, y, z) is the one at the first key position: the task
  as it was when the motion began, before the arm touched anything (a pushed plate moves). A
  malformed component or an unknown field refuses the start-up (exit code 2); an object whose pose
  never comes, or a non-finite one (such messages are ignored), makes the first ``insert_here``
  fail, naming the topic, and ``finish_demo`` refuses a demonstration without a context (one
  restored from a journal of a recorder without it); the demonstration in progress is kept.
  The files name the components (``context_names``), which the learner passes on to the model.
* Nothing finished is ever lost: a finished demonstration is validated as the learner will
  load it, written to a temporary file, synced and linked to its name, which never replaces
  an existing file (another number is taken instead); numbering continues after the highest
  existing file. The demonstration in progress is journalled (atomically) after every key
  position to ``.in_progress.json``; a recorder restarted after a crash restores it and says
  so. A journal that cannot be restored is set aside as ``.in_progress.json.<time>.broken``;
  one whose demonstration was written already (a crash between the two steps) is removed.
* One recorder per ``demo_dir``: it holds an exclusive lock on ``demo_dir/.lock`` while it
  runs (released by the kernel, however the process ends); a second one refuses to start.
  Holding it, the recorder removes (and logs) the temporaries of its own files
  (``.<prefix>NNN.json.*.tmp``, ``.in_progress.json.*.tmp``) that a killed run left behind:
  none of them is the only copy of anything (see :func:`kp_promp.documents.remove_temporaries`).
* ``start_demo`` needs a joint state younger than ``joint_state_timeout`` too: a recorder that
  receives none (not yet, or no more) says so at once rather than at the first ``insert_here``.
* ``~/command`` is reliable, volatile, keep last 10 (:data:`~kp_promp.ros.common.RELIABLE`): a
  lost command would be a lost key position, and ten absorb a burst of them; volatile, because a
  recorder started (or restarted) later must never carry out commands said before it ran.
* A key position needs the finger joints in the joint state: without them the gripper state
  is unknown and ``insert_here`` fails; so does a joint state outside the Panda's joint range
  (the learner would refuse the demonstration's start configuration).
"""

from __future__ import annotations

import fcntl
import json
import re
import time
from pathlib import Path

import numpy as np
from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from kp_promp import quaternion as quat
from kp_promp.context import context_objects, context_problem, context_values
from kp_promp.demonstration import Demonstration, KeyPose, pose_from_document
from kp_promp.documents import atomic_write_json, read_json, remove_temporaries
from kp_promp.ros.common import (EVENT_LOG, LATCHED, RELIABLE, SENSOR, ThrottledLog, arm_state, frame_pose_from_msg,
                                 pose_to_msg, run_node, stamp_seconds)
from kp_promp.ros.description import DESCRIPTION_SPECS, RobotDescription
from kp_promp.ros.parameters import Spec, declare_parameters
from kp_promp.transforms import Pose
from kp_promp.validation import finite_array, plausible_joint_positions

__all__ = ["COMMANDS", "PARAMETERS", "PARAMETER_SPECS", "RecorderNode", "file_prefix_problem", "frames_problem",
           "main", "parse_command"]

_FILE_PREFIX = re.compile(r"[A-Za-z0-9_.-]*")
_FRAME_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def file_prefix_problem(prefix: str) -> str | None:
    """Why ``prefix`` cannot start demonstration file names (None: it can)."""
    if not _FILE_PREFIX.fullmatch(prefix) or prefix in (".", ".."):
        return f"only letters, digits, '_', '-' and '.' (a file name, not a path), got {prefix!r}"
    return None


def frames_problem(frames: list[str]) -> str | None:
    """Why ``frames`` is not a list of task frame names (None: it is)."""
    names = [f for f in frames if f]  # '' is ignored (frames:=[''] is how a command line says "none")
    bad = [f for f in names if not _FRAME_NAME.fullmatch(f)]
    if bad:
        return f"{bad[0]!r} is not a valid frame name ([A-Za-z_][A-Za-z0-9_]*)"
    if len(set(names)) != len(names):
        return f"a frame is named twice in {names}"
    return None


#: The parameters (docs/design.md, kp_recorder); config/kp_recorder.yaml holds the same defaults.
PARAMETER_SPECS: dict[str, Spec] = {
    "demo_dir": Spec("demos", "folder of the demonstration files (created if missing)", read_only=True,
                     check=lambda v: None if v.strip() else "must name a folder"),
    "file_prefix": Spec("demo_", "demonstration files are <prefix>NNN.json", read_only=True,
                        check=file_prefix_problem, constraints="letters, digits, '_', '-', '.'"),
    "frames": Spec(["drill"], "task frames recorded with each demonstration; pose topic <frame>/pose",
                   read_only=True, check=frames_problem, constraints="names [A-Za-z_][A-Za-z0-9_]*"),
    "context": Spec([], "task context recorded with each demonstration (at its first key position): components "
                        "<object>.<field> of the pose on <object>/pose in panda_link0, field x, y or z (m)",
                    read_only=True, check=lambda v: context_problem([c for c in v if c]),
                    constraints="<object>.<field>, field x, y or z; e.g. [plate.x, plate.y]"),
    "joint_state_timeout": Spec(0.5, "s: start_demo and insert_here need a joint state at most this old",
                                low=0.0, low_open=True),
    "frame_timeout": Spec(1.0, "s: insert_here needs task frame poses at most this old", low=0.0, low_open=True),
    "gripper_open_width": Spec(0.075, "m: finger width below which the gripper counts as closed",
                               low=0.0, high=0.08, low_open=True, constraints="the Panda opens 0.08 m"),
    "stop_distance": Spec(0.002, "m: an insert_here at most this far from the previous key position (and turned "
                                 "from it by at most stop_angle) repeats that pose: a stop; 0: only the same pose",
                          low=0.0),
    "stop_angle": Spec(0.02, "rad: see stop_distance", low=0.0),
    **DESCRIPTION_SPECS,
}
#: ``name -> (default, description)``, as test_nodes reads it.
PARAMETERS: dict[str, tuple[object, str]] = {name: (spec.default, spec.description)
                                             for name, spec in PARAMETER_SPECS.items()}
#: The words of ``~/command`` (after :func:`parse_command`) and the service each one is.
COMMANDS = {"start": "start_demo", "start demo": "start_demo", "insert here": "insert_here",
            "insert": "insert_here", "finish": "finish_demo", "finish demo": "finish_demo",
            "discard": "discard_demo", "discard demo": "discard_demo"}
JOURNAL = ".in_progress.json"
LOCK = ".lock"


def parse_command(text: str) -> str | None:
    """The service a spoken or typed command means, or None.

    Case, spacing, ``_`` and ``-`` between the words and a final full stop or exclamation mark
    are forgiven, as a speech front end may send them: ``"Insert  Here"``, ``"insert_here"``,
    ``"insert-here."`` all mean ``insert_here``. The service names themselves are accepted too.
    """
    words = re.sub(r"[\s_-]+", " ", text).strip(" .!").lower()
    return COMMANDS.get(words)


class RecorderNode(Node):
    """See the module docstring."""

    def __init__(self):
        super().__init__("kp_recorder")
        declare_parameters(self, PARAMETER_SPECS)
        self.demo_dir = Path(self.get_parameter("demo_dir").value).expanduser()
        self.prefix = self.get_parameter("file_prefix").value
        self.frames = [f for f in self.get_parameter("frames").value if f]
        self.context_names = tuple(c for c in self.get_parameter("context").value if c)
        objects = dict.fromkeys([*self.frames, *context_objects(self.context_names)])
        self.demo_dir.mkdir(parents=True, exist_ok=True)
        self._lock = _lock_folder(self.demo_dir)
        self._remove_temporaries()
        self.robot = RobotDescription(self)
        self._log = ThrottledLog(self)
        self._joint_state = None  # (ArmState, steady receive time)
        self._frame_poses: dict[str, tuple[Pose, float, float]] = {}  # per object: pose, receive time, stamp
        self._demo: dict | None = None
        self._demo_start = 0.0
        self._key_pub = self.create_publisher(PoseArray, "~/key_positions", LATCHED)
        self._event_pub = self.create_publisher(String, "~/events", EVENT_LOG)
        self._joint_topic = self.create_subscription(JointState, "joint_states", self._on_joint_state,
                                                     RELIABLE).topic_name
        self._pose_topics = {name: self.create_subscription(
            PoseStamped, f"{name}/pose", lambda m, n=name: self._on_frame(n, m), SENSOR).topic_name
            for name in objects}
        self._handlers = {"start_demo": self._start, "insert_here": self._insert, "finish_demo": self._finish,
                          "discard_demo": self._discard}
        for name, handler in self._handlers.items():
            self.create_service(Trigger, f"~/{name}", lambda request, response, h=handler, n=name:
                                self._answer(n, h, response))
        self.create_subscription(String, "~/command", self._on_command, RELIABLE)
        self._restore_journal()
        self._publish_keys()
        self.get_logger().info(f"recording to {self.demo_dir} (next: {self._next_path().name}), frames {self.frames}"
                               f", context {list(self.context_names)}")

    def close(self) -> None:
        """Release the lock on ``demo_dir`` (the OS would when the process ends)."""
        self._lock.close()

    # -- inputs ----------------------------------------------------------------------------

    def _on_joint_state(self, message: JointState) -> None:
        try:
            self._joint_state = (arm_state(message, self.robot.names), time.monotonic())
        except ValueError as error:
            self._log.warn("joint_state", f"ignored a joint state: {error}")

    def _on_frame(self, name: str, message: PoseStamped) -> None:
        try:
            stamp = stamp_seconds(message.header)
            pose = frame_pose_from_msg(message, name, self.robot.names.base_frame)
            self._frame_poses[name] = (pose, time.monotonic(), stamp)
        except ValueError as error:
            self._log.warn(f"frame_{name}", f"ignored a pose of {name}: {error}")

    def _on_command(self, message: String) -> None:
        """A command in words: carried out as its service, or refused on ``~/events``."""
        name = parse_command(message.data)
        if name is not None:
            self._answer(name, self._handlers[name], Trigger.Response())
            return
        shown = message.data if len(message.data) <= 80 else message.data[:77] + "..."
        reason = (f"unknown command {shown!r}: expected start, insert here, finish or discard "
                  "(case, spaces, '_' and '-' do not matter)")
        self._log.warn("command", f"~/command: {reason}")
        self._publish_event("command", False, reason, self._demo, {"command": shown})

    # -- services --------------------------------------------------------------------------

    def _answer(self, name: str, handler, response: Trigger.Response) -> Trigger.Response:
        """Run a handler; any refusal becomes an unsuccessful response, never an exception."""
        before, extra = self._demo, {}
        try:
            result = handler()
            response.message, extra = result if isinstance(result, tuple) else (result, {})
            response.success = True
        except ValueError as error:
            response.success, response.message = False, str(error)
        except Exception as error:  # noqa: BLE001 - a service must answer whatever happens
            self.get_logger().error(f"{name} failed: {error!r}")
            response.success, response.message = False, f"internal error: {error!r}"
        if response.success:  # (rclpy refuses two severities from one line)
            self.get_logger().info(f"{name}: {response.message}")
        else:
            self.get_logger().warning(f"{name}: {response.message}")
        self._publish_event(name, response.success, response.message, self._demo or before, extra)
        return response

    def _publish_event(self, name: str, ok: bool, message: str, demo: dict | None, extra: dict) -> None:
        event = {"event": name, "ok": ok, "message": message, "demo": None if demo is None else demo["number"],
                 "key_positions": 0 if demo is None else len(demo["keys"]),
                 "stamp": self.get_clock().now().nanoseconds * 1e-9, **extra}
        self._event_pub.publish(String(data=json.dumps(event)))

    def _start(self) -> str:
        if self._demo is not None:
            raise ValueError(f"demonstration {self._demo['number']} is in progress: finish or discard it first")
        self._fresh_joint_state()  # refused now rather than at the first insert_here
        self._demo = {"number": self._next_number(), "keys": [], "frames": {}, "start_joint_positions": None,
                      "context": None}
        self._demo_start = self.get_clock().now().nanoseconds * 1e-9
        self._journal()
        self._publish_keys()
        return f"demonstration {self._demo['number']} started"

    def _insert(self) -> str:
        if self._demo is None:
            raise ValueError("no demonstration in progress: call start_demo first")
        robot = self.robot.model
        if robot is None:
            topic = self.resolve_topic_name("robot_description")
            raise ValueError(f"no robot model yet: waiting for a URDF on {topic} (joint_prefix "
                             f"{self.robot.names.prefix} has no bundled model)")
        state = self._fresh_joint_state()
        plausible_joint_positions(state.q, "joint state q", robot.limits)
        frames = self._fresh_poses(self.frames) if self._frames_open() else None
        first = not self._demo["keys"]
        context = self._fresh_context() if first and self.context_names else None
        # the stamps of the messages used make the event reproducible from a bag
        provenance = {"joint_state_stamp": state.stamp}
        if frames is not None:
            provenance["frame_stamps"] = {name: self._frame_poses[name][2] for name in frames}
        if context is not None:
            provenance["context"] = context.tolist()
            provenance["context_stamps"] = {name: self._frame_poses[name][2]
                                            for name in context_objects(self.context_names)}
        if not np.isfinite(state.finger_width):
            fingers = " and ".join(self.robot.names.finger_joints)
            raise ValueError(f"the joint state has no finite {fingers} positions: the gripper state is unknown")
        position, rotation = robot.forward_kinematics(state.q)
        gripper = "closed" if state.finger_width < self.get_parameter("gripper_open_width").value else "open"
        stamp = self.get_clock().now().nanoseconds * 1e-9 - self._demo_start
        pose, stop = self._key_pose(Pose.from_rotation(position, rotation))
        self._demo["keys"].append(KeyPose(pose, gripper, stamp))
        if frames is not None:
            self._demo["frames"] = frames
        if self._demo["start_joint_positions"] is None:
            self._demo["start_joint_positions"] = state.q.copy()
        if context is not None:
            self._demo["context"] = context
        self._journal()
        self._publish_keys()
        p = np.round(pose.position, 4).tolist()
        count = len(self._demo["keys"])
        said = f"key position {count} at {p} m, gripper {gripper}"
        return (f"{said}: a stop (the pose of key position {count - 1} again)" if stop else said), provenance

    def _key_pose(self, pose: Pose) -> tuple[Pose, bool]:
        """The pose to store for a key position at ``pose``, and whether it is a stop: the previous key's
        pose when ``pose`` is within ``stop_distance`` and ``stop_angle`` of it."""
        if not self._demo["keys"]:
            return pose, False
        previous = self._demo["keys"][-1].pose
        distance = float(np.linalg.norm(pose.position - previous.position))
        angle = float(np.linalg.norm(quat.relative_rotvec(previous.orientation, pose.orientation)))
        if distance <= self.get_parameter("stop_distance").value and angle <= self.get_parameter("stop_angle").value:
            return previous, True
        return pose, False

    def _finish(self) -> str:
        if self._demo is None:
            raise ValueError("no demonstration in progress: call start_demo first")
        if len(self._demo["keys"]) < 2:
            raise ValueError(f"a demonstration needs at least two key positions, this one has "
                             f"{len(self._demo['keys'])}")
        missing = [f for f in self.frames if f not in self._demo["frames"]]
        if missing:
            raise ValueError(f"no pose of {missing} was recorded with this demonstration")
        if self.context_names and self._demo["context"] is None:
            raise ValueError(f"no context {list(self.context_names)} was recorded with this demonstration (the first "
                             "key position takes it): discard it and record it again")
        document = self._as_demonstration(self._demo).to_document()
        Demonstration.from_document(document, f"demonstration {self._demo['number']}")  # as the learner loads it
        path = self._write_new(document)
        (self.demo_dir / JOURNAL).unlink(missing_ok=True)
        self._demo = None
        return f"wrote {path} ({len(document['key_positions'])} key positions)"

    def _write_new(self, document: dict) -> Path:
        """Write under the demonstration's number, or the next free one if that is taken."""
        number = self._demo["number"]
        while True:
            try:
                return atomic_write_json(self._path(number), document, exclusive=True)
            except FileExistsError:
                taken, number = self._path(number).name, self._next_number()
                self.get_logger().warning(f"{taken} exists already (written by someone else): writing "
                                          f"{self._path(number).name} instead")
                self._demo["number"] = number

    def _discard(self) -> str:
        if self._demo is None:
            raise ValueError("no demonstration in progress")
        count = len(self._demo["keys"])
        self._demo = None
        (self.demo_dir / JOURNAL).unlink(missing_ok=True)
        self._publish_keys()
        return f"discarded the demonstration in progress ({count} key positions)"

    # -- helpers ---------------------------------------------------------------------------

    def _fresh_joint_state(self):
        if self._joint_state is None:
            raise ValueError(f"no joint state received yet on {self._joint_topic}")
        state, received = self._joint_state
        age = time.monotonic() - received
        if age > self.get_parameter("joint_state_timeout").value:
            raise ValueError(f"the latest joint state is {age:.2f} s old (timeout "
                             f"{self.get_parameter('joint_state_timeout').value} s): is the robot publishing?")
        return state

    def _frames_open(self) -> bool:
        """Frame poses are taken until the gripper first closes (then the object is in hand)."""
        return all(k.gripper == "open" for k in self._demo["keys"])

    def _fresh_context(self) -> np.ndarray:
        """The context (m,) from the objects' poses, each at most ``frame_timeout`` old."""
        return context_values(self.context_names, self._fresh_poses(context_objects(self.context_names)))

    def _fresh_poses(self, names) -> dict[str, Pose]:
        """The poses of the objects ``names``, each at most ``frame_timeout`` old."""
        timeout = self.get_parameter("frame_timeout").value
        frames = {}
        for name in names:
            if name not in self._frame_poses:
                raise ValueError(f"no pose of {name!r} received yet on {self._pose_topics[name]}")
            pose, received, _ = self._frame_poses[name]
            if time.monotonic() - received > timeout:
                raise ValueError(f"the pose of {name!r} is {time.monotonic() - received:.2f} s old (timeout "
                                 f"{timeout} s): is it visible?")
            frames[name] = pose
        return frames

    def _as_demonstration(self, demo: dict) -> Demonstration:
        context = np.zeros(0) if demo["context"] is None else demo["context"]
        return Demonstration(tuple(demo["keys"]), dict(demo["frames"]), context, demo["start_joint_positions"],
                             str(self._path(demo["number"])), self.context_names if demo["context"] is not None else ())

    def _file_names(self) -> str:
        """Regular expression of the demonstration files' names, the number as group 1."""
        return re.escape(self.prefix) + r"(\d+)\.json"

    def _numbers(self) -> list[int]:
        pattern = re.compile(self._file_names())
        return [int(m.group(1)) for p in self.demo_dir.iterdir() if (m := pattern.fullmatch(p.name))]

    def _next_number(self) -> int:
        return max(self._numbers(), default=0) + 1

    def _path(self, number: int) -> Path:
        return self.demo_dir / f"{self.prefix}{number:03d}.json"

    def _next_path(self) -> Path:
        return self._path(self._next_number() if self._demo is None else self._demo["number"])

    def _journal(self) -> None:
        """Journal the demonstration in progress (a partial document plus its number)."""
        # the finished file's own serialisation: a journal of a written demonstration matches it exactly
        partial = self._as_demonstration(self._demo).to_document()
        document = {"number": self._demo["number"], "start": self._demo_start,
                    "key_positions": partial["key_positions"], "frames": partial["frames"],
                    "start_joint_positions": partial.get("start_joint_positions"),
                    "context": partial["context"] if self._demo["context"] is not None else None,
                    "context_names": list(self.context_names)}
        atomic_write_json(self.demo_dir / JOURNAL, document)

    def _remove_temporaries(self) -> None:
        """Remove what writes of a killed run left (this recorder holds the folder's lock)."""
        try:
            removed = remove_temporaries(self.demo_dir, f"{self._file_names()}|{re.escape(JOURNAL)}")
        except OSError as error:  # left where they are: they harm nothing
            self.get_logger().warning(f"could not remove temporary files of an earlier run in {self.demo_dir}: "
                                      f"{error}")
            return
        if removed:
            self.get_logger().warning(f"removed {len(removed)} temporary file(s) of writes a previous run did not "
                                      f"complete: {', '.join(p.name for p in removed)}")

    def _restore_journal(self) -> None:
        path = self.demo_dir / JOURNAL
        if not (path.exists() or path.is_symlink()):
            return
        try:
            document = read_json(path)
            demo, start = self._journal_contents(document)
        except Exception as error:  # noqa: BLE001 - whatever the damage: set it aside, start clean
            broken = self._set_aside(path)
            self.get_logger().error(f"could not restore {path} ({error}); kept it as {broken.name}")
            return
        finished = self._path(demo["number"])
        if self._holds_keys(finished, document["key_positions"]):
            path.unlink()
            self.get_logger().warning(f"removed the journal of {finished.name}, which was written already")
            return
        demo["number"] = max(demo["number"], self._next_number())
        self._demo, self._demo_start = demo, start
        self.get_logger().warning(f"restored an unfinished demonstration ({len(demo['keys'])} key positions) "
                                  "from a previous run: insert more, finish_demo or discard_demo")

    def _journal_contents(self, document: object) -> tuple[dict, float]:
        """The demonstration in progress of a journal, every field checked as a finished file's is."""
        if not isinstance(document, dict):
            raise ValueError("not a JSON object")
        keys = [KeyPose(pose_from_document(k, f"key_positions[{i}]"), k["gripper"],
                        float(finite_array(k["stamp"], f"key_positions[{i}].stamp", shape=())))
                for i, k in enumerate(document["key_positions"])]
        frames = document["frames"]
        unknown = sorted(set(frames) - set(self.frames))
        if unknown:
            raise ValueError(f"frames {unknown} are not among this recorder's frames {self.frames}")
        start = document["start_joint_positions"]
        number = document["number"]
        if not isinstance(number, int) or number < 1:
            raise ValueError(f"number: expected a positive integer, got {number!r}")
        context = document.get("context")
        if context is not None:
            if document.get("context_names") != list(self.context_names):
                raise ValueError(f"its context {document.get('context_names')} is not this recorder's "
                                 f"{list(self.context_names)}")
            context = finite_array(context, "context", shape=(len(self.context_names),))
        demo = {"number": number, "keys": keys,
                "frames": {n: pose_from_document(p, f"frames.{n}") for n, p in frames.items()},
                "start_joint_positions": None if start is None else
                plausible_joint_positions(start, "start_joint_positions"), "context": context}
        return demo, float(finite_array(document["start"], "start", shape=()))

    @staticmethod
    def _holds_keys(path: Path, key_positions: list) -> bool:
        """Whether the demonstration file ``path`` exists with exactly these key positions."""
        try:
            return path.is_file() and read_json(path).get("key_positions") == key_positions
        except (ValueError, AttributeError):
            return False

    @staticmethod
    def _set_aside(path: Path) -> Path:
        """Rename a damaged journal (file or not) to a name no earlier one has."""
        stem = f"{path}.{time.strftime('%Y%m%d-%H%M%S')}"
        broken, k = Path(f"{stem}.broken"), 1
        while broken.exists():
            broken, k = Path(f"{stem}.{k}.broken"), k + 1
        path.rename(broken)
        return broken

    def _publish_keys(self) -> None:
        message = PoseArray()
        message.header.frame_id = self.robot.names.base_frame
        message.header.stamp = self.get_clock().now().to_msg()
        if self._demo is not None:
            message.poses = [pose_to_msg(k.pose) for k in self._demo["keys"]]
        self._key_pub.publish(message)


def _lock_folder(folder: Path):
    """An exclusive lock on ``folder/.lock``, held while the returned file stays open."""
    handle = open(folder / LOCK, "a")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        raise ValueError(f"demo_dir {folder} is in use by another kp_recorder (one recorder per folder)") from None
    return handle


def main(argv: list[str] | None = None) -> int:
    return run_node(RecorderNode, "kp_recorder", argv)
