"""Thread settings for the entry points.

The NLPs here are sparse; BLAS/OpenMP worker threads only spin (measured: 13 s of system time
per IPOPT solve of the arm with OpenBLAS's default threads). The command line therefore asks
for one thread unless the user has set the variables. CasADi loads IPOPT's BLAS when the first
solver is built, so setting them before that takes effect.
"""

from __future__ import annotations

import os

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def limit_threads(n: int = 1) -> dict[str, str]:
    """Set the thread-count variables to `n` where the user has not set them; return the values in force."""
    for var in THREAD_VARIABLES:
        os.environ.setdefault(var, str(n))
    return {var: os.environ[var] for var in THREAD_VARIABLES}
