"""kp_promp: adaptive movement primitives from key-position demonstrations.

The public API is re-exported here so that internal moves do not break users::

    from kp_promp import OptimalBasis, time_optimal_durations, common_durations, learn, SkillController

The re-exports are imported on first use (PEP 562 ``__getattr__``), not with the package: a node
that imports ``kp_promp.ros.recorder`` then loads only what the recorder uses, not the learning
(``kp_promp.model`` and with it ``scipy.optimize`` and ``scipy.linalg``, about 0.5 CPU-s per process).
"""

__all__ = ["ControllerGains", "Demonstration", "InitialStateBasis", "KPModel", "KeyPose", "OptimalBasis", "Pose",
           "Regularization", "RetimingOptions", "SkillController", "Timing", "common_durations", "common_timing",
           "learn", "load_demonstrations", "retime_rest", "time_optimal_durations", "time_optimal_timing"]
__version__ = "0.1.0"


def _api() -> dict:
    """Every name of ``__all__``, from the module that defines it."""
    from kp_promp import basis, demonstration, model, retiming, skill, timing, transforms
    homes = {basis: ("InitialStateBasis", "OptimalBasis"),
             demonstration: ("Demonstration", "KeyPose", "load_demonstrations"),
             model: ("KPModel", "Regularization", "learn"),
             retiming: ("retime_rest",),
             skill: ("ControllerGains", "RetimingOptions", "SkillController"),
             timing: ("Timing", "common_durations", "common_timing", "time_optimal_durations", "time_optimal_timing"),
             transforms: ("Pose",)}
    return {name: getattr(module, name) for module, names in homes.items() for name in names}


def __getattr__(name: str):
    if name not in __all__:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals().update(_api())
    return globals()[name]


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
