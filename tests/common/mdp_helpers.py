"""An independent slow formulation shared by the action-selector tests: policy iteration."""

from __future__ import annotations

import numpy as np


def policy_iteration(r: np.ndarray, T: np.ndarray, gamma: float) -> np.ndarray:
    """Slow independent solution of V* = max_a (r + gamma V[T[:, a]]) by linear solves."""
    n = len(r)
    policy = np.zeros(n, dtype=int)
    for _ in range(10 * n + 10):
        P = np.zeros((n, n))
        P[np.arange(n), T[np.arange(n), policy]] = 1.0
        V = np.linalg.solve(np.eye(n) - gamma * P, r)
        q = V[T]  # (n, m): value of the state each action reaches
        better = q.max(axis=1) > q[np.arange(n), policy] + 1e-12
        if not better.any():
            return V
        policy = np.where(better, q.argmax(axis=1), policy)
    raise AssertionError("policy iteration did not converge")
