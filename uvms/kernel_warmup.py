"""Warming numba kernels at a system's construction with the arrays a Drake context gives.

A kernel compiles (or loads from numba's cache) once per signature, and an array's
writability is part of it: the context's state values and input ports' vectors reach a
system's callbacks read-only, so a warm-up with ordinary arrays leaves the loop's own
signature to be compiled in the first step of a timed run.
"""

import numpy as np


def read_only(a) -> np.ndarray:
    """A read-only float64 view of ``a``, as ``context.get_discrete_state(...).value()``."""
    a = np.asarray(a, float).view()
    a.setflags(write=False)
    return a
