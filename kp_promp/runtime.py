"""Process-level settings for small dense linear algebra.

Every matrix in this package is tiny (at most a few hundred rows). Multi-threaded
OpenBLAS only adds synchronisation to such calls, and when other processes load the
cores its spinning threads make them up to 20 times slower (measured on 2 cores with
SLSQP). The public solvers therefore run with one BLAS thread, and the executables
set it once for the whole process.
"""

from __future__ import annotations

from functools import lru_cache

__all__ = ["single_threaded_blas"]


@lru_cache(maxsize=1)
def _controller():
    from threadpoolctl import ThreadpoolController
    return ThreadpoolController()  # finding the loaded BLAS libraries is the slow part: once


def single_threaded_blas():
    """Limit BLAS to one thread; a context manager, or kept alive for the whole process."""
    return _controller().limit(limits=1, user_api="blas")
