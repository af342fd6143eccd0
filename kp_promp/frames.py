"""Skills learned in several coordinate frames (paper section III-C, eq. 5, 6).

A weight vector is a stack of 3-D blocks: ``n_translated`` position-like blocks (KP's key
positions, FT's RBF weights) and, after them, velocity-like ones (KP's two boundary
velocities). Expressed in a frame M with pose ``(R, t)`` in the base frame, it maps to the
base frame as

    w_base = Rbar w_M + tbar,   Rbar = I kron R,   tbar = (t, ..., t, 0, ..., 0)

(position blocks are rotated and translated, velocity blocks only rotated), and back as
``w_M = Rbar^T (w_base - tbar)``. The basis is the same in every frame because the
timing is. :class:`FramedMixture` is the run-time side that KP's model and the FT
baseline share: condition each frame's Gaussian on the context (eq. 5), map it into the
base frame and fuse the frames by a product of Gaussians (eq. 6), and the same for the
orientations at the knots (section IV-B).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kp_promp import quaternion as quat
from kp_promp.distribution import Gaussian, Information, Mixture
from kp_promp.orientation import OrientationGaussian, fuse_orientations
from kp_promp.transforms import Pose
from kp_promp.validation import finite_array

__all__ = ["BASE", "FrameComponent", "FramedMixture", "choose_frames", "frame_affine", "information_to_base",
           "to_frame"]

#: Name of the robot's base frame, in which every pose is given.
BASE = "base"


def _offset(pose: Pose, n_blocks: int, n_translated: int) -> NDArray:
    return np.concatenate([np.tile(pose.position, n_translated), np.zeros(3 * (n_blocks - n_translated))])


def frame_affine(pose: Pose, n_blocks: int, n_translated: int) -> tuple[NDArray, NDArray]:
    """``(Rbar, tbar)`` of eq. 6 for ``n_blocks`` 3-D blocks, the first ``n_translated`` positions.

    Returns shapes (3 n, 3 n) and (3 n,). (KP: ``n_blocks = N + 2``, ``n_translated = N``.)
    """
    return np.kron(np.eye(n_blocks), pose.rotation), _offset(pose, n_blocks, n_translated)


def to_frame(weights: NDArray, pose: Pose, n_blocks: int, n_translated: int) -> NDArray:
    """Weights (..., 3 n) from the base frame into the frame with ``pose``."""
    rotation, offset = frame_affine(pose, n_blocks, n_translated)
    return (np.asarray(weights) - offset) @ rotation


def information_to_base(local: Information, pose: Pose, n_blocks: int, n_translated: int) -> Information:
    """A frame's weight Gaussian, in canonical form, expressed in the base frame (eq. 6).

    With ``w_base = Rbar w_M + tbar`` and ``Rbar`` orthogonal: ``Lambda' = Rbar Lambda
    Rbar^T`` and ``eta' = Rbar eta + Lambda' tbar``. ``Rbar = I kron R`` is applied block
    by block instead of as a dense matrix (this runs whenever the object moves).
    """
    r = pose.rotation
    precision = np.einsum("ab,ibjc,dc->iajd", r, local.precision.reshape(n_blocks, 3, n_blocks, 3), r,
                          optimize=False).reshape(local.precision.shape)
    vector = (local.vector.reshape(n_blocks, 3) @ r.T).ravel() + precision @ _offset(pose, n_blocks, n_translated)
    return Information(precision, vector)


@dataclass(frozen=True)
class FrameComponent:
    """One mixture component in one frame: Gaussian over ``(w_M, s)`` and the knots' orientations."""

    weights: Gaussian
    orientations: tuple[OrientationGaussian, ...]


def choose_frames(demonstrations: Sequence, frames: Sequence[str] | None) -> tuple[str, ...]:
    """``(BASE, *frames)``; by default every frame all the demonstrations carry.

    ``demonstrations`` have ``frames`` (name -> Pose) and ``source``; one without a chosen
    frame is refused, naming it.
    """
    if frames is None:
        frames = sorted(set.intersection(*(set(d.frames) for d in demonstrations)) - {BASE})
    chosen = tuple(dict.fromkeys([BASE, *frames]))
    for demo in demonstrations:
        missing = [f for f in chosen if f != BASE and f not in demo.frames]
        if missing:
            raise ValueError(f"{demo.source}: frame(s) {missing} missing (it has {sorted(demo.frames)})")
    return chosen


class FramedMixture:
    """Run-time fusion over frames (eq. 5, 6) of a mixture of weight Gaussians.

    A subclass provides ``frames`` (``BASE`` first), ``components[frame][c]``
    (:class:`FrameComponent`), ``mixture_weights`` (C,), ``context_dim`` and
    :attr:`weight_blocks`; each component's Gaussian is over the weights followed by the
    context.
    """

    frames: tuple[str, ...]
    components: Mapping[str, tuple[FrameComponent, ...]]
    mixture_weights: NDArray
    context_dim: int

    @property
    def weight_blocks(self) -> tuple[int, int]:
        """``(n_blocks, n_translated)``: 3-D blocks of the weights, of which positions."""
        raise NotImplementedError

    @property
    def n_components(self) -> int:
        return self.mixture_weights.size

    @property
    def _context_index(self) -> NDArray:
        n_weights = 3 * self.weight_blocks[0]
        return np.arange(n_weights, n_weights + self.context_dim)

    def frame_poses(self, poses: Mapping[str, Pose]) -> dict[str, Pose]:
        """The pose of every model frame (base is the identity); refuses missing ones."""
        missing = [f for f in self.frames if f != BASE and f not in poses]
        if missing:
            raise ValueError(f"frame poses: the model needs the pose of {missing} "
                             f"(it was learned in {list(self.frames)})")
        return {f: Pose.identity() if f == BASE else poses[f] for f in self.frames}

    def _check_context(self, context: ArrayLike | None) -> NDArray:
        if self.context_dim == 0:
            if context is not None and np.size(context) != 0:
                raise ValueError("context: the model was learned without context")
            return np.zeros(0)
        if context is None:
            raise ValueError(f"context: the model needs a context of {self.context_dim} values")
        return finite_array(context, "context", shape=(self.context_dim,))

    def component_weights(self, context: ArrayLike | None = None) -> NDArray:
        """Mixture weights given the context (GMR responsibilities), (C,)."""
        s = self._check_context(context)
        if self.context_dim == 0:
            return self.mixture_weights
        mixture = Mixture(self.mixture_weights, tuple(c.weights for c in self.components[self.frames[0]]))
        return mixture.condition(self._context_index, s).weights

    def _component(self, context: ArrayLike | None, component: int | None) -> int:
        if component is None:
            return int(np.argmax(self.component_weights(context)))
        if not 0 <= component < self.n_components:
            raise ValueError(f"component: must be in 0..{self.n_components - 1}, got {component!r}")
        return component

    def _local(self, frame: str, component: int, context: ArrayLike | None) -> Gaussian:
        """Frame ``frame``'s ``w_M | s``."""
        local = self.components[frame][component].weights
        return local.condition(self._context_index, self._check_context(context)) if self.context_dim else local

    def _local_information(self, frame: str, component: int, context: ArrayLike | None) -> Information:
        """:meth:`_local` in canonical form, cached (the context rarely changes during a run)."""
        key = (frame, component, self._check_context(context).tobytes())
        cache = self.__dict__.setdefault("_information_cache", {})
        if key not in cache:
            if len(cache) > 64:
                cache.clear()
            cache[key] = Information.of(self._local(frame, component, context))
        return cache[key]

    def weight_distribution(self, poses: Mapping[str, Pose], context: ArrayLike | None = None,
                            component: int | None = None) -> Gaussian:
        """``w | s`` in the base frame, fused over the frames (eq. 5, 6).

        ``component`` selects a mixture component; by default the most probable one
        given the context (a mixture of modes, e.g. two boxes, must not be averaged).
        """
        c = self._component(context, component)
        poses = self.frame_poses(poses)
        if len(poses) == 1:  # nothing to fuse (and no inverse needed: the covariance may be singular)
            name, pose = next(iter(poses.items()))
            return self._local(name, c, context).affine(*frame_affine(pose, *self.weight_blocks))
        fused = [self._local_information(name, c, context) if name == BASE else  # the identity: as learned
                 information_to_base(self._local_information(name, c, context), pose, *self.weight_blocks)
                 for name, pose in poses.items()]
        return sum(fused[1:], fused[0]).gaussian()

    def _local_orientations(self, frame: str, component: int) -> tuple[NDArray, NDArray]:
        """Orientation means (K, 4) and covariances (K, 3, 3) at the knots of a frame."""
        cache = self.__dict__.setdefault("_orientation_cache", {})
        if (frame, component) not in cache:
            local = self.components[frame][component].orientations
            cache[frame, component] = (np.array([o.mean for o in local]), np.array([o.covariance for o in local]))
        return cache[frame, component]

    def key_orientations(self, poses: Mapping[str, Pose], context: ArrayLike | None = None,
                         component: int | None = None,
                         initial: Sequence[OrientationGaussian] = ()) -> tuple[OrientationGaussian, ...]:
        """Per knot the orientation Gaussian in the base frame, fused over the frames (IV-B).

        ``initial`` (a previous result) warm-starts the fusion on SO(3).
        """
        c = self._component(context, component)
        means, covariances = [], []
        for name, pose in self.frame_poses(poses).items():
            local_means, local_covariances = self._local_orientations(name, c)
            if name != BASE:  # the base frame's are already in base axes
                r = pose.rotation
                local_means = quat.multiply(pose.orientation, local_means)
                local_covariances = r @ local_covariances @ r.T
            means.append(local_means)
            covariances.append(local_covariances)
        fused = fuse_orientations(np.stack(means, axis=1), np.stack(covariances, axis=1),
                                  initial=np.array([o.mean for o in initial]) if initial else None)
        return tuple(OrientationGaussian(m, s) for m, s in zip(*fused))
