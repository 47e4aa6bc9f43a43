import numpy as np
import pytest

from estimation.linear import modal_recursion


def _sequential(M, B, U, y0=None, reverse=False):
    S = M.shape[0]
    m, N, D = U.shape
    y = np.zeros((S, D)) if y0 is None else y0.copy()
    out = np.empty((S, N, D))
    order = range(N - 1, -1, -1) if reverse else range(N)
    for n in order:
        y = M @ y + B @ U[:, n]
        out[:, n] = y
    return out


def _stable(rng, S, complex_pairs):
    lam = list(rng.uniform(0.3, 0.95, S - 2 * complex_pairs))
    blocks = []
    for _ in range(complex_pairs):
        r, th = rng.uniform(0.5, 0.97), rng.uniform(0.05, 1.0)
        blocks.append(r * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]))
    D = np.zeros((S, S))
    k = 0
    for b in blocks:
        D[k : k + 2, k : k + 2] = b
        k += 2
    for v in lam:
        D[k, k] = v
        k += 1
    T = rng.normal(size=(S, S)) + 3 * np.eye(S)
    return T @ D @ np.linalg.inv(T)


@pytest.mark.parametrize("pairs", [0, 1, 2])
@pytest.mark.parametrize("reverse", [False, True])
def test_modal_equals_sequential(pairs, reverse):
    rng = np.random.default_rng(pairs + 10 * reverse)
    M = _stable(rng, 4, pairs)
    for m in (1, 3):
        B = rng.normal(size=(4, m))
        U = rng.normal(size=(m, 500, 2))
        for y0 in (None, rng.normal(size=(4, 2))):
            ref = _sequential(M, B, U, y0, reverse)
            got = modal_recursion(M, B, U, y0, reverse=reverse)
            assert np.allclose(got, ref, rtol=0, atol=1e-10 * np.abs(ref).max())


def test_unstable_matrix_is_refused():
    with pytest.raises(np.linalg.LinAlgError):
        modal_recursion(np.diag([1.01, 0.5]), np.eye(2), np.ones((2, 10, 1)))
