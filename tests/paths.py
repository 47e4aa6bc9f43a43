"""Trainee deviation paths within the continuity screen's bounds, shared by the guard and authority tests."""

import numpy as np


def bounded_path(rng, n, cfg, dt, d0, runaway):
    """Deviations D (n, 3) within the screened bounds: step ≤ s dt, norm ≤ envelope + g dt + b.

    ``runaway``: straight out at the largest sustained rate (the worst case of a ramp-down).
    """
    D = np.empty((n, 3))
    D[0] = rng.normal(size=3)
    D[0] *= d0 / np.linalg.norm(D[0])
    h = d0
    for t in range(1, n):
        if runaway:
            x = D[t - 1] * (1 + cfg.d_rate_max * dt / max(np.linalg.norm(D[t - 1]), 1e-12))
        else:
            step = rng.normal(size=3)
            x = D[t - 1] + step / np.linalg.norm(step) * cfg.step_max * dt * rng.uniform(0, 1)
        cap = h + cfg.d_rate_max * dt + cfg.d_band
        if np.linalg.norm(x) > cap:
            x *= cap / np.linalg.norm(x)
        D[t] = x
        h = min(h + cfg.d_rate_max * dt, np.linalg.norm(x))
    return D
