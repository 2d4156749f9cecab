"""One thread for the numerical libraries: BLAS, LAPACK and OpenMP pools held to a single
thread around the code that runs a controller.

Why: the matrices of a control step are small (tens to a few hundred rows). OpenBLAS's worker
threads on them cost far more than they give, and on a busy machine they wait for a core:
a 4 x 4 ``scipy.linalg.solve_discrete_are`` took 109 ms median with OpenBLAS's default threads
beside two busy processes and 23 ms held to one thread; on an idle 2-core machine the row
product of DAQP's least-distance form took 5 ms instead of 0.06 ms at n = 164. One thread also
makes a step's CPU time (``time.thread_time``) the whole of its work, so that it can be
reported beside the wall time.

The limits are threadpoolctl's, set at run time on the libraries loaded. Finding them takes
about 1 ms: a hot path (a solve) reuses the libraries found at its first use (about 11 us a
use after that); a whole run looks again (``fresh``), as a solver built since may have loaded
its own.
"""

from __future__ import annotations

from contextlib import AbstractContextManager
from typing import Any

_POOLS: Any = None


def one_thread(user_api: str | None = None, fresh: bool = False) -> AbstractContextManager:
    """A context holding the thread pools of the libraries loaded (``user_api``: ``"blas"``,
    ``"openmp"``, or None for both) to one thread, restored when it ends; ``fresh`` looks for
    the libraries loaded again (module docstring)."""
    global _POOLS
    if _POOLS is None or fresh:
        from threadpoolctl import ThreadpoolController

        _POOLS = ThreadpoolController()
    return _POOLS.limit(limits=1, user_api=user_api)


__all__ = ["one_thread"]
