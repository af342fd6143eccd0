"""Key-position demonstrations as data: the JSON document of DESIGN.md.

A demonstration is a list of key poses (end-effector position, orientation and the
gripper state to be in when the pose is reached), the poses of the task frames (e.g.
the drill) at the time, an optional task context ``s`` and an optional start joint
configuration. Files are validated against ``msg_schemas/demonstration.schema.json``
and then checked for what a schema cannot say (finite numbers, unit quaternions);
every error names the file and the field.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from kp_promp.transforms import Pose

__all__ = ["DEMONSTRATION_FORMAT", "DEMONSTRATION_VERSION", "Demonstration", "KeyPose", "atomic_write_json",
           "check_consistent", "load_demonstrations"]

DEMONSTRATION_FORMAT = "kp_promp/demonstration"
DEMONSTRATION_VERSION = 1
GRIPPER_STATES = ("open", "closed")


@lru_cache(maxsize=None)
def _validator(name: str):
    import jsonschema
    from msg_schemas import load_schema
    schema = load_schema(name)
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def validate_document(document: object, schema: str, source: str) -> None:
    """Raise ``ValueError`` naming ``source`` and the JSON path of the first error."""
    errors = sorted(_validator(schema).iter_errors(document), key=lambda e: list(e.absolute_path))
    if errors:
        first = errors[0]
        more = f" (and {len(errors) - 1} more errors)" if len(errors) > 1 else ""
        raise ValueError(f"{source}: {first.json_path}: {first.message}{more}")
    bad = _first_non_finite(document)
    if bad is not None:
        raise ValueError(f"{source}: {bad}: not a finite number")


def _first_non_finite(node: object, path: str = "$") -> str | None:
    """JSON path of the first NaN or infinity (Python's json accepts them)."""
    if isinstance(node, float) and not math.isfinite(node):
        return path
    if isinstance(node, dict):
        items = ((f"{path}.{k}", v) for k, v in node.items())
    elif isinstance(node, list):
        items = ((f"{path}[{i}]", v) for i, v in enumerate(node))
    else:
        return None
    return next((bad for p, v in items if (bad := _first_non_finite(v, p)) is not None), None)


def atomic_write_json(path: str | os.PathLike, document: dict) -> Path:
    """Write JSON to ``path`` atomically: a temporary file in the same folder, fsync, rename.

    A crash leaves either the old file or the new one, never half a file.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as stream:
            json.dump(document, stream, indent=1, allow_nan=False)
            stream.write("\n")
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, target)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    directory = os.open(target.parent, os.O_RDONLY)
    try:
        os.fsync(directory)  # make the rename itself durable
    finally:
        os.close(directory)
    return target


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
    frame_id: str = "panda_link0"
    source: str = "<memory>"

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
            "format": DEMONSTRATION_FORMAT, "version": DEMONSTRATION_VERSION, "frame_id": self.frame_id,
            "key_positions": [{**k.pose.to_dict(), "gripper": k.gripper, "stamp": float(k.stamp)}
                              for k in self.key_poses],
            "frames": {name: pose.to_dict() for name, pose in self.frames.items()},
            "context": np.asarray(self.context, dtype=float).tolist(),
        }
        if self.start_joint_positions is not None:
            document["start_joint_positions"] = np.asarray(self.start_joint_positions, dtype=float).tolist()
        return document

    @classmethod
    def from_document(cls, document: object, source: str = "<document>") -> Demonstration:
        """Validate a parsed JSON document (schema, finite numbers, unit quaternions)."""
        validate_document(document, "demonstration", source)
        try:
            keys = tuple(KeyPose(Pose.from_dict(k, f"key_positions[{i}]"), k["gripper"], float(k.get("stamp", 0.0)))
                         for i, k in enumerate(document["key_positions"]))
            frames = {name: Pose.from_dict(p, f"frames.{name}") for name, p in document["frames"].items()}
        except ValueError as error:
            raise ValueError(f"{source}: {error}") from None
        start = document.get("start_joint_positions")
        return cls(keys, frames, np.asarray(document.get("context", []), dtype=float),
                   None if start is None else np.asarray(start, dtype=float), document["frame_id"], source)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Demonstration:
        """Read and validate one demonstration file."""
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as error:
            raise ValueError(f"{path}: cannot read ({error.strerror})") from None
        try:
            document = json.loads(text)
        except json.JSONDecodeError as error:
            raise ValueError(f"{path}: not valid JSON ({error.msg} at line {error.lineno}, column {error.colno})") \
                from None
        return cls.from_document(document, str(path))

    def save(self, path: str | os.PathLike) -> Path:
        """Write atomically (see :func:`atomic_write_json`)."""
        return atomic_write_json(path, self.to_document())


def check_consistent(demonstrations: Sequence[Demonstration]) -> None:
    """Refuse a set that cannot be learned together, naming the offending file.

    Every demonstration must have the same number of key positions, the same frame_id,
    the same context length and the same gripper sequence.
    """
    if not demonstrations:
        raise ValueError("demonstrations: the list is empty (need at least one demonstration)")
    first = demonstrations[0]
    for demo in demonstrations[1:]:
        if len(demo.key_poses) != len(first.key_poses):
            raise ValueError(f"{demo.source}: {len(demo.key_poses)} key positions, but {first.source} has "
                             f"{len(first.key_poses)} (all demonstrations need the same number)")
        if demo.frame_id != first.frame_id:
            raise ValueError(f"{demo.source}: frame_id {demo.frame_id!r} differs from {first.frame_id!r}")
        if demo.context.shape != first.context.shape:
            raise ValueError(f"{demo.source}: context has {demo.context.size} values, {first.source} has "
                             f"{first.context.size}")
        if demo.gripper != first.gripper:
            raise ValueError(f"{demo.source}: gripper sequence {list(demo.gripper)} differs from "
                             f"{first.source} {list(first.gripper)}")


def load_demonstrations(paths: Sequence[str | os.PathLike]) -> list[Demonstration]:
    """Load and validate files, sorted as given, and check that they belong together."""
    demonstrations = [Demonstration.load(p) for p in paths]
    check_consistent(demonstrations)
    return demonstrations
