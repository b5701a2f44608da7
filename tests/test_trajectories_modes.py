"""Mode finding against a brute-force grid search and finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from sammp_ext.trajectories.modes import ModeParams, climb, find_modes, log_density, mixture_terms


def cov(sx: float, sy: float, rho: float = 0.0) -> list[float]:
    return [sx * sx, rho * sx * sy, sy * sy]


def grid_maxima(means, covs, weights, lo, hi, n=501) -> np.ndarray:
    """Strict local maxima of the density on an n x n grid (8 neighbours): (K, 2)."""
    xs, ys = np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    logp = log_density(np.stack([gx.ravel(), gy.ravel()], 1), means, covs, weights).reshape(n, n)
    inner = logp[1:-1, 1:-1]
    peak = np.ones_like(inner, dtype=bool)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            if dx or dy:
                peak &= inner > logp[1 + dx : n - 1 + dx, 1 + dy : n - 1 + dy]
    i, j = np.nonzero(peak)
    return np.stack([xs[i + 1], ys[j + 1]], axis=1)


def modes_of(means, covs, weights, **kw) -> np.ndarray:
    ms = find_modes(
        np.asarray(means, float)[None],
        np.asarray(covs, float)[None],
        np.asarray(weights, float)[None],
        ModeParams(**kw),
    )
    return ms.positions[0][ms.valid[0]]


def assert_same_points(got: np.ndarray, want: np.ndarray, tol: float):
    assert len(got) == len(want), f"found {got}, grid has {want}"
    d = np.linalg.norm(got[:, None] - want[None], axis=-1)
    assert np.all(d.min(axis=1) < tol) and np.all(d.min(axis=0) < tol), (got, want)


CASES = {
    # two elongated Gaussians crossing: a third mode where they cross, which no mean climbs to
    "crossing": ([[0, 0], [1.5, 1.5]], [cov(2, 0.22), cov(0.22, 2)], [0.5, 0.5], 3),
    "separated": ([[0, 0], [6, 0]], [cov(1, 1), cov(1, 1)], [0.3, 0.7], 2),
    "merged": ([[0, 0], [1.2, 0]], [cov(1, 1), cov(1, 1)], [0.5, 0.5], 1),
    "three_lanes": (
        [[-3.7, 10], [0, 11], [0.2, 9], [3.7, 10.5], [3.6, 12], [-3.5, 8]],
        [
            cov(0.4, 1.5, 0.1),
            cov(0.5, 2),
            cov(0.4, 1.8),
            cov(0.4, 1.2),
            cov(0.5, 1.6, -0.2),
            cov(0.3, 1),
        ],
        [0.1, 0.3, 0.2, 0.15, 0.15, 0.1],
        None,
    ),
}


@pytest.mark.parametrize("name", list(CASES))
def test_modes_match_grid_search(name):
    means, covs, weights, expected = CASES[name]
    m, c, w = (np.asarray(v, float) for v in (means, covs, weights))
    lo, hi = m.min(0) - 4, m.max(0) + 4
    grid = grid_maxima(m, c, w, lo, hi)
    spacing = float(np.max((hi - lo) / 500))
    if expected is not None:
        assert len(grid) == expected  # the hand-built case is what it claims to be
    assert_same_points(modes_of(m, c, w, pair_seeds=True), grid, 2 * spacing)


def test_more_modes_than_components_needs_the_pair_seeds():
    means, covs, weights, _ = CASES["crossing"]
    assert len(modes_of(means, covs, weights, pair_seeds=False)) == 2
    assert len(modes_of(means, covs, weights, pair_seeds=True)) == 3


@pytest.mark.slow
def test_random_mixtures_match_grid_search():
    rng = np.random.default_rng(0)
    for _ in range(6):
        m = rng.uniform(-3, 3, (4, 2))
        sx, sy = rng.uniform(0.4, 1.5, (2, 4))
        rho = rng.uniform(-0.6, 0.6, 4)
        c = np.stack([sx * sx, rho * sx * sy, sy * sy], 1)
        w = rng.dirichlet(np.ones(4))
        grid = grid_maxima(m, c, w, m.min(0) - 4, m.max(0) + 4, n=401)
        found = modes_of(m, c, w, pair_seeds=True)
        spacing = float(np.max((m.max(0) - m.min(0) + 8) / 400))
        assert_same_points(found, grid, 2 * spacing)


def test_saddle_is_rejected_and_extra_seeds_merge():
    """Two equal Gaussians: the midpoint is a saddle (fixed point of the iteration)."""
    m = np.array([[[-3.0, 0.0], [3.0, 0.0]]])
    c = np.array([[cov(1, 1), cov(1, 1)]])
    w = np.array([[0.5, 0.5]])
    seeds = np.array([[[0.0, 0.0], [-2.9, 0.1], [3.01, -0.02]]])
    ms = find_modes(m, c, w, ModeParams(), seeds, np.ones((1, 3), bool))
    pos = ms.positions[0][ms.valid[0]]
    assert len(pos) == 2  # the saddle is rejected, the seeds near the modes are merged
    np.testing.assert_allclose(np.sort(pos[:, 0]), [-3.0, 3.0], atol=1e-3)
    np.testing.assert_allclose(ms.mass[0][ms.valid[0]], [0.5, 0.5])


def test_hessian_sign_matches_finite_differences():
    rng = np.random.default_rng(1)
    m = rng.uniform(-2, 2, (1, 3, 2))
    c = np.array([[cov(1, 0.6, 0.3), cov(0.8, 1.2), cov(0.5, 0.5)]])
    w = np.array([[0.4, 0.35, 0.25]])
    terms = mixture_terms(m, c, w)
    pts = rng.uniform(-3, 3, (300, 2))
    out = climb(pts, np.zeros(300, dtype=np.intp), terms, tol=1e300, max_iter=1, hessian_rtol=0.0)
    # one iteration with an infinite tolerance: the test ran at the seeds themselves
    h = 1e-4

    def dens(p):
        return np.exp(log_density(p, m[0], c[0], w[0]))

    e0, e1 = np.array([h, 0]), np.array([0, h])
    fxx = (dens(pts + e0) - 2 * dens(pts) + dens(pts - e0)) / h**2
    fyy = (dens(pts + e1) - 2 * dens(pts) + dens(pts - e1)) / h**2
    fxy = (
        dens(pts + e0 + e1) - dens(pts + e0 - e1) - dens(pts - e0 + e1) + dens(pts - e0 - e1)
    ) / (4 * h * h)
    top = 0.5 * (fxx + fyy) + np.sqrt(0.25 * (fxx - fyy) ** 2 + fxy**2)
    clear = np.abs(top) > 1e-3 * np.abs(dens(pts))
    assert clear.sum() > 200
    np.testing.assert_array_equal(out.is_mode[clear], (top < 0)[clear])


def test_accelerated_climb_ends_where_the_plain_fixed_point_ends():
    rng = np.random.default_rng(2)
    m = rng.normal(0, 1.5, (50, 6, 2))
    sx, sy = rng.uniform(0.3, 1.5, (2, 50, 6))
    rho = rng.uniform(-0.5, 0.5, (50, 6))
    c = np.stack([sx * sx, rho * sx * sy, sy * sy], -1)
    w = rng.dirichlet(np.ones(6), 50)
    terms = mixture_terms(m, c, w)
    owner = np.repeat(np.arange(50), 6)
    seeds = m.reshape(-1, 2)
    plain = climb(seeds, owner, terms, 1e-10, 20000, accelerate=False)
    fast = climb(seeds, owner, terms, 1e-8, 200, accelerate=True)
    assert plain.converged.all() and fast.converged.all()
    np.testing.assert_allclose(fast.points, plain.points, atol=1e-4)
    np.testing.assert_array_equal(fast.is_mode, plain.is_mode)


def test_mode_masses_are_the_basins_weights():
    m = np.array([[[0.0, 0.0], [0.5, 0.0], [8.0, 0.0]]])
    c = np.array([[cov(1, 1), cov(1, 1), cov(1, 1)]])
    w = np.array([[0.2, 0.3, 0.5]])
    ms = find_modes(m, c, w)
    assert ms.valid[0].sum() == 2
    assert ms.assignment[0, 0] == ms.assignment[0, 1] != ms.assignment[0, 2]
    np.testing.assert_allclose(np.sort(ms.mass[0][ms.valid[0]]), [0.5, 0.5])
    k = ms.assignment[0, 0]
    # moment-matched covariance of the first two components: I + spread of their means
    mean = (0.2 * 0.0 + 0.3 * 0.5) / 0.5
    var_x = 1 + (0.2 * mean**2 + 0.3 * (0.5 - mean) ** 2) / 0.5
    np.testing.assert_allclose(ms.covariances[0, k], [var_x, 0.0, 1.0], atol=1e-12)
    assert ms.dominant[0, k] == 1  # the heavier of the two is more responsible at the mode
