"""Skills learned in several coordinate frames (paper section III-C, eq. 5, 6).

A weight vector is a stack of 3-D blocks: ``n_translated`` position-like blocks (KP's key
positions, FT's RBF weights) and, after them, velocity-like ones (KP's two boundary
velocities). Expressed in a frame M with pose ``(R, t)`` in the base frame, it maps to the
base frame as

    w_base = Rbar w_M + tbar,   Rbar = I kron R,   tbar = (t, ..., t, 0, ..., 0)

(position blocks are rotated and translated, velocity blocks only rotated), and back as
``w_M = Rbar^T (w_base - tbar)``. The basis is the same in every frame because the
timing is. What KP's model and the FT baseline share:

* learning (:func:`fit_frame_components`): the weights and orientations of the
  demonstrations expressed in every frame, one set of responsibilities for all frames
  (:func:`clustering_features`), per frame a Gaussian mixture (eq. 4) and per component
  and knot an orientation Gaussian (section IV-B);
* the learned skill and its run time (:class:`FramedMixture`): condition each frame's
  Gaussian on the context (eq. 5), map it into the base frame and fuse the frames by a
  product of Gaussians (eq. 6), and the same for the orientations at the knots;
* which mixture component runs (section III-B, :meth:`FramedMixture.component_weights` and
  :class:`ComponentActivation`): the one whose demonstrations explain the robot's start
  position and the task context, kept with hysteresis during a motion.
"""

from __future__ import annotations

from dataclasses import KW_ONLY, dataclass, field
from typing import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kp_promp import kernels
from kp_promp import quaternion as quat
from kp_promp.distribution import (Gaussian, Information, Mixture, Regularization, fit_mixture, gaussian_product,
                                   responsibilities_of)
from kp_promp.orientation import OrientationGaussian, fuse_orientations
from kp_promp.timing import Timing
from kp_promp.transforms import Pose
from kp_promp.validation import finite_array

__all__ = ["BASE", "SWITCH_RATIO", "ComponentActivation", "FrameComponent", "FramedMixture", "choose_frames",
           "clustering_features", "fit_frame_components", "frame_affine", "information_to_base", "to_frame"]

#: Name of the robot's base frame, in which every pose is given.
BASE = "base"
#: How many times more responsible than the active component another must be to take over.
SWITCH_RATIO = 20.0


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


def _compiled_information_to_base(local: Information, pose: Pose, n_blocks: int, n_translated: int) -> Information:
    """:func:`information_to_base` by :func:`kp_promp.kernels.rotate_information`."""
    return Information(*kernels.rotate_information(local.precision, local.vector, pose.rotation, pose.position,
                                                   n_blocks, n_translated))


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


def clustering_features(frame_weights: Mapping[str, NDArray], n_translated: int) -> NDArray:
    """Weights (K, 3 n) with each position block in the frame where it varies least.

    One set of responsibilities serves all frames, so that component c is the same mode
    of the task everywhere. A mode shows in the frame a position belongs to (a box in the
    base, a grasp side on the object), while in the other frames the position moves with
    the objects and hides it; so each of the ``n_translated`` position blocks is taken
    from its least varying frame. The velocity blocks after them come from the base frame.
    """
    columns = []
    for n in range(n_translated):
        block = slice(3 * n, 3 * (n + 1))
        frame = min(frame_weights, key=lambda f: float(np.sum(np.var(frame_weights[f][:, block], axis=0))))
        columns.append(frame_weights[frame][:, block])
    return np.hstack([*columns, frame_weights[BASE][:, 3 * n_translated:]])


def fit_frame_components(weights: NDArray, orientations: NDArray, demonstrations: Sequence, frames: Sequence[str],
                         weight_blocks: tuple[int, int], n_components: int, regularization: Regularization,
                         context: NDArray | None = None, seed: int = 0
                         ) -> tuple[NDArray, dict[str, tuple[FrameComponent, ...]]]:
    """The mixture in every frame (eq. 4) and its orientations at the knots (section IV-B).

    Parameters
    ----------
    weights : ndarray (K, 3 n_blocks)
        Per demonstration the weights in the base frame.
    orientations : ndarray (K, n_knots, 4)
        Per demonstration the orientations at the knots in the base frame.
    demonstrations : sequence
        Their ``frames`` (name -> Pose) give the frame poses.
    frames : sequence of str
        ``BASE`` and the task frames to learn in.
    weight_blocks : (int, int)
        ``(n_blocks, n_translated)`` of the weights (see :func:`frame_affine`).
    n_components : int
    regularization : Regularization
        Covariance prior of the weights (and context) and of the orientations.
    context : ndarray (K, m), optional
        Joined to the weights: each component is a Gaussian over ``(w_M, s)``.
    seed : int
        Seeds the EM of the responsibilities.

    Returns
    -------
    mixture_weights : ndarray (C,)
    components : dict
        ``components[frame][c]``, a :class:`FrameComponent`. The responsibilities are
        shared by all frames (:func:`clustering_features`), so component c is the same
        mode of the task in every frame.
    """
    n_blocks, n_translated = weight_blocks
    context = np.zeros((len(weights), 0)) if context is None else context
    frame_weights = {name: weights if name == BASE else np.array(
        [to_frame(w, d.frames[name], n_blocks, n_translated) for w, d in zip(weights, demonstrations)])
        for name in frames}
    prior = regularization.weight_prior_std(n_blocks, n_translated, context.shape[1])
    strength = regularization.strength
    responsibilities = responsibilities_of(np.hstack([clustering_features(frame_weights, n_translated), context]),
                                           int(n_components), prior, strength, seed)
    components = {}
    for name in frames:
        mixture = fit_mixture(np.hstack([frame_weights[name], context]), responsibilities, prior, strength,
                              regularization.isotropy, n_blocks)
        local = orientations if name == BASE else quat.multiply(
            quat.conjugate(np.array([d.frames[name].orientation for d in demonstrations]))[:, None], orientations)
        components[name] = tuple(
            FrameComponent(gaussian, tuple(OrientationGaussian.fit(local[:, n], regularization.orientation_std,
                                                                   strength, responsibilities[:, c])
                                           for n in range(local.shape[1])))
            for c, gaussian in enumerate(mixture.components))
    return mixture.weights, components


@dataclass(frozen=True)
class FramedMixture:
    """A skill learned in several frames, and its fusion over them at run time (eq. 5, 6).

    The part KP's model and the FT baseline share; a subclass adds its ``basis`` and
    :attr:`weight_blocks`. Each component's Gaussian is over the weights followed by the
    context.

    Attributes
    ----------
    timing : Timing
        Segment durations between the knots (KP's key positions, FT's events), the rest
        knots and the stops.
    frames : tuple of str
        ``BASE`` first, then the task frames (e.g. ``"drill"``).
    gripper : tuple of str
        Per knot, the gripper state to be in when it is reached.
    mixture_weights : ndarray (C,)
    components : dict
        ``components[frame][c]`` is a :class:`FrameComponent`.
    context_dim : int
    context_names : tuple of str
        The context's components (:mod:`kp_promp.context`, e.g. ``"plate.x"``): ``context_dim``
        of them, or none when the demonstrations did not name them.
    regularization : Regularization
        The covariance prior it was learned with.
    sources : tuple of str
        The demonstrations it was learned from.
    """

    timing: Timing
    frames: tuple[str, ...]
    gripper: tuple[str, ...]
    mixture_weights: NDArray
    components: Mapping[str, tuple[FrameComponent, ...]]
    _: KW_ONLY
    context_dim: int = 0
    context_names: tuple[str, ...] = ()
    regularization: Regularization = field(default_factory=Regularization)
    sources: tuple[str, ...] = ()

    def __post_init__(self):
        if self.context_names and len(self.context_names) != self.context_dim:
            raise ValueError(f"context_names: {len(self.context_names)} names for a context of {self.context_dim}")

    @property
    def n_key_positions(self) -> int:
        """Number of knots N (what the controller counts as key positions)."""
        return self.timing.durations.size + 1

    @property
    def weight_blocks(self) -> tuple[int, int]:
        """``(n_blocks, n_translated)``: 3-D blocks of the weights, of which positions."""
        raise NotImplementedError

    @property
    def n_components(self) -> int:
        return self.mixture_weights.size

    @property
    def start_index(self) -> NDArray | None:
        """Indices (3,) of the robot's start position in the weights; None when they hold none."""
        return None

    @property
    def _context_index(self) -> NDArray:
        n_weights = 3 * self.weight_blocks[0]
        return np.arange(n_weights, n_weights + self.context_dim)

    def check_frame_poses(self, poses: Mapping[str, Pose]) -> None:
        """Refuse (ValueError) poses that miss one of the model's frames (base needs none)."""
        missing = [f for f in self.frames if f != BASE and f not in poses]
        if missing:
            raise ValueError(f"frame poses: the model needs the pose of {missing} "
                             f"(it was learned in {list(self.frames)})")

    def frame_poses(self, poses: Mapping[str, Pose]) -> dict[str, Pose]:
        """The pose of every model frame (base is the identity); refuses missing ones."""
        self.check_frame_poses(poses)
        return {f: Pose.identity() if f == BASE else poses[f] for f in self.frames}

    def _check_context(self, context: ArrayLike | None) -> NDArray:
        if self.context_dim == 0:
            if context is not None and np.size(context) != 0:
                raise ValueError("context: the model was learned without context")
            return np.zeros(0)
        if context is None:
            raise ValueError(f"context: the model needs a context of {self.context_dim} values")
        return finite_array(context, "context", shape=(self.context_dim,))

    def component_weights(self, context: ArrayLike | None = None, start: ArrayLike | None = None) -> NDArray:
        """Responsibilities of the components (C,) for the context and the robot's state (section III-B).

        A component's controller is active when the robot state and the task context are
        explained by its demonstrations:

            r_c  proportional to  pi_c N((x_0, s); mu_c[y_1, s], Sigma_c[y_1, s])

        with the marginal of the base frame's Gaussian over the start position ``y_1`` (the
        first key position, where every demonstration began) and the context ``s``.

        Parameters
        ----------
        context : array_like (m,), optional
            Required when the model has a context.
        start : array_like (3,), optional
            The end effector's position in the base frame where the motion starts; ignored
            when the weights hold no start position (:attr:`start_index` None). Without it
            and without a context the responsibilities are the prior weights ``pi_c``.
        """
        s = self._check_context(context)
        given, value = [self._context_index], [s]
        if start is not None and self.start_index is not None:
            given.insert(0, self.start_index)
            value.insert(0, finite_array(start, "start position", shape=(3,)))
        given = np.concatenate(given)
        if given.size == 0:
            return self.mixture_weights
        mixture = Mixture(self.mixture_weights, tuple(c.weights for c in self.components[BASE]))
        return mixture.responsibilities(given, np.concatenate(value))

    def component_weights_at(self, context: ArrayLike | None, position: ArrayLike, t: float) -> NDArray:
        """Responsibilities (C,) for the context and the end effector's position at time ``t`` of the
        motion (section III-B: the robot state and the task context explained by the component):

            r_c  proportional to  pi_c N((x_t, s); (Phi(t) mu_c[w], mu_c[s]), A Sigma_c A^T),  A = diag(Phi(t), I)

        with the base frame's Gaussian over the weights and the context, as :meth:`component_weights`
        has it for the start. At ``t = 0``, where ``Phi(0) w = y_1``, these are
        :meth:`component_weights` for the start ``x_0``; later in the motion a component whose
        trajectory is elsewhere at ``t`` does not explain where the arm is (the arm behind the plate
        in one sector is not on another sector's push).

        Parameters
        ----------
        context : array_like (m,), optional
            Required when the model has a context.
        position : array_like (3,)
            The end effector's position in the base frame.
        t : float
            Time on the basis, clipped to ``[0, duration]``.
        """
        s = self._check_context(context)
        x = finite_array(position, "position", shape=(3,))
        phi = self.basis.expand(self.basis.rows_at(float(np.clip(t, 0.0, self.basis.duration)))[:1])[0]  # (3, W)
        a = np.zeros((3 + self.context_dim, phi.shape[1] + self.context_dim))
        a[:3, :phi.shape[1]], a[3:, phi.shape[1]:] = phi, np.eye(self.context_dim)
        mapped = tuple(Gaussian(a @ c.weights.mean, a @ c.weights.covariance @ a.T) for c in self.components[BASE])
        return Mixture(self.mixture_weights, mapped).responsibilities(np.arange(a.shape[0]), np.concatenate([x, s]))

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
                            component: int | None = None, compiled: bool = False) -> Gaussian:
        """``w | s`` in the base frame, fused over the frames (eq. 5, 6).

        ``component`` selects a mixture component; by default the most probable one
        given the context (a mixture of modes, e.g. two boxes, must not be averaged).
        ``compiled`` uses :mod:`kp_promp.kernels` when they are ready (the same to rounding,
        without holding the interpreter lock).
        """
        c = self._component(context, component)
        poses = self.frame_poses(poses)
        if len(poses) == 1:  # nothing to fuse (and no inverse needed: the covariance may be singular)
            name, pose = next(iter(poses.items()))
            return self._local(name, c, context).affine(*frame_affine(pose, *self.weight_blocks))
        to_base = _compiled_information_to_base if compiled and kernels.ready() else information_to_base
        fused = [self._local_information(name, c, context) if name == BASE else  # the identity: as learned
                 to_base(self._local_information(name, c, context), pose, *self.weight_blocks)
                 for name, pose in poses.items()]
        return gaussian_product(fused)

    def _local_orientations(self, frame: str, component: int) -> OrientationGaussian:
        """The orientations at the knots of a frame as one stack, means (K, 4), covariances (K, 3, 3)."""
        cache = self.__dict__.setdefault("_orientation_cache", {})
        if (frame, component) not in cache:
            local = self.components[frame][component].orientations
            cache[frame, component] = OrientationGaussian(np.array([o.mean for o in local]),
                                                          np.array([o.covariance for o in local]))
        return cache[frame, component]

    def key_orientations(self, poses: Mapping[str, Pose], context: ArrayLike | None = None,
                         component: int | None = None, initial: Sequence[OrientationGaussian] = (),
                         compiled: bool = False) -> tuple[OrientationGaussian, ...]:
        """Per knot the orientation Gaussian in the base frame, fused over the frames (IV-B).

        ``initial`` (a previous result) warm-starts the fusion on SO(3); ``compiled`` as in
        :meth:`weight_distribution`.
        """
        c = self._component(context, component)
        # the base frame's are already in base axes
        in_base = [self._local_orientations(name, c) if name == BASE else
                   self._local_orientations(name, c).rotated(pose)
                   for name, pose in self.frame_poses(poses).items()]
        fuse = kernels.fuse_orientations if compiled and kernels.ready() else fuse_orientations
        fused = fuse(np.stack([o.mean for o in in_base], axis=1), np.stack([o.covariance for o in in_base], axis=1),
                     initial=np.array([o.mean for o in initial]) if initial else None)
        return tuple(OrientationGaussian(m, s) for m, s in zip(*fused))


@dataclass
class ComponentActivation:
    """Which mixture component is active during one motion (section III-B), with hysteresis.

    The first :meth:`update` of a motion activates the most responsible component. Later
    ones (the context moved) switch only to a component more than ``switch_ratio`` times as
    responsible as the active one, and never back to a component left in this motion: the
    activation never flips back and forth within one motion, whatever the context does.
    A new motion starts with a new activation.

    Attributes
    ----------
    switch_ratio : float
        At least 1.
    active : int or None
        The active component (None before the first update).
    left : set of int
        The components that were active earlier in this motion.
    """

    switch_ratio: float = SWITCH_RATIO
    active: int | None = None
    left: set[int] = field(default_factory=set)

    def __post_init__(self):
        if not np.isfinite(self.switch_ratio) or self.switch_ratio < 1.0:
            raise ValueError(f"switch_ratio: must be a finite number >= 1, got {self.switch_ratio!r}")

    def update(self, responsibilities: ArrayLike) -> int:
        """The component to run for the responsibilities (C,) of :meth:`FramedMixture.component_weights`."""
        r = finite_array(responsibilities, "responsibilities", ndim=1)
        if self.active is None:
            self.active = int(np.argmax(r))
            return self.active
        candidates = np.array([c not in self.left and c != self.active for c in range(r.size)])
        if candidates.any():
            best = int(np.flatnonzero(candidates)[np.argmax(r[candidates])])
            if r[best] > self.switch_ratio * r[self.active]:
                self.left.add(self.active)
                self.active = best
        return self.active
