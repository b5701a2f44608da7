"""The mixture NLL against scipy's bivariate normal, and its masking and gradients."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from sammp_ext.losses import mixture_nll


def random_mixture(rng: np.random.Generator, lead: tuple[int, ...], M: int) -> np.ndarray:
    """A (*lead, M, 6) mixture with sigmas in [0.2, 3] m and rho in (-0.95, 0.95)."""
    mu = rng.normal(0.0, 3.0, (*lead, M, 2))
    sigma = rng.uniform(0.2, 3.0, (*lead, M, 2))
    rho = rng.uniform(-0.95, 0.95, (*lead, M, 1))
    w = rng.dirichlet(np.ones(M), lead)[..., None]
    return np.concatenate([mu, sigma, rho, w], axis=-1)


def scipy_nll(mixture: np.ndarray, target: np.ndarray, sigma_min: float = 0.0) -> np.ndarray:
    """-log sum_m w_m N(target; mu_m, Sigma_m) entry by entry, with scipy."""
    lead = mixture.shape[:-2]
    out = np.empty(lead)
    for idx in np.ndindex(*lead):
        comps = mixture[idx]
        logs = []
        for mx, my, sx, sy, rho, w in comps:
            sx, sy = max(sx, sigma_min), max(sy, sigma_min)
            cov = [[sx * sx, rho * sx * sy], [rho * sx * sy, sy * sy]]
            logs.append(np.log(w) + multivariate_normal([mx, my], cov).logpdf(target[idx]))
        out[idx] = -logsumexp(logs)
    return out


def test_matches_scipy_on_random_mixtures() -> None:
    rng = np.random.default_rng(0)
    mixture = random_mixture(rng, (3, 4, 5), M=4)
    target = rng.normal(0.0, 4.0, (3, 4, 5, 2))
    got = mixture_nll(torch.from_numpy(mixture), torch.from_numpy(target), reduction="none")
    np.testing.assert_allclose(got.numpy(), scipy_nll(mixture, target), rtol=1e-5, atol=1e-5)


def test_single_component_is_the_paper_formula_by_hand() -> None:
    # sx = 2, sy = 0.5, rho = 0.6, d = (1, -0.5), w = 1:
    # quad = (0.25 + 1 - 2*0.6*0.5*(-1)) / 0.64 = 1.85 / 0.64
    mixture = torch.tensor([[[0.0, 0.0, 2.0, 0.5, 0.6, 1.0]]], dtype=torch.float64)
    target = torch.tensor([[1.0, -0.5]], dtype=torch.float64)
    expected = 0.5 * 1.85 / 0.64 + math.log(2 * math.pi * 2.0 * 0.5 * 0.8)
    got = mixture_nll(mixture, target, reduction="none")
    assert got.shape == (1,)
    assert got.item() == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("rho", [0.999, -0.999, 0.99999])
def test_matches_scipy_near_degenerate_rho(rho: float) -> None:
    rng = np.random.default_rng(1)
    mixture = random_mixture(rng, (20,), M=3)
    mixture[..., 0, 4] = rho
    mixture[..., 1, 4] = -rho
    # Targets near the components, where the density is large and cancellation bites.
    target = mixture[:, 0, :2] + rng.normal(0.0, 0.05, (20, 2))
    got = mixture_nll(
        torch.from_numpy(mixture[:, None]), torch.from_numpy(target[:, None]), reduction="none"
    )
    np.testing.assert_allclose(
        got.numpy()[:, 0], scipy_nll(mixture[:, None], target[:, None])[:, 0], rtol=1e-5, atol=1e-5
    )


def test_sigma_clip() -> None:
    rng = np.random.default_rng(2)
    mixture = random_mixture(rng, (6,), M=2)
    target = mixture[:, 0, :2] + rng.normal(0.0, 0.1, (6, 2))
    near = mixture.copy()
    near[:, :, 2:4] = 0.1001
    got = mixture_nll(torch.from_numpy(near), torch.from_numpy(target), reduction="none")
    np.testing.assert_allclose(got.numpy(), scipy_nll(near, target), rtol=1e-5, atol=1e-5)

    below = mixture.copy()
    below[:, :, 2] = 0.01  # sigma_x below the clip
    below[:, 1, 3] = 1e-5
    got = mixture_nll(torch.from_numpy(below), torch.from_numpy(target), reduction="none")
    np.testing.assert_allclose(
        got.numpy(), scipy_nll(below, target, sigma_min=0.1), rtol=1e-5, atol=1e-5
    )
    at_clip = below.copy()
    at_clip[:, :, 2] = 0.1
    at_clip[:, 1, 3] = 0.1
    same = mixture_nll(torch.from_numpy(at_clip), torch.from_numpy(target), reduction="none")
    np.testing.assert_allclose(got.numpy(), same.numpy(), rtol=0, atol=1e-12)
    # Another clip level is honoured.
    got3 = mixture_nll(
        torch.from_numpy(below), torch.from_numpy(target), sigma_min=0.3, reduction="none"
    )
    np.testing.assert_allclose(
        got3.numpy(), scipy_nll(below, target, sigma_min=0.3), rtol=1e-5, atol=1e-5
    )


def test_mask_and_reductions() -> None:
    rng = np.random.default_rng(3)
    mixture = torch.from_numpy(random_mixture(rng, (2, 3, 4), M=3))
    target = torch.from_numpy(rng.normal(0.0, 2.0, (2, 3, 4, 2)))
    mask = torch.from_numpy(rng.random((2, 3, 4)) < 0.6)
    full = mixture_nll(mixture, target, reduction="none")
    target_nan = target.clone()
    target_nan[~mask] = float("nan")
    masked = mixture_nll(mixture, target_nan, mask, reduction="none")
    assert torch.equal(masked[~mask], torch.zeros(int((~mask).sum()), dtype=torch.float64))
    torch.testing.assert_close(masked[mask], full[mask], rtol=0, atol=0)
    s = full[mask].sum()
    torch.testing.assert_close(mixture_nll(mixture, target_nan, mask, reduction="sum"), s)
    torch.testing.assert_close(
        mixture_nll(mixture, target_nan, mask, reduction="mean"), s / mask.sum()
    )
    torch.testing.assert_close(mixture_nll(mixture, target), full.mean())
    # No valid entry: the mean is 0, not NaN.
    none = torch.zeros_like(mask)
    assert mixture_nll(mixture, target_nan, none).item() == 0.0


def test_masked_nan_target_leaves_gradients_finite() -> None:
    rng = np.random.default_rng(4)
    mixture = torch.from_numpy(random_mixture(rng, (5, 4), M=2)).requires_grad_(True)
    target = torch.from_numpy(rng.normal(0.0, 2.0, (5, 4, 2)))
    mask = torch.ones(5, 4, dtype=torch.bool)
    mask[1, 2:] = False
    target[~mask] = float("nan")
    mixture_nll(mixture, target, mask).backward()
    assert mixture.grad is not None and torch.isfinite(mixture.grad).all()
    # The masked steps get no gradient at all.
    assert torch.all(mixture.grad[1, 2:] == 0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_gradients_finite_in_degenerate_cases(dtype: torch.dtype) -> None:
    # Raw decoder outputs as in the paper's activation: sigma = exp(o/2), rho = tanh(o).
    o = torch.tensor(
        [
            [0.0, 0.0, -30.0, -30.0, 20.0, 0.0],  # tiny sigma (clipped), rho = tanh(20) = 1
            [0.1, 0.0, 0.0, 0.0, -7.6, 50.0],  # rho = -0.9999995, a dominant weight
            [5.0, 5.0, 4.0, -4.0, 3.8, -50.0],  # a weight ~ e^-100
        ],
        dtype=dtype,
    ).requires_grad_(True)
    sigma = torch.exp(o[:, 2:4] / 2)
    rho = torch.tanh(o[:, 4:5])
    w = torch.softmax(o[:, 5], dim=0)[:, None]
    mixture = torch.cat([o[:, :2], sigma, rho, w], dim=-1)[None, None]  # (1, 1, 3, 6)
    target = torch.tensor([[[0.001, -0.002]]], dtype=dtype)
    loss = mixture_nll(mixture, target)
    loss.backward()
    assert torch.isfinite(loss)
    assert o.grad is not None and torch.isfinite(o.grad).all()


def test_gradcheck() -> None:
    rng = np.random.default_rng(5)
    mixture = torch.from_numpy(random_mixture(rng, (2, 3), M=3)).requires_grad_(True)
    target = torch.from_numpy(rng.normal(0.0, 2.0, (2, 3, 2))).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda m, t: mixture_nll(m, t), (mixture, target))


def test_bad_shapes_raise() -> None:
    mixture = torch.zeros(2, 3, 4, 6)
    with pytest.raises(ValueError, match="mixture"):
        mixture_nll(torch.zeros(2, 3, 4, 5), torch.zeros(2, 3, 2))
    with pytest.raises(ValueError, match="target"):
        mixture_nll(mixture, torch.zeros(2, 4, 2))
    with pytest.raises(ValueError, match="mask"):
        mixture_nll(mixture, torch.zeros(2, 3, 2), torch.ones(2, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match="bool"):
        mixture_nll(mixture, torch.zeros(2, 3, 2), torch.ones(2, 3))
    with pytest.raises(ValueError, match="sigma_min"):
        mixture_nll(mixture, torch.zeros(2, 3, 2), sigma_min=0.0)


def test_log_weights_give_the_nll_of_the_weights_and_stay_exact_for_tiny_weights() -> None:
    """Training passes log-weights (``log_softmax`` of the logits): the same NLL as the
    weights, and, where a weight underflows to 0, the true value instead of the clamp's."""
    g = torch.Generator().manual_seed(3)
    mixture = torch.zeros(4, 5, 3, 6)
    mixture[..., :2] = torch.randn(4, 5, 3, 2, generator=g)
    mixture[..., 2:4] = 0.5 + torch.rand(4, 5, 3, 2, generator=g)
    mixture[..., 4] = 0.8 * torch.rand(4, 5, 3, generator=g) - 0.4
    logits = torch.randn(4, 5, 3, generator=g)
    target = torch.randn(4, 5, 2, generator=g)
    weights, logs = mixture.clone(), mixture.clone()
    weights[..., 5], logs[..., 5] = torch.softmax(logits, -1), torch.log_softmax(logits, -1)
    torch.testing.assert_close(
        mixture_nll(logs, target, reduction="none", log_weights=True),
        mixture_nll(weights, target, reduction="none"),
    )
    # one component at the target with a weight of exp(-200): 0 in float32, not in logs
    far = mixture.clone()
    far[..., 0, :2] = target
    far[..., 1:, :2] = target[..., None, :] + 100.0
    far[..., 5] = torch.tensor([-200.0, -1e-30, -1e-30])
    nll = mixture_nll(far, target, reduction="none", log_weights=True)
    sx, sy, rho = far[..., 0, 2], far[..., 0, 3], far[..., 0, 4]
    expected = 200.0 + torch.log(2 * math.pi * sx * sy * torch.sqrt(1 - rho**2))
    torch.testing.assert_close(nll, expected, rtol=1e-5, atol=1e-4)
