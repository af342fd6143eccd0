"""The drill pose as a wrist camera and a pose estimator would give it.

Frames are captured at a fixed rate in sim time. Each capture is lost with the drop-out
probability, or (if the field-of-view check is on) when the drill's centre of mass is
outside the wrist camera's view cone or range; otherwise the true pose is corrupted by
Gaussian position noise and a small random rotation and delivered ``latency`` seconds
later, stamped with its capture time (as a camera driver stamps images).

The wrist camera sits on ``panda_hand`` at :data:`CAMERA_IN_HAND` and looks along the
hand's ``z`` (the grasp direction); its horizontal field of view spans the hand's ``y``,
its vertical one the hand's ``x``. Defaults are those of an Intel RealSense D435 colour
stream (69 x 42 degrees).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from kp_promp.transforms import Pose
from sim_bridge.geometry import perturbed

__all__ = ["CAMERA_IN_HAND", "CameraConfig", "CameraStats", "DrillCamera", "DrillMeasurement"]

#: Optical centre of the wrist camera in the ``panda_hand`` frame (m).
CAMERA_IN_HAND = np.array([0.05, 0.0, 0.04])


@dataclass(frozen=True)
class CameraConfig:
    """Camera model parameters.

    Attributes
    ----------
    rate : float
        Capture rate (Hz).
    position_noise : float
        Standard deviation of the position error per axis (m).
    orientation_noise : float
        Standard deviation of the rotation error per axis (rad).
    latency : float
        Delay between capture and delivery (s).
    dropout : float
        Probability that a capture is lost, in [0, 1).
    fov_check : bool
        Lose captures where the drill is out of the wrist camera's view.
    hfov_deg, vfov_deg : float
        Full horizontal and vertical field of view (degrees).
    min_range, max_range : float
        Distances (m) between which the drill is seen.
    """

    rate: float = 30.0
    position_noise: float = 0.002
    orientation_noise: float = 0.01
    latency: float = 0.04
    dropout: float = 0.0
    fov_check: bool = False
    hfov_deg: float = 69.0
    vfov_deg: float = 42.0
    min_range: float = 0.07
    max_range: float = 1.5

    def __post_init__(self) -> None:
        checks = {"rate": self.rate > 0.0, "position_noise": self.position_noise >= 0.0,
                  "orientation_noise": self.orientation_noise >= 0.0, "latency": self.latency >= 0.0,
                  "dropout": 0.0 <= self.dropout < 1.0, "hfov_deg": 0.0 < self.hfov_deg < 180.0,
                  "vfov_deg": 0.0 < self.vfov_deg < 180.0, "min_range": 0.0 <= self.min_range < self.max_range}
        for name, ok in checks.items():
            if not (ok and np.isfinite(getattr(self, name))):
                raise ValueError(f"camera {name}: invalid value {getattr(self, name)!r}")


@dataclass(frozen=True, eq=False)
class DrillMeasurement:
    """A delivered camera estimate: ``stamp`` is the capture time (sim s)."""

    stamp: float
    pose: Pose


@dataclass
class CameraStats:
    captured: int = 0
    dropped: int = 0
    out_of_view: int = 0


class DrillCamera:
    """Captures, corrupts, delays and delivers drill poses; all randomness from ``rng``."""

    def __init__(self, config: CameraConfig, rng: np.random.Generator):
        self.config = config
        self._rng = rng
        self._period = 1.0 / config.rate
        self._next_capture = 0.0
        self._pending: deque[tuple[float, DrillMeasurement]] = deque()
        self._delivered: deque[DrillMeasurement] = deque(maxlen=256)
        self.stats = CameraStats()

    def due(self, t: float) -> bool:
        """Whether a capture or a delivery is due at sim time ``t``."""
        return t + 1e-9 >= self._next_capture or bool(self._pending and t + 1e-9 >= self._pending[0][0])

    def update(self, t: float, drill: Pose, drill_com: NDArray, hand_position: NDArray,
               hand_rotation: NDArray) -> None:
        """Capture if a frame is due at ``t`` and move frames whose latency has passed to delivered.

        ``drill_com`` (3,) is the drill's centre of mass, ``hand_*`` the ``panda_hand``
        frame (3,), (3, 3), all in the world frame.
        """
        if t + 1e-9 >= self._next_capture:
            self._next_capture += self._period * (1 + np.floor((t + 1e-9 - self._next_capture) / self._period))
            self._capture(t, drill, drill_com, hand_position, hand_rotation)
        while self._pending and t + 1e-9 >= self._pending[0][0]:
            self._delivered.append(self._pending.popleft()[1])

    def prime(self, t: float, drill: Pose, drill_com: NDArray, hand_position: NDArray,
              hand_rotation: NDArray) -> None:
        """At a reset: deliver at once one estimate of the (still) scene, stamped ``t``.

        A camera that was already running has seen the scene before the episode starts; a
        lockstep sim waits for its controller, which waits for a first pose. No drop-out
        (the field of view still applies).
        """
        self._capture(t, drill, drill_com, hand_position, hand_rotation, allow_dropout=False)
        while self._pending:
            self._delivered.append(self._pending.popleft()[1])
        self._next_capture = t + self._period

    def _capture(self, t: float, drill: Pose, drill_com: NDArray, hand_position: NDArray,
                 hand_rotation: NDArray, allow_dropout: bool = True) -> None:
        self.stats.captured += 1
        config = self.config
        if allow_dropout and config.dropout > 0.0 and self._rng.random() < config.dropout:
            self.stats.dropped += 1
            return
        if config.fov_check and not self.in_view(drill_com, hand_position, hand_rotation):
            self.stats.out_of_view += 1
            return
        pose = perturbed(drill, self._rng, config.position_noise, config.orientation_noise)
        self._pending.append((t + config.latency, DrillMeasurement(t, pose)))

    def in_view(self, point: NDArray, hand_position: NDArray, hand_rotation: NDArray) -> bool:
        """Whether ``point`` (3,) is inside the wrist camera's view cone and range."""
        camera = hand_position + hand_rotation @ CAMERA_IN_HAND
        direction = hand_rotation.T @ (np.asarray(point) - camera)  # in the hand frame
        distance = float(np.linalg.norm(direction))
        if direction[2] <= 0.0 or not (self.config.min_range <= distance <= self.config.max_range):
            return False
        horizontal = np.degrees(abs(np.arctan2(direction[1], direction[2])))
        vertical = np.degrees(abs(np.arctan2(direction[0], direction[2])))
        return horizontal <= self.config.hfov_deg / 2 and vertical <= self.config.vfov_deg / 2

    def take(self) -> list[DrillMeasurement]:
        """The measurements delivered since the last call, oldest first."""
        taken = list(self._delivered)
        self._delivered.clear()
        return taken
