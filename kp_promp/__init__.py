"""kp_promp: adaptive movement primitives from key-position demonstrations.

The public API is re-exported here so that internal moves do not break users::

    from kp_promp import OptimalBasis, time_optimal_durations, common_durations
"""

from kp_promp.basis import OptimalBasis
from kp_promp.timing import common_durations, time_optimal_durations

__all__ = ["OptimalBasis", "common_durations", "time_optimal_durations"]
__version__ = "0.1.0"
