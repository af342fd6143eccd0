"""Key-position demonstrations as data: the JSON document of docs/design.md, "Demonstration document".

A demonstration is a list of key poses (end-effector position, orientation and the
gripper state to be in when the pose is reached), the poses of the task frames (e.g.
the drill) at the time, an optional task context ``s`` with the names of its components
(:mod:`kp_promp.context`, e.g. ``plate.x``) and an optional start joint configuration.
Files are validated against ``msg_schemas/demonstration.schema.json`` and then checked
for what a schema cannot say (finite numbers, unit quaternions, every position within
:data:`~kp_promp.validation.MAX_POSITION_DISTANCE` of the base, the start configuration
within the Panda's joint range); every error names the file and the field.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from kp_promp.context import parse_context_names
from kp_promp.documents import atomic_write_json, read_json, validate_document
from kp_promp.robot import BASE_FRAME
from kp_promp.transforms import Pose
from kp_promp.validation import plausible_joint_positions, plausible_position

__all__ = ["DEMONSTRATION_FORMAT", "DEMONSTRATION_VERSION", "Demonstration", "KeyPose", "check_consistent",
           "example_paths", "load_demonstrations", "pose_from_document"]

DEMONSTRATION_FORMAT = "kp_promp/demonstration"
DEMONSTRATION_VERSION = 1
GRIPPER_STATES = ("open", "closed")


@dataclass(frozen=True)
class KeyPose:
    """One key position: end-effector pose, gripper state to be in, time it was inserted."""

    pose: Pose
    gripper: str = "open"
    stamp: float = 0.0

    def __post_init__(self):
        if self.gripper not in GRIPPER_STATES:
            raise ValueError(f"gripper: must be 'open' or 'closed', got {self.gripper!r}")


@dataclass(frozen=True)
class Demonstration:
    """A key-position demonstration (see the module docstring)."""

    key_poses: tuple[KeyPose, ...]
    frames: dict[str, Pose] = field(default_factory=dict)
    context: NDArray = field(default_factory=lambda: np.zeros(0))
    start_joint_positions: NDArray | None = None
    source: str = "<memory>"
    context_names: tuple[str, ...] = ()

    def __post_init__(self):
        if self.context_names and len(self.context_names) != np.size(self.context):
            raise ValueError(f"context_names: {len(self.context_names)} names for {np.size(self.context)} "
                             "context values")

    @property
    def key_positions(self) -> NDArray:
        """Key positions, shape (N, 3)."""
        return np.array([k.pose.position for k in self.key_poses])

    @property
    def key_orientations(self) -> NDArray:
        """Key orientations as quaternions x, y, z, w, shape (N, 4)."""
        return np.array([k.pose.orientation for k in self.key_poses])

    @property
    def gripper(self) -> tuple[str, ...]:
        return tuple(k.gripper for k in self.key_poses)

    def to_document(self) -> dict:
        document = {
            "format": DEMONSTRATION_FORMAT, "version": DEMONSTRATION_VERSION, "frame_id": BASE_FRAME,
            "key_positions": [{**k.pose.to_dict(), "gripper": k.gripper, "stamp": float(k.stamp)}
                              for k in self.key_poses],
            "frames": {name: pose.to_dict() for name, pose in self.frames.items()},
            "context": np.asarray(self.context, dtype=float).tolist(),
        }
        if self.context_names:
            document["context_names"] = list(self.context_names)
        if self.start_joint_positions is not None:
            document["start_joint_positions"] = np.asarray(self.start_joint_positions, dtype=float).tolist()
        return document

    @classmethod
    def from_document(cls, document: object, source: str = "<document>") -> Demonstration:
        """Validate a parsed JSON document (schema, finite numbers, unit quaternions, plausible
        positions and joint values)."""
        validate_document(document, "demonstration", source)
        try:
            keys = tuple(KeyPose(pose_from_document(k, f"key_positions[{i}]"), k["gripper"], float(k["stamp"]))
                         for i, k in enumerate(document["key_positions"]))
            frames = {name: pose_from_document(p, f"frames.{name}") for name, p in document["frames"].items()}
            start = document.get("start_joint_positions")
            if start is not None:
                start = plausible_joint_positions(start, "start_joint_positions")
            names = tuple(document.get("context_names", ()))
            parse_context_names(names)
            return cls(keys, frames, np.asarray(document.get("context", []), dtype=float), start, source, names)
        except ValueError as error:
            raise ValueError(f"{source}: {error}") from None

    @classmethod
    def load(cls, path: str | os.PathLike) -> Demonstration:
        """Read and validate one demonstration file."""
        return cls.from_document(read_json(path), str(path))

    def save(self, path: str | os.PathLike) -> Path:
        """Write atomically (see :func:`atomic_write_json`)."""
        return atomic_write_json(path, self.to_document())


def pose_from_document(document: dict, name: str) -> Pose:
    """The pose of a key position or frame of a document: finite, a unit quaternion and at most
    :data:`~kp_promp.validation.MAX_POSITION_DISTANCE` from the base."""
    pose = Pose.from_dict(document, name)
    plausible_position(pose.position, f"{name}.position")
    return pose


def check_consistent(demonstrations: Sequence[Demonstration]) -> None:
    """Refuse a set that cannot be learned together, naming the offending file.

    Every demonstration must have the same number of key positions, the same context
    length and names (:mod:`kp_promp.context`) and the same gripper sequence.
    """
    if not demonstrations:
        raise ValueError("demonstrations: the list is empty (need at least one demonstration)")
    first = demonstrations[0]
    for demo in demonstrations[1:]:
        if len(demo.key_poses) != len(first.key_poses):
            raise ValueError(f"{demo.source}: {len(demo.key_poses)} key positions, but {first.source} has "
                             f"{len(first.key_poses)} (all demonstrations need the same number)")
        if demo.context.shape != first.context.shape:
            raise ValueError(f"{demo.source}: context has {demo.context.size} values, {first.source} has "
                             f"{first.context.size}")
        if demo.context_names != first.context_names:
            raise ValueError(f"{demo.source}: context components {list(demo.context_names)} differ from "
                             f"{first.source} {list(first.context_names)}")
        if demo.gripper != first.gripper:
            raise ValueError(f"{demo.source}: gripper sequence {list(demo.gripper)} differs from "
                             f"{first.source} {list(first.gripper)}")


def example_paths() -> list[Path]:
    """The bundled examples: 8 pick-and-place demonstrations taught in the simulation.

    The drill at the 8 demonstration poses of the paper's Fig. 4, the boxes alternating
    (learn them with two mixture components); ``tools/make_examples.py`` made them.
    """
    from importlib import resources
    folder = resources.files("kp_promp").joinpath("data", "examples")
    return sorted(Path(str(p)) for p in folder.iterdir() if p.name.endswith(".json"))


def load_demonstrations(paths: Sequence[str | os.PathLike]) -> list[Demonstration]:
    """Load and validate files, sorted as given, and check that they belong together."""
    demonstrations = [Demonstration.load(p) for p in paths]
    check_consistent(demonstrations)
    return demonstrations
