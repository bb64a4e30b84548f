"""Policy iteration that knows the tracking structure of the tuner's task (docs/learning.md, "Structure").

The state is an error and the action an impedance increment, so near an operating point
``x' = x + B u + w`` with the transition matrix known to be the identity; the stage weights R_x, R_u
are the tuner's own. The Q-function of any linear policy then has the form
``H = diag(R_x, R_u) + γ [I B]ᵀ P [I B]``. :func:`project_tracking` maps a least-squares ``H`` onto that
form, keeping its state rows (γP = H_xx − R_x and γPB = H_xu) and rebuilding the action block
``H_uu = R_u + Bᵀ γP B`` from them: the action block, the least-determined part of the fit (it carries
the weakly exciting directions of u), is replaced by what the state rows imply, and H_uu ⪰ R_u ≻ 0
makes the greedy step always defined (the positivity the paper's projection provides).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from tuner.policy_iteration import PolicyIteration, weights_to_H


def project_tracking(H: ArrayLike, Rx: ArrayLike, Ru: ArrayLike, floor: float = 1e-9) -> np.ndarray:
    """``H`` (d, d) mapped onto ``diag(Rx, Ru) + [I B]ᵀ S [I B]`` with ``S = sym(H_xx − Rx)`` clipped to
    eigenvalues ≥ ``floor`` × its largest (PSD) and ``B = S⁻¹ H_xu``; ``Rx`` (n,), ``Ru`` (d − n,) are the
    stage weights in H's units."""
    H = np.asarray(H, dtype=float)
    Rx, Ru = np.asarray(Rx, dtype=float).ravel(), np.asarray(Ru, dtype=float).ravel()
    n, d = Rx.size, Rx.size + Ru.size
    if H.shape != (d, d) or not np.all(np.isfinite(H)):
        raise ValueError(f"H must be a finite ({d}, {d}) matrix for {n} states and {Ru.size} actions, got {H.shape}")
    if np.any(Rx <= 0) or np.any(Ru <= 0):
        raise ValueError(f"stage weights Rx = {Rx.tolist()} and Ru = {Ru.tolist()} must be positive")
    D = np.diag(np.concatenate([Rx, Ru]))
    M = 0.5 * ((H - D) + (H - D).T)
    lam, V = np.linalg.eigh(M[:n, :n])
    S = (V * np.maximum(lam, floor * max(float(lam.max()), 1e-300))) @ V.T
    B = np.linalg.solve(S, M[:n, n:])
    IB = np.hstack([np.eye(n), B])
    out = D + IB.T @ S @ IB
    return 0.5 * (out + out.T)


class TrackingPolicyIteration(PolicyIteration):
    """:class:`~tuner.policy_iteration.PolicyIteration` whose evaluated Q-functions are mapped by
    :func:`project_tracking` with the stage weights ``Rx`` (n,) and ``Ru`` (m,)."""

    def __init__(self, n: int = 2, m: int = 3, *, Rx: ArrayLike, Ru: ArrayLike, **kwargs) -> None:
        super().__init__(n, m, **kwargs)
        self.Rx = np.asarray(Rx, dtype=float).ravel()
        self.Ru = np.asarray(Ru, dtype=float).ravel()
        if self.Rx.shape != (self.n,) or self.Ru.shape != (self.m,):
            raise ValueError(f"Rx must have {self.n} and Ru {self.m} entries, got {self.Rx.tolist()} and "
                             f"{self.Ru.tolist()}")

    def _project(self, theta: np.ndarray) -> np.ndarray:
        return project_tracking(weights_to_H(theta[:-1], self.n + self.m), self.Rx, self.Ru)
