"""Products of the planner's small dense arrays (6x6, 13x13), compiled as plain loops.

numba compiles ``@`` on arrays to a BLAS call with its own shape checks, whose error
message formatting alone pulls numba's string machinery into every kernel that uses it:
seconds of compile time per kernel on a fresh install (issue 19, benchmarks/first_plan.py)
for products that take a few hundred flops at these sizes.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def matvec(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """A x for A (n, m) and x (m,) of any layout."""
    n, m = A.shape
    out = np.zeros(n)
    for i in range(n):
        acc = 0.0
        for k in range(m):
            acc += A[i, k] * x[k]
        out[i] = acc
    return out


@njit(cache=True)
def matmul(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A B for A (n, m) and B (m, p) of any layout."""
    n, m = A.shape
    p = B.shape[1]
    out = np.zeros((n, p))
    for i in range(n):
        for k in range(m):
            a = A[i, k]
            for j in range(p):
                out[i, j] += a * B[k, j]
    return out


@njit(cache=True)
def sandwich(P: np.ndarray, S: np.ndarray) -> np.ndarray:
    """P S P^T for P (n, m) and S (m, m) of any layout."""
    PS = matmul(P, S)
    n, m = P.shape
    out = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(m):
                acc += PS[i, k] * P[j, k]
            out[i, j] = acc
    return out
