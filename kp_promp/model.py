"""The learned skill: timing, weight distributions in several frames, key orientations.

``learn`` runs the learning phase of the paper (section III) on key-position
demonstrations:

1. the common time-optimal timing of all demonstrations (eq. 3, :mod:`kp_promp.timing`)
   and with it the basis ``Phi(t)`` (eq. 2);
2. per demonstration and frame the weights ``w_M`` (key positions expressed in frame M,
   zero boundary velocities) joined with the context ``s`` (whose components the
   demonstrations name, e.g. ``plate.x``: the model keeps the names, ``context_names``);
3. a Gaussian mixture over ``(w_M, s)`` per frame (eq. 4) with responsibilities shared by
   all frames, so that component c means the same mode of the task in every frame;
4. per frame, component and key position the key orientation (section IV-B).

Steps 2-4 are :func:`kp_promp.frames.fit_frame_components`, shared with the FT baseline.

At run time the component is the one whose demonstrations explain the robot's start
position and the context (section III-B, :meth:`KPModel.component_weights`); with
:meth:`KPModel.weight_distribution` each frame's distribution is conditioned on the
context (eq. 5), mapped into the base frame with the frames' current
poses and fused by a product of Gaussians (eq. 6). The model is a self-contained JSON
document (``msg_schemas/model.schema.json``): the basis is rebuilt from the durations.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from functools import cached_property
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kp_promp.basis import OptimalBasis
from kp_promp.context import parse_context_names
from kp_promp.demonstration import Demonstration, check_consistent
from kp_promp.distribution import Gaussian, Regularization
from kp_promp.documents import atomic_write_json, parse_json, read_json, validate_document
from kp_promp.frames import BASE, FrameComponent, FramedMixture, choose_frames, fit_frame_components
from kp_promp.orientation import OrientationGaussian
from kp_promp.robot import BASE_FRAME
from kp_promp.timing import DEFAULT_DWELL, Timing, common_timing
from kp_promp.transforms import Pose
from kp_promp.validation import finite_array, positive_limits

__all__ = ["MODEL_FORMAT", "MODEL_VERSION", "KPModel", "Regularization", "learn"]

MODEL_FORMAT = "kp_promp/model"
MODEL_VERSION = 1
N_DOF = 3


@dataclass(frozen=True)
class KPModel(FramedMixture):
    """A learned key-position skill (see the module docstring) on the optimal basis.

    The attributes of :class:`~kp_promp.frames.FramedMixture`, whose ``timing`` is the
    common timing (durations ``h`` (N-1,), rest knots, stops), and:

    Attributes
    ----------
    v_max, a_max : ndarray (3,)
        Limits the timing was computed for.
    """

    v_max: NDArray
    a_max: NDArray

    @cached_property
    def basis(self) -> OptimalBasis:
        """The common optimal basis ``Phi(t)`` (3-D)."""
        return OptimalBasis(self.timing.durations, N_DOF, self.timing.rest_knots)

    @property
    def weight_blocks(self) -> tuple[int, int]:
        """N + 2 blocks: the N key positions (translated by a frame change), two velocities."""
        return self.n_key_positions + 2, self.n_key_positions

    @property
    def start_index(self) -> NDArray:
        """The first key position ``y_1``: where each demonstration started (section III-B)."""
        return np.arange(N_DOF)

    # -- run time (the fusion over frames is FramedMixture's) -------------------------------

    def trajectory_distribution(self, t: ArrayLike, poses: Mapping[str, Pose], context: ArrayLike | None = None,
                                derivative: int = 0, component: int | None = None) -> tuple[NDArray, NDArray]:
        """Mean (T, 3) and covariance (T, 3, 3) of ``y(t)`` (or a derivative), eq. 5."""
        weights = self.weight_distribution(poses, context, component)
        phi = self.basis.expand(self.basis.rows(np.atleast_1d(t), derivative))  # (T, 3, (N+2) 3)
        return phi @ weights.mean, phi @ weights.covariance @ np.swapaxes(phi, 1, 2)

    def predict(self, poses: Mapping[str, Pose], context: ArrayLike | None = None) -> dict:
        """Key poses for given frame poses (and context), in the base frame, as JSON data."""
        weights = self.weight_distribution(poses, context)
        orientations = self.key_orientations(poses, context)
        keys = []
        for n, orientation in enumerate(orientations):
            block = slice(N_DOF * n, N_DOF * (n + 1))
            keys.append({"position": weights.mean[block].tolist(), "orientation": orientation.mean.tolist(),
                         "position_covariance": weights.covariance[block, block].tolist(),
                         "gripper": self.gripper[n]})
        return {"durations": self.timing.durations.tolist(), "component_weights": self.component_weights(
            context).tolist(), "key_positions": keys}

    # -- documents ---------------------------------------------------------------------------

    def to_document(self) -> dict:
        return {
            "format": MODEL_FORMAT, "version": MODEL_VERSION, "frame_id": BASE_FRAME,
            "n_key_positions": self.n_key_positions, "n_dof": N_DOF, "context_dim": self.context_dim,
            "context_names": list(self.context_names),
            "limits": {"v_max": self.v_max.tolist(), "a_max": self.a_max.tolist()},
            "timing": {"durations": self.timing.durations.tolist(), "rest_knots": list(self.timing.rest_knots),
                       "stops": list(self.timing.stops)},
            "gripper": list(self.gripper), "frames": list(self.frames),
            "regularization": asdict(self.regularization),
            "components": [
                {"weight": float(self.mixture_weights[c]),
                 "frames": {name: {"mean": self.components[name][c].weights.mean.tolist(),
                                   "covariance": self.components[name][c].weights.covariance.tolist(),
                                   "orientations": [{"mean": o.mean.tolist(), "covariance": o.covariance.tolist()}
                                                    for o in self.components[name][c].orientations]}
                            for name in self.frames}}
                for c in range(self.n_components)],
            "demonstrations": list(self.sources),
        }

    @classmethod
    def from_document(cls, document: object, source: str = "<model>") -> KPModel:
        """Validate (schema, version, dimensions, positive definiteness) and build."""
        if isinstance(document, dict) and document.get("format") == MODEL_FORMAT \
                and document.get("version") != MODEL_VERSION:
            raise ValueError(f"{source}: unsupported model version {document.get('version')!r} "
                             f"(this kp_promp reads version {MODEL_VERSION})")
        validate_document(document, "model", source)
        try:
            return cls._build(document)
        except (ValueError, np.linalg.LinAlgError) as error:
            raise ValueError(f"{source}: {error}") from None

    @classmethod
    def _build(cls, doc: dict) -> KPModel:
        n_key, context_dim = doc["n_key_positions"], doc["context_dim"]
        durations = finite_array(doc["timing"]["durations"], "timing.durations", shape=(n_key - 1,))
        if np.any(durations <= 0):
            raise ValueError("timing.durations: every duration must be positive")
        dim = (n_key + 2) * N_DOF + context_dim
        frames = tuple(doc["frames"])
        if BASE not in frames or len(set(frames)) != len(frames):
            raise ValueError(f"frames: must list {BASE!r} once and each frame once, got {list(frames)}")
        if len(doc["gripper"]) != n_key:
            raise ValueError(f"gripper: expected {n_key} states, got {len(doc['gripper'])}")
        components: dict[str, list[FrameComponent]] = {f: [] for f in frames}
        for c, component in enumerate(doc["components"]):
            if set(component["frames"]) != set(frames):
                raise ValueError(f"components[{c}].frames: expected {sorted(frames)}, "
                                 f"got {sorted(component['frames'])}")
            for name in frames:
                where = f"components[{c}].frames.{name}"
                entry = component["frames"][name]
                mean = finite_array(entry["mean"], f"{where}.mean", shape=(dim,))
                covariance = _positive_definite(entry["covariance"], f"{where}.covariance", dim)
                if len(entry["orientations"]) != n_key:
                    raise ValueError(f"{where}.orientations: expected {n_key}, got {len(entry['orientations'])}")
                orientations = tuple(
                    OrientationGaussian(Pose.create(np.zeros(3), o["mean"], f"{where}.orientations[{k}]").orientation,
                                        _positive_definite(o["covariance"], f"{where}.orientations[{k}].covariance", 3))
                    for k, o in enumerate(entry["orientations"]))
                components[name].append(FrameComponent(Gaussian(mean, covariance), orientations))
        weights = finite_array([c["weight"] for c in doc["components"]], "components.weight")
        if np.any(weights < 0) or abs(weights.sum() - 1.0) > 1e-9:
            raise ValueError(f"components: weights must be non-negative and sum to 1, got {weights.tolist()}")
        rest = tuple(doc["timing"]["rest_knots"])
        if any(not 0 < k < n_key - 1 for k in rest) or not set(doc["timing"]["stops"]) <= set(range(n_key - 1)):
            raise ValueError("timing: rest_knots must be interior key positions and stops segments")
        return cls(Timing(durations, rest, tuple(doc["timing"]["stops"])), frames, tuple(doc["gripper"]), weights,
                   {f: tuple(v) for f, v in components.items()},
                   positive_limits(doc["limits"]["v_max"], "limits.v_max", N_DOF),
                   positive_limits(doc["limits"]["a_max"], "limits.a_max", N_DOF),
                   context_dim=context_dim, context_names=_context_names(doc.get("context_names", []), context_dim),
                   regularization=Regularization(**doc["regularization"]),
                   sources=tuple(doc.get("demonstrations", ())))

    def to_json(self) -> str:
        return json.dumps(self.to_document(), allow_nan=False)

    @classmethod
    def from_json(cls, text: str, source: str = "<model>") -> KPModel:
        return cls.from_document(parse_json(text, source), source)

    def save(self, path: str | os.PathLike) -> Path:
        return atomic_write_json(path, self.to_document())

    @classmethod
    def load(cls, path: str | os.PathLike) -> KPModel:
        return cls.from_document(read_json(path), str(path))


def _context_names(names: list[str], context_dim: int) -> tuple[str, ...]:
    if names and len(names) != context_dim:
        raise ValueError(f"context_names: {len(names)} names for context_dim {context_dim}")
    parse_context_names(names)
    return tuple(names)


def _positive_definite(value: object, name: str, dim: int) -> NDArray:
    matrix = finite_array(value, name, shape=(dim, dim))
    if not np.allclose(matrix, matrix.T, rtol=1e-12, atol=1e-15):
        raise ValueError(f"{name}: not symmetric")
    try:
        np.linalg.cholesky(matrix)
    except np.linalg.LinAlgError:
        raise ValueError(f"{name}: not positive definite") from None
    return matrix


def learn(demonstrations: Sequence[Demonstration], v_max: ArrayLike, a_max: ArrayLike, *,
          frames: Sequence[str] | None = None, components: int = 1,
          regularization: Regularization = Regularization(), timing_method: str = "stretch",
          rest_at_gripper_actions: bool = True, dwell: float = DEFAULT_DWELL, seed: int = 0) -> KPModel:
    """Learn a :class:`KPModel` from key-position demonstrations (section III).

    Parameters
    ----------
    demonstrations : sequence of Demonstration
        At least one; all with the same number of key positions and gripper sequence.
    v_max, a_max : float or array_like (3,)
        End-effector velocity and acceleration limits for the timing.
    frames : sequence of str, optional
        Task frames to learn in besides the base; by default every frame that all the
        demonstrations carry.
    components : int
        Number of mixture components (eq. 4).
    regularization : Regularization
        Covariance prior (see :mod:`kp_promp.distribution`).
    rest_at_gripper_actions : bool
        Make the arm rest (zero velocity) at every interior key position where the
        gripper changes state, so that it grasps and releases standing still instead of
        passing through (an extension of the paper; see :mod:`kp_promp.basis`).
    """
    check_consistent(demonstrations)
    if isinstance(components, bool) or int(components) != components or components < 1:
        raise ValueError(f"components: must be a positive integer, got {components!r}")
    chosen = choose_frames(demonstrations, frames)
    key_positions = [d.key_positions for d in demonstrations]
    n_key = len(demonstrations[0].key_poses)
    gripper = demonstrations[0].gripper
    actions = [k for k in range(1, n_key - 1) if gripper[k] != gripper[k - 1]] if rest_at_gripper_actions else []
    timing = common_timing(key_positions, v_max, a_max, method=timing_method, rest_knots=actions, dwell=dwell)
    context = np.array([d.context for d in demonstrations])  # (K, m)
    weights = np.array([np.concatenate([y.ravel(), np.zeros(2 * N_DOF)]) for y in key_positions])
    orientations = np.array([[k.pose.orientation for k in d.key_poses] for d in demonstrations])  # (K, N, 4)
    mixture_weights, model_components = fit_frame_components(weights, orientations, demonstrations, chosen,
                                                             (n_key + 2, n_key), components, regularization,
                                                             context, seed)
    return KPModel(timing, chosen, gripper, mixture_weights, model_components,
                   positive_limits(v_max, "v_max", N_DOF), positive_limits(a_max, "a_max", N_DOF),
                   context_dim=context.shape[1], context_names=demonstrations[0].context_names,
                   regularization=regularization,
                   sources=tuple(d.source for d in demonstrations))
