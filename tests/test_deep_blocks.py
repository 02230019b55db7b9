"""The deep learners' building blocks: batched networks, nature's in-set parameterisations, the entropy estimators
of Eq. 23 and Eq. 27, the dynamics model's Eq. 24, the replay buffer and the checkpoint plumbing."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from are_ref import worst_case
from deep.adversary import (
    FIXED_BETA_SHARE,
    categorical_kl,
    entropy_ball,
    gaussian_ball_shift,
    gaussian_shift_kl,
    kl_ball_tilt,
)
from deep.buffer import ReplayBuffer
from deep.common import (
    DivergenceError,
    atomic_torch_save,
    check_finite_losses,
    check_finite_parameters,
    exploration_scale,
    rng_state,
    seed_everything,
    set_rng_state,
)
from deep.dynamics import BehaviourModel, GaussianDynamics
from deep.entropy_estimates import (
    LOG_2PI_E,
    categorical_entropy,
    gaussian_entropy_eq23,
    joint_entropy_mc,
    sample_log_probs,
)
from deep.nets import LoopMLP, StackedMLP, clip_grad_norm_per_member

torch.set_num_threads(1)
PROPERTY = settings(derandomize=True, deadline=None, max_examples=40)


# ------------------------------------------------------------------------------------------------------------------
# networks: batched == per-agent loop


def test_stacked_and_loop_networks_are_the_same_function() -> None:
    in_dims, out_dims = (3, 5, 4), (2, 1, 3)
    torch.manual_seed(0)
    stacked = StackedMLP(in_dims, out_dims, (8, 6), output_activation="tanh")
    torch.manual_seed(0)
    loop = LoopMLP(in_dims, out_dims, (8, 6), output_activation="tanh")
    x = torch.zeros(3, 7, 5)
    for i, d in enumerate(in_dims):
        x[i, :, :d] = torch.randn(7, d)
    # the same seed gives the same initial networks in both modes
    torch.testing.assert_close(stacked(x), loop(x), rtol=1e-6, atol=1e-6)
    for i in range(3):
        torch.testing.assert_close(stacked.forward_member(i, x[i]), loop.forward_member(i, x[i]))
    # padded outputs are zero, and copying weights keeps the equality
    y = stacked(x)
    assert torch.all(y[1, :, 1:] == 0) and torch.all(y[0, :, 2:] == 0)
    torch.manual_seed(5)
    other = LoopMLP(in_dims, out_dims, (8, 6), output_activation="tanh")
    other.copy_from_stacked(stacked)
    torch.testing.assert_close(other(x), stacked(x), rtol=1e-6, atol=1e-6)


def test_per_member_gradient_clipping_matches_per_agent_clipping() -> None:
    torch.manual_seed(1)
    stacked = StackedMLP((4, 4), (2, 2), (5,))
    loop = LoopMLP((4, 4), (2, 2), (5,))
    loop.copy_from_stacked(stacked)
    x = torch.randn(2, 9, 4) * torch.tensor([1.0, 30.0]).view(2, 1, 1)
    for net in (stacked, loop):
        net.zero_grad()
        (net(x) ** 2).sum().backward()
    n_stacked = clip_grad_norm_per_member(stacked, 0.5)
    n_loop = clip_grad_norm_per_member(loop, 0.5)
    torch.testing.assert_close(n_stacked, n_loop, rtol=1e-5, atol=1e-6)
    member = loop.members[1]
    total = torch.sqrt(sum((p.grad**2).sum() for p in member.parameters()))
    assert float(total) == pytest.approx(0.5, rel=1e-4)
    stacked_1 = torch.sqrt(sum((p.grad[1] ** 2).sum() for p in stacked.parameters()))
    assert float(stacked_1) == pytest.approx(0.5, rel=1e-4)
    with pytest.raises(ValueError, match="max_norm"):
        clip_grad_norm_per_member(stacked, 0.0)


def test_network_input_shape_is_checked() -> None:
    net = StackedMLP((3,), (2,), (4,))
    with pytest.raises(ValueError, match="expected input"):
        net(torch.zeros(1, 5, 4))
    with pytest.raises(ValueError, match="positive"):
        StackedMLP((0,), (2,), (4,))


# ------------------------------------------------------------------------------------------------------------------
# nature's sets


@st.composite
def categorical_problems(draw: st.DrawFn) -> tuple[torch.Tensor, torch.Tensor, float]:
    """A nominal distribution (possibly with zeros), adversary scores and a radius."""
    n = draw(st.integers(2, 7))
    logits = torch.tensor(draw(st.lists(st.floats(-6, 6), min_size=n, max_size=n)), dtype=torch.float64)
    nu = torch.softmax(logits, dim=0)
    zeros = draw(st.lists(st.booleans(), min_size=n, max_size=n))
    keep = torch.tensor([not z for z in zeros])
    keep[int(torch.argmax(nu))] = True
    nu = torch.where(keep, nu, torch.zeros_like(nu))
    nu = nu / nu.sum()
    scores = torch.tensor(draw(st.lists(st.floats(-50, 50), min_size=n, max_size=n)), dtype=torch.float32)
    rho = draw(st.sampled_from([0.0, 1e-4, 0.01, 0.1, 0.5, 1.5, 5.0]))
    return nu, scores, rho


@PROPERTY
@given(categorical_problems())
def test_kl_tilt_stays_in_the_ball(problem: tuple[torch.Tensor, torch.Tensor, float]) -> None:
    """Property: for every score vector the tilt q is a distribution on the nominal's support with KL(q ‖ ν) ≤ ρ
    (up to float32 rounding), and it is on the boundary unless the whole tilt path is inside the ball."""
    nu, scores, rho = problem
    log_nu = torch.where(nu > 0, nu.log(), torch.full_like(nu, -math.inf)).float()
    log_q = kl_ball_tilt(log_nu, scores, rho)
    q = log_q.double().exp()
    assert abs(float(q.sum()) - 1.0) < 1e-5
    assert torch.all(q[nu == 0] == 0)
    kl = float(categorical_kl(log_q.double(), log_nu.double()))
    assert kl <= rho + 1e-6
    supp = nu > 0
    z = scores.double()
    top = z[supp].max()
    kl_max = -math.log(float(nu[supp & (z == top)].sum()))  # KL of the limit vertex (β → ∞)
    if rho < kl_max - 1e-3 and float(z[supp].max() - z[supp].min()) > 1e-3:
        assert kl >= rho - 1e-4 * max(rho, 1.0) - 1e-6  # on the boundary


def test_kl_tilt_radius_zero_is_the_nominal_and_gradients_flow() -> None:
    nu = torch.tensor([0.5, 0.3, 0.2])
    scores = torch.tensor([1.0, -2.0, 0.5], requires_grad=True)
    torch.testing.assert_close(kl_ball_tilt(nu.log(), scores, 0.0).exp(), nu)
    q = kl_ball_tilt(nu.log(), scores, 0.3).exp()
    (q * torch.tensor([1.0, 0.0, 0.0])).sum().backward()
    assert scores.grad is not None and torch.all(torch.isfinite(scores.grad)) and scores.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="same shape"):
        kl_ball_tilt(nu.log(), torch.zeros(2), 0.1)


@st.composite
def boundary_problems(draw: st.DrawFn) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, float]:
    """A full-support nominal over n ≥ 3 categories, scores with a spread and a costs vector, and a radius below
    the KL of every vertex (logits in [−1, 1] keep ν_max ≤ 0.79, so every vertex is ≥ 0.23 away): the tilt is on
    the boundary, where β = β(z)."""
    n = draw(st.integers(3, 6))
    nu = torch.softmax(torch.tensor(draw(st.lists(st.floats(-1, 1), min_size=n, max_size=n)), dtype=torch.float64), 0)
    z = torch.tensor(draw(st.lists(st.floats(-2, 2), min_size=n, max_size=n)), dtype=torch.float64)
    z[0], z[1] = 1.0, -1.0  # a spread of at least 2
    c = torch.tensor(draw(st.lists(st.floats(-3, 3), min_size=n, max_size=n)), dtype=torch.float64)
    rho = draw(st.sampled_from([0.02, 0.05, 0.1, 0.2]))
    return nu, z, c, rho


def _tilt_objective(nu: torch.Tensor, z: torch.Tensor, c: torch.Tensor, rho: float, share: float) -> torch.Tensor:
    return (kl_ball_tilt(nu.log(), z, rho, fixed_beta_share=share).exp() * c).sum()


@PROPERTY
@given(boundary_problems())
def test_kl_tilt_gradient_is_the_implicit_derivative(problem: tuple) -> None:
    """Property: with ``fixed_beta_share=0`` the gradient of c·q(z) is the derivative of the constrained map (β
    re-solved at every z), checked against central finite differences (h = 1e-3; the monotone search resolves
    t = β·span to 4e-7, so the differences carry ~1e-4 of noise); the default gradient is (1 − λ) of it plus λ of
    the fixed-β gradient (``fixed_beta_share=1``), and the forward value does not depend on the share."""
    nu, z0, c, rho = problem
    grads = {}
    for share in (0.0, FIXED_BETA_SHARE, 1.0):
        z = z0.clone().requires_grad_(True)
        f = _tilt_objective(nu, z, c, rho, share)
        grads[share] = torch.autograd.grad(f, z)[0]
        assert float(f.detach()) == pytest.approx(float(_tilt_objective(nu, z0, c, rho, 1.0)), abs=1e-12)
    h = 1e-3
    eye = torch.eye(len(z0), dtype=torch.float64)
    with torch.no_grad():
        fd = torch.stack([(_tilt_objective(nu, z0 + h * e, c, rho, 0.0) - _tilt_objective(nu, z0 - h * e, c, rho, 0.0))
                          / (2 * h) for e in eye])
    torch.testing.assert_close(grads[0.0], fd, atol=2e-3, rtol=1e-2)
    mixed = (1 - FIXED_BETA_SHARE) * grads[0.0] + FIXED_BETA_SHARE * grads[1.0]
    torch.testing.assert_close(grads[FIXED_BETA_SHARE], mixed, atol=1e-9, rtol=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kl_tilt_gradient_descends_to_the_exact_worst_case(seed: int) -> None:
    """Property: Adam on the scores with the tilt's gradient reaches min_{KL(q ‖ ν) ≤ ρ} c·q (are_ref.worst_case)
    within 1e-3 of the cost range on four categories; the fixed-β gradient alone (``fixed_beta_share=1``) stalls
    more than 1.5e-3 away on the same problems (its stationary directions are not the worst case), so the check can
    fail."""
    gen = torch.Generator().manual_seed(seed)
    nu = torch.softmax(torch.randn(4, dtype=torch.float64, generator=gen), 0)
    c = torch.randn(4, dtype=torch.float64, generator=gen)
    z0 = 0.1 * torch.randn(4, dtype=torch.float64, generator=gen)
    exact = float(worst_case(c.numpy(), nu.numpy(), 0.1, "kl").value)
    span = float(c.max() - c.min())
    gaps = {}
    for share in (FIXED_BETA_SHARE, 1.0):
        z = torch.nn.Parameter(z0.clone())
        opt = torch.optim.Adam([z], lr=1e-2)
        for _ in range(600):
            opt.zero_grad()
            _tilt_objective(nu, z, c, 0.1, share).backward()
            opt.step()
        gaps[share] = (float(_tilt_objective(nu, z.detach(), c, 0.1, share)) - exact) / span
    assert -1e-6 <= gaps[FIXED_BETA_SHARE] <= 1e-3, gaps
    assert gaps[1.0] > 1.5e-3, gaps


@PROPERTY
@given(categorical_problems(), st.floats(0.01, 100.0), st.floats(-10.0, 10.0))
def test_kl_tilt_is_invariant_to_the_scale_of_the_scores(problem: tuple, scale: float, shift: float) -> None:
    """Property: the tilt depends on the scores only through their direction — q(a·z + b) = q(z) for a > 0 — so a
    penalty on the scores' scale (AREACConfig.score_penalty) changes no perturbation."""
    nu, scores, rho = problem
    log_nu = torch.where(nu > 0, nu.log(), torch.full_like(nu, -math.inf))
    z = scores.double()
    q1 = kl_ball_tilt(log_nu, z, rho).exp()
    q2 = kl_ball_tilt(log_nu, scale * z + shift, rho).exp()
    torch.testing.assert_close(q1, q2, atol=1e-6, rtol=0)


@PROPERTY
@given(categorical_problems(), st.lists(st.floats(-3, 3), min_size=7, max_size=7))
def test_kl_tilt_gradient_is_finite_with_zero_mass_categories(problem: tuple, costs: list[float]) -> None:
    """Property: with gradients on, the value is the no-gradient value (−inf off the support, finite on it) and the
    gradient of c·q is finite everywhere — also for nominals with zero-mass categories (padding, impossible next
    states) and saturated tilts."""
    nu, scores, rho = problem
    log_nu = torch.where(nu > 0, nu.log(), torch.full_like(nu, -math.inf)).float()
    z = scores.clone().requires_grad_(True)
    log_q = kl_ball_tilt(log_nu, z, rho)
    torch.testing.assert_close(log_q.detach(), kl_ball_tilt(log_nu, scores, rho))
    c = torch.tensor(costs[: len(nu)], dtype=torch.float32)
    (grad,) = torch.autograd.grad((log_q.exp() * c).sum(), z)
    assert torch.all(torch.isfinite(grad)), grad


def test_kl_tilt_two_categories_still_turn() -> None:
    """Property: on two categories the constrained map depends only on sign(z₁ − z₀), so the implicit gradient is
    zero; the default gradient keeps the fixed-β share, which points the scores toward the cheaper category."""
    nu = torch.tensor([0.5, 0.5], dtype=torch.float64)
    c = torch.tensor([1.0, -1.0], dtype=torch.float64)
    z = torch.tensor([0.3, -0.3], dtype=torch.float64, requires_grad=True)  # tilted toward the costly category
    g0 = torch.autograd.grad(_tilt_objective(nu, z, c, 0.3, 0.0), z)[0]
    g = torch.autograd.grad(_tilt_objective(nu, z, c, 0.3, FIXED_BETA_SHARE), z)[0]
    assert float(g0.abs().max()) < 1e-12
    assert float(g[0]) > 0 > float(g[1])  # descent lowers z₀, raises z₁: toward the cheaper category 1
    # saturated tilts (t = β·span > 3): on the boundary near a vertex, and with the vertex inside the ball (t = 60)
    for nominal, rho in (([0.9, 0.1], 0.1), ([0.95, 0.05], 0.1)):
        nu_s = torch.tensor(nominal, dtype=torch.float32)
        z_s = torch.tensor([0.07, -0.3], requires_grad=True)
        q_s = kl_ball_tilt(nu_s.log(), z_s, rho).exp()
        assert float(q_s[0].detach()) > 0.99
        g_s = torch.autograd.grad((q_s * torch.tensor([-5.0, -7.9])).sum(), z_s)[0]
        assert float(g_s[0]) > 0 > float(g_s[1]), (nominal, g_s)
    with pytest.raises(ValueError, match="fixed_beta_share"):
        kl_ball_tilt(nu.log(), z, 0.3, fixed_beta_share=1.5)


def test_entropy_ball_is_the_entropy_set_of_eq8() -> None:
    """The entropy set {H(ν) − H(q) ≤ ρ} as the KL ball around the uniform of radius ρ + log n − H(ν)."""
    nu = torch.tensor([[0.7, 0.2, 0.1]], dtype=torch.float64)
    h = categorical_entropy(nu.log())
    log_u, r = entropy_ball(h, 0.2, torch.ones_like(nu, dtype=torch.bool))
    q = kl_ball_tilt(log_u, torch.tensor([[3.0, -1.0, 0.0]], dtype=torch.float64), r).exp()
    gap = float(h - categorical_entropy(q.log()))
    assert gap == pytest.approx(0.2, abs=1e-6)


@st.composite
def gaussian_problems(draw: st.DrawFn) -> tuple[torch.Tensor, torch.Tensor, float]:
    d = draw(st.integers(1, 6))
    raw = torch.tensor(draw(st.lists(st.floats(-1e3, 1e3), min_size=d, max_size=d)))
    sigma = torch.tensor(draw(st.lists(st.floats(1e-3, 10.0), min_size=d, max_size=d)))
    rho = draw(st.sampled_from([0.0, 0.1, 0.5, 1.5, 4.0]))
    return raw, sigma, rho


@PROPERTY
@given(gaussian_problems())
def test_gaussian_shift_stays_in_the_kl_ball(problem: tuple[torch.Tensor, torch.Tensor, float]) -> None:
    """Property: ½‖δ/σ‖² = KL(N(μ+δ, σ²) ‖ N(μ, σ²)) ≤ ρ for every raw output (‖δ/σ‖ ≤ √(2ρ))."""
    raw, sigma, rho = problem
    delta = gaussian_ball_shift(raw, sigma, rho)
    assert float(gaussian_shift_kl(delta, sigma)) <= rho * (1 + 1e-6) + 1e-12
    assert float(torch.linalg.norm(delta / sigma)) <= math.sqrt(2 * rho) * (1 + 1e-6) + 1e-12


def test_gaussian_shift_masks_padding_and_reaches_the_interior() -> None:
    raw = torch.tensor([[0.3, -0.2, 9.0]])
    mask = torch.tensor([True, True, False])
    delta = gaussian_ball_shift(raw, torch.ones(3), 0.5, mask)
    assert float(delta[0, 2]) == 0.0
    norm = float(torch.linalg.norm(delta))
    expected = math.tanh(math.hypot(0.3, 0.2))  # √(2·0.5) = 1
    assert norm == pytest.approx(expected, rel=1e-5)
    with pytest.raises(ValueError, match="rho"):
        gaussian_ball_shift(raw, torch.ones(3), -0.1)


# ------------------------------------------------------------------------------------------------------------------
# entropies (Eq. 23, Eq. 27) and the probabilistic models (Eq. 24)


def test_eq23_is_the_gaussian_entropy() -> None:
    logvar = torch.tensor([[0.0, math.log(4.0)]])
    expected = 0.5 * (2 * LOG_2PI_E + math.log(4.0))
    assert float(gaussian_entropy_eq23(logvar)) == pytest.approx(expected)
    assert float(gaussian_entropy_eq23(logvar, torch.tensor([True, False]))) == pytest.approx(0.5 * LOG_2PI_E)


def test_eq27_monte_carlo_converges_to_the_exact_joint_entropy() -> None:
    """The MC estimate of Eq. 27 is within 5 standard errors of Σ_i H(π_i) (the factorised joint entropy)."""
    gen = torch.Generator().manual_seed(3)
    logits = torch.tensor([[[2.0, 0.0, -1.0]], [[0.0, 0.0, -math.inf]]])  # (n=2, B=1, A=3)
    exact = float(categorical_entropy(logits).sum())
    k = 20_000
    lp = sample_log_probs(logits=logits, k=k, generator=gen)
    est = float(joint_entropy_mc(lp)[0])
    se = float((-lp.sum(dim=1)[:, 0]).std()) / math.sqrt(k)
    assert abs(est - exact) < 5 * se
    per = joint_entropy_mc(lp, torch.eye(2))[:, 0]
    assert float(per[1]) == pytest.approx(math.log(2), abs=5 * se)
    mean = torch.zeros(2, 1, 2)
    logvar = torch.tensor([[[0.0, math.log(9.0)]], [[0.5, 0.0]]])
    mask = torch.tensor([[True, True], [True, False]])
    lpg = sample_log_probs(mean=mean, logvar=logvar, mask=mask, k=k, generator=gen)
    exact_g = float(gaussian_entropy_eq23(logvar[0]) + gaussian_entropy_eq23(logvar[1], mask[1]))
    se_g = float((-lpg.sum(dim=1)[:, 0]).std()) / math.sqrt(k)
    assert abs(float(joint_entropy_mc(lpg)[0]) - exact_g) < 5 * se_g


def test_eq24_negative_log_likelihood_by_hand() -> None:
    torch.manual_seed(0)
    model = GaussianDynamics(2, 1, (4,))
    s, a, s2 = torch.randn(5, 2), torch.randn(5, 1), torch.randn(5, 2)
    mean, logvar = model(s, a)
    sigma = torch.exp(0.5 * logvar)
    by_hand = ((s2 - mean) ** 2 / (2 * sigma**2) + torch.log(sigma)).sum(dim=1).mean()
    torch.testing.assert_close(model.nll(s, a, s2), by_hand)
    assert torch.all(logvar >= model.logvar_min - 1e-6) and torch.all(logvar <= model.logvar_max + 1e-6)
    torch.testing.assert_close(model.entropy(s, a), gaussian_entropy_eq23(logvar))


def test_behaviour_model_fits_executed_actions() -> None:
    torch.manual_seed(0)
    model = BehaviourModel((3, 3), (2, 3), True, (8,))
    obs = torch.zeros(2, 64, 3)
    actions = torch.zeros(2, 64, 3)
    actions[0, :, 0] = 1.0
    actions[1, :, 2] = 1.0
    opt = torch.optim.Adam(model.parameters(), lr=0.05)
    for _ in range(200):
        opt.zero_grad()
        model.nll(obs, actions).backward()
        opt.step()
    with torch.no_grad():
        p = torch.softmax(model.logits(obs), dim=-1)
    assert float(p[0, 0, 0]) > 0.95 and float(p[1, 0, 2]) > 0.95 and float(p[0, 0, 2]) == 0.0


# ------------------------------------------------------------------------------------------------------------------
# buffer and plumbing


def _buffer() -> ReplayBuffer:
    return ReplayBuffer(3, n_agents=2, obs_max=2, act_max=1, state_dim=2, delta_dim=1, row_dim=0)


def _fields(v: float) -> dict[str, np.ndarray]:
    return {"obs": np.full((2, 2), v), "state": np.full(2, v), "actions": np.full((2, 1), v),
            "behaviour": np.ones(2), "delta": np.zeros(1), "rewards": np.full(2, v), "next_obs": np.full((2, 2), v),
            "next_state": np.full(2, v), "terminated": np.zeros(()), "row": np.zeros(0)}


def test_buffer_ring_sampling_and_round_trip() -> None:
    buf = _buffer()
    for v in range(5):
        buf.add(**_fields(float(v)))
    assert len(buf) == 3 and sorted(buf.all().rewards[:, 0].tolist()) == [2.0, 3.0, 4.0]
    batch = buf.sample(8, np.random.default_rng(0))
    assert batch.obs.shape == (8, 2, 2)
    other = _buffer()
    other.load_state_dict(buf.state_dict())
    np.testing.assert_array_equal(other.all().state, buf.all().state)
    with pytest.raises(ValueError, match="shape"):
        buf.add(**{**_fields(0.0), "obs": np.zeros(3)})
    with pytest.raises(ValueError, match="missing"):
        buf.add(obs=np.zeros((2, 2)))


def test_divergence_checks_name_the_network_and_step() -> None:
    with pytest.raises(DivergenceError, match=r"losses/critic_1 at step 12"):
        check_finite_losses({"losses/critic_0": 1.0, "losses/critic_1": float("nan")}, 12)
    net = StackedMLP((2,), (1,), (3,))
    check_finite_parameters({"critic": net}, 3)
    with torch.no_grad():
        net.weights[0][0, 0, 0] = float("inf")
    with pytest.raises(DivergenceError, match=r"divergence in critic at step 7") as info:
        check_finite_parameters({"critic": net}, 7)
    assert info.value.network == "critic" and info.value.step == 7


def test_rng_state_round_trip_and_atomic_save(tmp_path: object) -> None:
    from pathlib import Path

    seed_everything(4)
    state = rng_state()
    a = (np.random.rand(), torch.rand(1).item())  # noqa: NPY002 — the global generator is what is saved
    set_rng_state(state)
    b = (np.random.rand(), torch.rand(1).item())  # noqa: NPY002
    assert a == b
    path = Path(str(tmp_path)) / "x.pt"
    atomic_torch_save({"v": 1}, path)
    assert torch.load(path)["v"] == 1 and not list(path.parent.glob(".*tmp"))
    assert exploration_scale(0, 1.0, 0.1, 100.0) == 1.0
    assert exploration_scale(10**6, 1.0, 0.1, 100.0) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="decay"):
        exploration_scale(0, 1.0, 0.1, 0.0)


# ------------------------------------------------------------------------------------------------------------------
# the torch twin of the set families (deep.adversary.TorchFamily)


@pytest.mark.parametrize("name", ["kl", "entropy"])
@given(seed=st.integers(0, 10_000), n=st.integers(2, 6), rho=st.floats(0.0, 2.0))
@settings(max_examples=25, deadline=None)
def test_each_twin_is_the_numpy_reduction(name: str, seed: int, n: int, rho: float) -> None:
    """The twin's (log m, r) is :meth:`are_ref.sets.SetFamily.kl_ball` of the same nominal (zeros included)."""
    from are_ref.sets import get_family
    from deep.adversary import torch_family

    rng = np.random.default_rng(seed)
    nu = rng.dirichlet(np.ones(n), size=4)
    nu[0, 0] = 0.0
    nu[0] /= nu[0].sum()
    base, radius = get_family(name).kl_ball(nu, rho)
    log_nu = torch.as_tensor(np.log(np.where(nu > 0, nu, 1.0)) + np.where(nu > 0, 0.0, -np.inf))
    log_m, r = torch_family(name).kl_ball(log_nu, rho, torch.ones(4, n, dtype=torch.bool))
    np.testing.assert_allclose(log_m.exp().numpy(), np.broadcast_to(base, nu.shape), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(r.numpy(), radius, rtol=1e-10, atol=1e-12)


def test_a_twin_asks_for_the_entropy_only_when_its_family_needs_it() -> None:
    """kl never calls the (costly, sampled) entropy estimate; entropy sizes its ball from the estimate it is given."""
    from deep.adversary import torch_family

    log_nu = torch.log(torch.tensor([[0.5, 0.3, 0.2]]))
    valid = torch.ones(1, 3, dtype=torch.bool)

    def never() -> torch.Tensor:
        raise AssertionError("the kl ball does not need H(ν)")

    torch_family("kl").kl_ball(log_nu, 0.1, valid, entropy=never)
    _, r = torch_family("entropy").kl_ball(log_nu, 0.1, valid, entropy=lambda: torch.tensor([0.9]))
    assert r.item() == pytest.approx(0.1 + math.log(3) - 0.9)


def test_unknown_families_are_refused_naming_the_valid_ones() -> None:
    from deep.adversary import torch_family
    from deep.config import RobustConfig

    with pytest.raises(ValueError, match="unknown uncertainty family 'tv'"):
        torch_family("tv")
    with pytest.raises(ValueError, match="family must be one of 'kl', 'entropy'"):
        RobustConfig(family="tv")
    with pytest.raises(ValueError, match="rho_env must be finite"):
        RobustConfig(rho_env=math.inf)


def test_a_new_family_needs_the_core_family_and_its_twin_only() -> None:
    """A toy family (the KL ball of half the radius) registered in are_ref.sets and in deep.adversary — nothing else
    — is accepted by the learners' config, and nature's next-state perturbation stays inside its ball."""
    from are_ref import games
    from are_ref.sets import KLFamily, register_family, unregister_family
    from deep.adversary import TorchFamily, register_torch_family, torch_families, unregister_torch_family
    from deep.algorithms import make_learner
    from deep.envs.tabular import TabularEnv

    class HalfKL(KLFamily):
        name = "half_kl"

        def kl_ball(self, nominal: np.ndarray, rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[override]
            base, r = super().kl_ball(nominal, rho)
            return base, 0.5 * r

        def env_ball(self, rows: np.ndarray, rho: float) -> tuple[np.ndarray, np.ndarray]:
            return rows, np.full(rows.shape[0], 0.5 * float(rho))

    def half_ball(log_nu: torch.Tensor, rho: float, valid: torch.Tensor, entropy: object) -> tuple[torch.Tensor,
                                                                                                   torch.Tensor]:
        return log_nu, torch.full(log_nu.shape[:-1], 0.5 * rho, dtype=log_nu.dtype)

    register_family(HalfKL())
    register_torch_family(TorchFamily("half_kl", half_ball))
    try:
        assert "half_kl" in torch_families()
        env = TabularEnv(games.make("pursuit", width=2, height=2))
        agent = make_learner("are_ac", env.spec, {"family": "half_kl", "rho_env": 0.4, "rho_int": 0.4,
                                                   "actor_hidden": (8,), "critic_hidden": (8,),
                                                   "adversary_hidden": (8,), "dynamics_hidden": (8,),
                                                   "behaviour_hidden": (8,), "batch_size": 8, "buffer_size": 64})
        rows = torch.as_tensor(np.array(env.game.transitions).reshape(-1, env.game.n_states), dtype=torch.float32)
        raw = torch.randn(agent.n, rows.shape[0], agent.nature_env_dim(), generator=torch.Generator().manual_seed(0))
        p_bar = agent.next_state_tilt(raw * 5.0, rows).double()
        log_p = p_bar.clamp_min(1e-300).log()
        kl = categorical_kl(log_p, rows.double().clamp_min(1e-300).log().unsqueeze(0).expand_as(log_p))
        assert float(kl.max()) <= 0.2 + 1e-6
        assert float(kl.max()) > 0.1  # the ball's boundary is reached, not the full radius 0.4
    finally:
        unregister_torch_family("half_kl")
        unregister_family("half_kl")


def test_eq17_ratio_stores_the_intended_actions_probability_when_noise_replaced_it() -> None:
    """NoisyEnv may execute another action than the one the behaviour policy drew: the critic sees the executed one,
    Eq. 17's ratio needs the probability of the intended one (the draw the policy made), and the actor step
    differentiates log π at the intended action."""
    from deep.algorithms import make_learner
    from deep.envs.base import StepResult
    from deep.envs.registry import make_env
    from deep.records import Decision

    env = make_env("tabular:two_state", noise=None, seed=0)
    learner = make_learner("maddpg", env.spec, {"batch_size": 2, "learning_starts": 2}, seed=0)
    obs = env.reset(seed=0)
    state = env.state()
    behaviour = np.array([[0.7, 0.3], [0.2, 0.8]])
    encoded = np.zeros((2, 2), dtype=np.float32)
    encoded[[0, 1], [0, 1]] = 1.0
    decision = Decision([0, 1], encoded, behaviour, np.zeros(learner.delta_dim, dtype=np.float32))
    stepped = env.step([1, 0])
    info = {**stepped.info, "executed_actions": [1, 0], "intended_actions": [0, 1]}
    result = StepResult(stepped.obs, stepped.rewards, stepped.terminated, stepped.truncated, info)
    fields = learner.encode_transition(obs, state, decision, result, env.state())
    assert np.array_equal(fields["actions"], np.array([[0, 1], [1, 0]], dtype=np.float32))  # the critic: executed
    assert np.allclose(fields["behaviour"], [0.7, 0.8])  # the ratio: π + δ of the intended actions
    assert np.array_equal(fields["intended"], [0, 1])
    learner.buffer.add(**fields)
    batch = learner.tensor_batch(learner.buffer.all())
    assert batch.intended is not None and batch.intended[:, 0].tolist() == [0, 1]


def test_m3ddpg_uses_the_public_trainers_two_epsilons() -> None:
    """github.com/dadadidodi/m3ddpg (maddpg/trainer/maddpg.py): the actor's perturbation of agent j has norm
    adv_eps = 1e-3 when j is on the other team and adv_eps_s = 1e-5 when j is a teammate; the critic target uses
    adv_eps for every other agent."""
    from deep.algorithms import make_learner
    from deep.envs.registry import make_env
    from deep.m3ddpg import M3DDPG

    env = make_env("simple_tag", noise=None, seed=0)
    learner = make_learner("m3ddpg", env.spec, {"num_adversaries": 1, "actor_hidden": (8,),
                                                "critic_hidden": (8,)}, seed=0)
    assert isinstance(learner, M3DDPG)
    rates = learner.epsilon_rates(target=False)
    assert rates[0, 1:].tolist() == pytest.approx([1e-3] * 3)  # the adversary against the good agents
    assert rates[1, 0] == pytest.approx(1e-3) and rates[1, 2:].tolist() == pytest.approx([1e-5] * 2)
    assert torch.all(rates.diagonal() == 0)
    target = learner.epsilon_rates(target=True)
    assert torch.allclose(target + torch.eye(4) * 1e-3, torch.full((4, 4), 1e-3))
    # the perturbation really has those norms, per other agent
    x = torch.randn(4, 5, learner.S, generator=torch.Generator().manual_seed(0))
    joint = torch.zeros(4, 5, learner.F)  # at 0 the float32 difference keeps the 1e-5 sizes exact
    moved = learner.adversarial_joint(learner.critic, x, joint) - joint
    for j in range(4):
        sl = slice(int(learner._offsets[j]), int(learner._offsets[j + 1]))
        norms = moved[:, :, sl].norm(dim=-1)  # (N, M)
        expected = rates[:, j].unsqueeze(1).expand(4, 5)
        assert torch.all(norms[j] == 0)  # agent j's own action is not perturbed in its own critic
        flat = norms == 0  # elsewhere: a critic whose gradient in a_j vanishes (dead ReLUs) moves nothing
        assert flat.float().mean() < 0.25 + 0.2
        assert torch.allclose(norms[~flat], expected[~flat], rtol=1e-3, atol=1e-9)
