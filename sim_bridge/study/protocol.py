"""The design of the simulated user study, the same for both methods (paper section V-A and V-B).

* Between subjects, :data:`METHODS` KP (key positions, learned by :func:`kp_promp.model.learn`
  within the paper's limits :data:`V_MAX` and :data:`A_MAX`) and FT (full trajectories, a ProMP
  learned by :func:`kp_promp.promp_baseline.learn_ft`), both with the covariance prior
  :data:`REGULARIZATION`; 8 participants per method (:class:`StudyConfig`; 1 in the quick run).
* Each participant gives one demonstration at each of the 8 demonstration drill poses
  (``demo1..demo8``, which alternate the target box T1/T2 and 4 start configurations), in an
  order drawn for the participant (:mod:`sim_bridge.study.participants`), by kinesthetic
  teaching through the physics. A demonstration fails, and is excluded, when its own pick (the
  drill stays between the fingers during the transport) or place (it ends in a box) failed.
* Per participant three models (:data:`DEMO_COUNTS`); each runs, with the same
  :class:`~kp_promp.skill.SkillController` and the same :data:`GAINS` for both methods, on the
  5 novel static drill poses (``test1..test5``, the true pose given at the start, as the paper's
  prerecorded poses) and the :data:`HANDOVER` (the drill is pushed towards the arm; only the
  wrist camera's estimates update it, with noise, latency, drop-outs and the field-of-view check
  on: :data:`HANDOVER_CAMERA`).
* Score: 1 for a pick and 1 for a place per run (:func:`kp_promp.evaluation.score_pick_and_place`),
  so sigma in 0..12 per participant and model; the acceleration effort e (eq. 11) of the TCP path
  of every static run, and of every successful demonstration's active part, sampled every
  :data:`PATH_PERIOD`.

Everything is seeded from one study seed (:func:`derive_seed`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kp_promp.model import Regularization
from kp_promp.skill import ControllerGains
from sim_bridge.camera import CameraConfig
from sim_bridge.scenarios import DRILL_MASS, TEST_SCENARIOS

__all__ = ["A_MAX", "DEMO_COUNTS", "GAINS", "HANDOVER", "HANDOVER_CAMERA", "LANDING_TIME", "METHODS", "MODELS",
           "PATH_PERIOD", "REGULARIZATION", "StudyConfig", "V_MAX", "derive_seed"]

METHODS = ("KP", "FT")
#: The models of each participant by their label in the results: learned from the first 4, the first 6 and all
#: (None) successful demonstrations.
DEMO_COUNTS: dict[str, int | None] = {"4": 4, "6": 6, "all": None}
MODELS = tuple(DEMO_COUNTS)
HANDOVER = "handover"
#: Control design of both methods: the package's defaults, carrying the 1 kg drill after a grasp.
GAINS = ControllerGains(payload_mass=DRILL_MASS)
#: Limits of KP's timing (the paper's, section V-A).
V_MAX, A_MAX = 0.15, 2.0
#: The covariance prior of both methods.
REGULARIZATION = Regularization()
#: Wrist camera in the handover: the sim node's defaults with the field-of-view check on.
HANDOVER_CAMERA = CameraConfig(dropout=0.05, fov_check=True)
#: Sampling of the TCP path (s) for e, the same for demonstrations and reproductions.
PATH_PERIOD = 0.01
#: After a run (the skill done, the teacher finished) the scene goes on this long (s) so the drill can land.
LANDING_TIME = 1.0


@dataclass(frozen=True)
class StudyConfig:
    """What to run: participants per method, test scenarios, seed, worker processes, models.

    ``models`` are labels of :data:`DEMO_COUNTS`, in its order; "4" and "all" are always among
    them, as the paper's claims compare the two.
    """

    participants: int = 8
    tests: tuple[str, ...] = tuple(s.name for s in TEST_SCENARIOS) + (HANDOVER,)
    seed: int = 0
    workers: int = 2
    models: tuple[str, ...] = MODELS

    def __post_init__(self) -> None:
        if self.participants < 1 or self.workers < 1:
            raise ValueError("participants and workers must be positive")
        if (tuple(m for m in MODELS if m in self.models) != tuple(self.models)
                or not {"4", "all"} <= set(self.models)):
            raise ValueError(f"models must be labels of {MODELS} in that order, with 4 and all: {self.models}")

    @classmethod
    def quick(cls, seed: int = 0, workers: int = 2) -> StudyConfig:
        """1 participant per method, the models of 4 and of all demonstrations, one static test pose and
        the handover: every step of the pipeline (teaching, learning, runs, scores, statistics, report and
        figures) in about 3.5 CPU-minutes, where 2 participants per method took 6.4. With one value per
        group the tests' p-values mean nothing (the report says so); the full study has 8 per method."""
        return cls(1, (TEST_SCENARIOS[0].name, HANDOVER), seed, workers, models=("4", "all"))


def derive_seed(study_seed: int, *keys: int) -> int:
    """A 32-bit seed for one purpose (``keys``) of a study, independent of the others."""
    return int(np.random.SeedSequence([study_seed, *keys]).generate_state(1)[0])
