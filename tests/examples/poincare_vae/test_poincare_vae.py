"""examples/poincare_vae: the hierarchy, the gyroplane layer, the ELBO pieces (KL against its closed form, the
importance-sampled log-likelihood against quadrature of the marginal) and the quick mode's files."""

import json
import math
import sys
from pathlib import Path

import geoopt
import numpy as np
import pytest
import torch

EXAMPLE = Path(__file__).resolve().parents[3] / "examples" / "poincare_vae"
sys.path.insert(0, str(EXAMPLE))

from poincare_vae.data import HierarchyConfig, make_hierarchy  # noqa: E402
from poincare_vae.model import LATENTS, VAE, GyroplaneLayer  # noqa: E402
from poincare_vae.report import PRESETS  # noqa: E402
from poincare_vae.train import TrainConfig, train_vae  # noqa: E402

from hypgeo import poincare  # noqa: E402
from hypgeo.nn import HypMLR  # noqa: E402


def test_hierarchy_is_a_balanced_tree_with_shrinking_offsets_and_fresh_test_noise():
    cfg = HierarchyConfig(branching=3, depth=3, dim=40, train_per_node=2, test_per_node=1)
    h = make_hierarchy(cfg)
    assert len(h.parent) == 1 + 3 + 9 + 27 and h.depth.max() == 3
    assert (h.parent[1:] < np.arange(1, len(h.parent))).all()
    assert np.bincount(h.parent[1:]).max() == 3 and (h.depth[1:] == h.depth[h.parent[1:]] + 1).all()
    step = np.linalg.norm(h.nodes[1:] - h.nodes[h.parent[1:]], axis=1) / math.sqrt(cfg.dim)
    for k in (1, 2, 3):  # per-coordinate offset std ~ 0.7^(k-1)
        assert step[h.depth[1:] == k].mean() == pytest.approx(0.7 ** (k - 1), rel=0.2)
    assert h.x_train.shape == (40 * 2, 40) and h.x_test.shape == (40, 40)
    noise = (h.x_test - torch.as_tensor(h.nodes[h.node_test.numpy()], dtype=torch.float32)).std()
    assert float(noise) == pytest.approx(cfg.noise_std, rel=0.05)
    assert not torch.equal(h.x_test, h.x_train[::2])


def test_gyroplane_layer_equals_hypmlr_with_the_same_planes():
    torch.manual_seed(0)
    layer = GyroplaneLayer(3, 5, c=0.7).double()
    with torch.no_grad():
        layer.points.copy_(poincare.expmap0(0.5 * torch.randn(5, 3, dtype=torch.float64), c=0.7))
    mlr = HypMLR(3, 5, c=0.7).double()
    with torch.no_grad():  # HypMLR's plane: p = expmap0(offset), a = transp0(p, normal)
        mlr.offset.copy_(poincare.logmap0(layer.points, c=0.7))
        mlr.normal.copy_(layer.normals / (1 - 0.7 * layer.points.square().sum(-1, keepdim=True)))
    z = poincare.expmap0(torch.randn(4, 6, 3, dtype=torch.float64), c=0.7)
    torch.testing.assert_close(layer(z), mlr(z))
    assert isinstance(layer.points, geoopt.ManifoldParameter)


def test_gyroplane_points_stay_on_the_ball_under_riemannian_adam():
    torch.manual_seed(1)
    layer = GyroplaneLayer(2, 8)
    opt = geoopt.optim.RiemannianAdam(layer.parameters(), lr=0.5)
    z = poincare.expmap0(torch.randn(32, 2))
    for _ in range(30):
        opt.zero_grad()
        (-layer(z).square().mean()).backward()
        opt.step()
    assert layer.points.grad is not None
    assert (layer.points.detach().double().norm(dim=-1) < 1).all()
    assert float(layer.points.detach().norm(dim=-1).max()) > 0.5  # they did move


def _vae_with_posterior(latent, mu, sigma, c=1.0):
    """A VAE whose encoder ignores x and returns the posterior (mu, sigma) (tangent mu for the ball)."""
    model = VAE(6, 2, 8, latent, c=c).double()
    last = model.encoder[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.cat([mu, torch.log(torch.expm1(sigma - 1e-4))]))
    return model


def test_wrapped_normal_kl_at_the_origin_matches_the_gaussian_closed_form():
    # Posterior WN(0, sigma) and prior WN(0, 1) share the Jacobian term (it depends on d(0, z) only), so the KL is
    # the Gaussian one: sum(-log sigma + (sigma^2 - 1) / 2). The example's Monte-Carlo KL must find it.
    torch.manual_seed(2)
    sigma = torch.tensor([0.3, 0.8], dtype=torch.float64)
    model = _vae_with_posterior("poincare", torch.zeros(2, dtype=torch.float64), sigma, c=0.5)
    with torch.no_grad():
        _, log_p, log_q = model.terms(torch.zeros(1, 6, dtype=torch.float64), k=200_000)
    kl = log_q - log_p
    exact = float((-torch.log(sigma) + 0.5 * (sigma.square() - 1)).sum())
    stderr = float(kl.std()) / math.sqrt(kl.numel())
    assert float(kl.mean()) == pytest.approx(exact, abs=4 * stderr)
    assert stderr < 0.01 * exact


def test_gaussian_latent_kl_matches_torch_closed_form():
    torch.manual_seed(3)
    mu, sigma = torch.tensor([0.7, -1.2], dtype=torch.float64), torch.tensor([0.4, 1.5], dtype=torch.float64)
    model = _vae_with_posterior("euclidean", mu, sigma)
    x = torch.zeros(1, 6, dtype=torch.float64)
    with torch.no_grad():
        _, log_p, log_q = model.terms(x, k=200_000)
    kl = log_q - log_p
    with torch.no_grad():
        exact = float(torch.distributions.kl_divergence(model.posterior(x), model.prior()))
    assert float(kl.mean()) == pytest.approx(exact, abs=4 * float(kl.std()) / math.sqrt(kl.numel()))


def _marginal_by_quadrature(model, x, half_width=7.0, n=701):
    r"""``log p(x) = log \int p(x|z) p(z) dvol(z)`` on a grid of ``v`` in ``[-w, w]^2``: the prior is the law of
    ``z = v`` (Gaussian) or ``z = expmap0(v / lambda_0)`` (wrapped normal at the origin) with ``v ~ N(0, I)``, so
    the integral is ``\int N(v; 0, I) p(x | z(v)) dv``; rectangle rule (the integrand is smooth and negligible at
    the edges)."""
    g = torch.linspace(-half_width, half_width, n, dtype=torch.float64)
    v = torch.stack(torch.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    z = v if model.latent == "euclidean" else poincare.expmap0(v / 2.0, c=model.c)
    log_prior = -0.5 * v.square().sum(-1) - math.log(2 * math.pi)
    with torch.no_grad():
        log_lik = model.log_likelihood(x, z[:, None, :])  # (n^2, B)
    cell = math.log((g[1] - g[0]).item() ** 2)
    return torch.logsumexp(log_lik + log_prior[:, None], dim=0) + cell


@pytest.mark.parametrize("latent", LATENTS)
def test_importance_sampled_likelihood_matches_quadrature_of_the_marginal(latent):
    # log p(x) needs q and p as densities w.r.t. the same measure (the Riemannian volume on the ball): a slip of
    # the measure in either would move the estimate by D log(lambda) ~ 1 nat or more. The quadrature is converged
    # (a grid of 1801^2 on [-9, 9]^2 moves it by 6e-6); the ball's estimate is 0.01 nats low at k = 2e4 and still at
    # k = 2e5 on one datum (rare large importance weights), the Gaussian's within 0.006.
    data = make_hierarchy(HierarchyConfig(depth=3, dim=6, train_per_node=8, test_per_node=1, noise_std=0.5))
    torch.manual_seed(4)
    run = train_vae(data, latent, 0, TrainConfig(hidden=16, steps=150, batch=32, eval_k=4))
    model = run.model.double()
    x = data.x_test[:6].double()
    exact = _marginal_by_quadrature(model, x)
    torch.manual_seed(5)
    with torch.no_grad():
        elbo, iwae = model.scores(x, k=20_000)
    torch.testing.assert_close(iwae, exact, atol=0.02, rtol=0)
    assert (elbo < exact).all()  # the ELBO is a lower bound


def test_bad_arguments_raise_naming_them():
    with pytest.raises(ValueError, match="unknown latent 'lorentz'"):
        VAE(4, latent="lorentz")
    with pytest.raises(ValueError, match="latent_dim must be a positive int, got 0"):
        VAE(4, latent_dim=0)
    with pytest.raises(ValueError, match="curvature c must be > 0"):
        VAE(4, c=-1.0)
    with pytest.raises(ValueError, match="k must be a positive int, got 0"):
        VAE(4).scores(torch.zeros(1, 4), 0)
    with pytest.raises(ValueError, match="depth must be a positive int"):
        HierarchyConfig(depth=0)
    with pytest.raises(ValueError, match="noise_std must be > 0"):
        HierarchyConfig(noise_std=0.0)
    with pytest.raises(ValueError, match="steps must be a positive int"):
        TrainConfig(steps=0)


def test_quick_mode_writes_the_table_the_json_and_the_picture(tmp_path):
    import importlib.util

    # loaded by path under its own name: another example's run.py is also a top-level "run"
    spec = importlib.util.spec_from_file_location("poincare_vae_run", EXAMPLE / "run.py")
    run = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(run)

    assert run.main(["--out", str(tmp_path), "--quick"]) == 0
    payload = json.loads((tmp_path / "results.json").read_text())
    seeds = PRESETS["quick"].seeds
    assert payload["seeds"] == list(seeds) and len(payload["runs"]) == len(LATENTS) * len(seeds)
    table = (tmp_path / "results.md").read_text()
    for latent in LATENTS:
        s = payload["summary"][latent]
        runs = [r["elbo"] for r in payload["runs"] if r["latent"] == latent]
        assert s["elbo_mean"] == pytest.approx(np.mean(runs)) and s["elbo_std"] == pytest.approx(np.std(runs, ddof=1))
        assert all(math.isfinite(r["log_likelihood"]) for r in payload["runs"])
        assert f"| {latent} | {s['elbo_mean']:.2f} +- {s['elbo_std']:.2f} |" in table
    png = (tmp_path / "latents.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_a_run_is_reproducible_from_its_seed():
    data = make_hierarchy(PRESETS["quick"].data)
    config = PRESETS["quick"].train
    for latent in LATENTS:
        a, b = (train_vae(data, latent, 7, config) for _ in range(2))
        assert a.losses == b.losses and (a.elbo, a.log_likelihood) == (b.elbo, b.log_likelihood)
        assert torch.equal(a.test_means, b.test_means)
        assert train_vae(data, latent, 8, config).losses != a.losses
