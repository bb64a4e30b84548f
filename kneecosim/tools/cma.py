"""CMA-ES over the unit box: the one minimiser of the project's searches (the gait search, the subjects' fits,
the mirror bound)."""

from __future__ import annotations

import math

import numpy as np


def cma_search(f, x0: np.ndarray, sigma0: float, iterations: int, popsize: int | None = None,
               seed: int = 0, log=print, on_best=None) -> tuple[np.ndarray, float]:
    """Minimise ``f`` over the unit box by CMA-ES (Hansen's standard (μ/μ_w, λ) update; samples are
    clipped to the box). Returns the best point seen and its value."""
    rng = np.random.default_rng(seed)
    n = x0.size
    lam = popsize or 4 + int(3 * math.log(n))
    mu = lam // 2
    w = np.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
    w /= w.sum()
    mueff = 1.0 / np.sum(w ** 2)
    cc = (4 + mueff / n) / (n + 4 + 2 * mueff / n)
    cs = (mueff + 2) / (n + mueff + 5)
    c1 = 2 / ((n + 1.3) ** 2 + mueff)
    cmu = min(1 - c1, 2 * (mueff - 2 + 1 / mueff) / ((n + 2) ** 2 + mueff))
    damps = 1 + 2 * max(0.0, math.sqrt((mueff - 1) / (n + 1)) - 1) + cs
    chin = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n * n))
    mean, sigma = x0.astype(float).copy(), sigma0
    C, pc, ps = np.eye(n), np.zeros(n), np.zeros(n)
    best_x, best_f = mean.copy(), f(np.clip(mean, 0, 1))
    log(f"start f={best_f:.3f}")
    for it in range(iterations):
        evals, vecs = np.linalg.eigh(C)
        evals = np.maximum(evals, 1e-20)
        B, D = vecs, np.sqrt(evals)
        z = rng.standard_normal((lam, n))
        y = z * D @ B.T
        x = mean + sigma * y
        xc = np.clip(x, 0, 1)
        fx = np.array([f(xci) + 10.0 * float(np.sum((xi - xci) ** 2)) for xi, xci in zip(x, xc, strict=True)])
        order = np.argsort(fx)
        if fx[order[0]] < best_f:
            best_f, best_x = float(fx[order[0]]), xc[order[0]].copy()
            if on_best is not None:
                on_best(best_x, best_f)
        ysel = y[order[:mu]]
        yw = w @ ysel
        mean = mean + sigma * yw
        invsqrt = B @ np.diag(1 / D) @ B.T
        ps = (1 - cs) * ps + math.sqrt(cs * (2 - cs) * mueff) * invsqrt @ yw
        hsig = np.linalg.norm(ps) / math.sqrt(1 - (1 - cs) ** (2 * (it + 1))) / chin < 1.4 + 2 / (n + 1)
        pc = (1 - cc) * pc + hsig * math.sqrt(cc * (2 - cc) * mueff) * yw
        C = (1 - c1 - cmu) * C + c1 * (np.outer(pc, pc) + (1 - hsig) * cc * (2 - cc) * C) \
            + cmu * (ysel.T * w) @ ysel
        sigma *= math.exp((cs / damps) * (np.linalg.norm(ps) / chin - 1))
        log(f"it {it} best {best_f:.3f} gen-best {fx[order[0]]:.3f} median {np.median(fx):.3f} sigma {sigma:.3f}")
    return best_x, best_f
