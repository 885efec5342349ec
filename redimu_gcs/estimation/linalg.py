"""Batched matrix inverse without numpy.linalg's per-call Python wrapper.

The filters invert stacks of 6x6 and 3x3 matrices a few times per epoch; numpy.linalg.inv
spends more time checking its arguments than inverting. Its gufunc does the same work.
Singular input gives inf/NaN instead of LinAlgError; the bank keeps its covariances
positive definite (Joseph form, conditioning), so that does not arise in use.
"""

import numpy as np

try:
    from numpy.linalg import _umath_linalg

    def inv(a: np.ndarray) -> np.ndarray:
        """Inverse of each matrix of a stack (..., n, n) of float64."""
        return _umath_linalg.inv(a, signature="d->d")

    inv(np.eye(2))
except (ImportError, AttributeError, TypeError):  # a numpy without the private gufunc
    inv = np.linalg.inv
