"""BLAS threads for small dense systems.

LAPACK's blocked factorisations of a small matrix (order ≲ 400) issue many short BLAS calls; on
a busy machine (two cores, a second process or Dask worker on the other) waking a second BLAS
thread for each can take longer than the whole factorisation: a 188 × 188 Cholesky took a second
instead of half a millisecond in the bundle adjustment, and the measuring's 104 × 104 reduced
system of photograph corrections 45 ms instead of 0.2 ms. Such solves run on one BLAS thread.
"""
from threadpoolctl import ThreadpoolController

_CONTROLLER = None


def one_blas_thread():
    """A context in which BLAS runs on one thread. The controller is made once: finding the loaded
    BLAS libraries costs about 2 ms, more than a small block's whole factorisation."""
    global _CONTROLLER
    if _CONTROLLER is None:
        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER.limit(limits=1, user_api="blas")
