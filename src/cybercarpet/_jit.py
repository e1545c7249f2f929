"""The one compiler setting for every numerical kernel of the package.

``numba.njit`` with an on-disk cache (compiled once per machine) and numpy's error model
(no Python-style zero-division checks inside the hot loops: every division in the kernels
is guarded where its denominator can vanish).  Small kernels are inlined into the loops
that call them (``inline="always"``), which removes the per-call reference counting of
their array arguments: that matters in the batch loop, where threads share arrays.
"""

from numba import njit

kernel = njit(cache=True, error_model="numpy", inline="always")
loop_kernel = njit(cache=True, error_model="numpy")
parallel_kernel = njit(cache=True, error_model="numpy", parallel=True)
