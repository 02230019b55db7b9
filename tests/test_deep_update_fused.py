"""ARE-AC's fused update round (``AREACConfig.update_impl = "fused"``, the default) against the reference round it
replaces (``"reference"``, the round as first written): from the same learner, buffer and generators, several update
rounds give the same parameters (to float32 rounding) and the same metrics, for every variant (ARE-AC sequential and
rectangular, GUM, EOM, IOM), with discrete actions on a finite game and on discrete MPE, and with continuous actions
on MPE (physical pushes) and MuJoCo; and the row-restricted pieces it uses equal the full computations at the rows.

Because the two rounds are equal to rounding, the learning curve of the fused round is the reference one: this is the
strong form of issue 14's "same learning curve within seed noise"."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest
import torch

from deep.algorithms import LEARNERS, make_learner
from deep.are_ac import AREAC, AREACConfig
from deep.envs.registry import make_env
from deep.train import run_episode

torch.set_num_threads(1)

TINY = {"batch_size": 24, "learning_starts": 24, "update_every": 1_000_000, "buffer_size": 500, "action_samples": 3,
        "rho_int": 0.5, "rho_env": 0.5}
ROUNDS = 4

# (environment, discrete, algorithm, extra config): every structure and ablation, both action kinds
CASES: list[tuple[str, bool | None, str, dict[str, Any]]] = [
    ("tabular:two_state", None, "are_ac", {}),
    ("tabular:two_state", None, "are_ac", {"structure": "rectangular"}),
    ("tabular:two_state", None, "gum", {}),
    ("tabular:two_state", None, "eom", {}),
    ("tabular:two_state", None, "iom", {}),
    ("tabular:two_state", None, "are_ac", {"family": "entropy", "discrete_expectation": "sample"}),
    ("tabular:two_state", None, "are_ac", {"adversary_solver": "exact"}),
    ("simple_spread", True, "are_ac", {}),
    ("simple_spread", True, "are_ac", {"discrete_expectation": "sample", "score_penalty": 0.1}),
    ("simple_spread", False, "are_ac", {}),
    ("simple_spread", False, "are_ac", {"structure": "rectangular"}),
    ("simple_spread", False, "gum", {}),
    ("simple_spread", False, "eom", {}),
    ("simple_spread", False, "iom", {}),
    ("halfcheetah_2x3", False, "are_ac", {}),
]


def _filled(env_name: str, discrete: bool | None, algo: str, extra: dict[str, Any]) -> AREAC:
    """A reference-round learner whose buffer holds three episodes of adversarial rollouts (no updates yet)."""
    env = make_env(env_name, noise="mid", seed=0, discrete=discrete, episode_length=12)
    cls = LEARNERS[algo]
    overrides = {**cls.config_class._tiny_overrides(), **TINY, **extra, "update_impl": "reference"}
    learner = make_learner(algo, env.spec, overrides, seed=3)
    assert isinstance(learner, AREAC)
    learner.set_physical_scale(getattr(env, "noise_scale", None))
    for ep in range(3):
        learner.begin_episode(ep)
        run_episode(env, learner, seed=50 + ep, explore=True)
    env.close()
    assert learner.updates == 0 and len(learner.buffer) >= TINY["batch_size"]
    return learner


def _twin(reference: AREAC) -> AREAC:
    """The same learner (networks, optimisers, buffer, generators) with the fused round."""
    fused = copy.deepcopy(reference)
    fused.config.update_impl = "fused"  # type: ignore[attr-defined]
    fused.torch_gen.set_state(reference.torch_gen.get_state())
    return fused


@pytest.mark.parametrize(("env_name", "discrete", "algo", "extra"), CASES,
                         ids=[f"{e}-{'c' if d is False else 'd'}-{a}-{'-'.join(x) or 'default'}"
                              for e, d, a, x in CASES])
def test_fused_round_equals_reference(env_name: str, discrete: bool | None, algo: str, extra: dict[str, Any]) -> None:
    reference = _filled(env_name, discrete, algo, extra)
    fused = _twin(reference)
    start = {k: [p.detach().clone() for p in v.parameters()] for k, v in reference.networks().items()}
    for k in range(ROUNDS):
        m_ref, m_fused = reference.update(), fused.update()
        assert list(m_ref) == list(m_fused), f"round {k}: the metrics differ in their keys"
        for key, v in m_ref.items():
            assert m_fused[key] == pytest.approx(v, rel=2e-4, abs=2e-5), f"round {k}: {key}"
    moved = 0
    for name, net in reference.networks().items():
        for (pname, p_ref), p_fused in zip(net.named_parameters(), fused.networks()[name].parameters(), strict=True):
            _assert_same_parameter(p_fused.detach(), p_ref.detach(), f"{name}.{pname}", reference.config)
        moved += int(any(not torch.equal(a, b) for a, b in zip(start[name], net.parameters(), strict=True)))
    assert moved >= 4, "the update rounds moved too few networks for the comparison to mean anything"
    # both drew the same random numbers: the generators end in the same state
    assert torch.equal(reference.torch_gen.get_state(), fused.torch_gen.get_state())
    assert reference.np_rng.bit_generator.state == fused.np_rng.bit_generator.state
    if not reference.finite and reference.spec.noise_dim > 0 and reference.environment_on:
        assert "charts/push_advantage" in m_ref, "no physical push entered the comparison"


def _assert_same_parameter(fused: torch.Tensor, ref: torch.Tensor, what: str, cfg: Any) -> None:
    """Equal to float32 rounding, as Adam leaves it: every entry within rtol 1e-4 / atol 2e-6, except that Adam's
    step is about lr · sign(g) while its second moment is young, so an entry whose gradient is itself at rounding
    level (a difference of two nearly equal values, a nearly dead unit) may step differently; at most 0.1 % of the
    entries may, and by no more than the steps' bound 2 · lr · rounds. A wrong gradient moves whole rows."""
    diff = (fused - ref).abs()
    far = diff > 2e-6 + 1e-4 * ref.abs()
    lr = max(cfg.actor_lr, cfg.critic_lr, cfg.adversary_lr, cfg.dynamics_lr)
    assert int(far.sum()) <= max(1, far.numel() // 1000), (
        f"{what}: {int(far.sum())} of {far.numel()} entries differ (max {float(diff.max()):.3g})")
    assert float(diff.max()) <= 2 * lr * ROUNDS, f"{what}: an entry differs by {float(diff.max()):.3g}"


def test_pushes_and_rows_equal_the_full_computation() -> None:
    """The row-restricted value of Eq. 19's score function (each nature's pushed transitions only) and the
    row-restricted interaction perturbation equal the full (N, B) computations at those rows."""
    learner = _filled("simple_spread", False, "are_ac", {})
    batch = learner.tensor_batch(learner.buffer.sample(int(TINY["batch_size"]), np.random.default_rng(0)))
    assert batch.push_agent is not None and bool((batch.push_agent >= 0).any())
    n, b = learner.n, batch.state.shape[0]
    idx = torch.stack([torch.randperm(b, generator=torch.Generator().manual_seed(i))[:7] for i in range(n)])
    with torch.no_grad():
        play = learner.nominal_play(learner.actor_target, batch.next_obs)
        full_joint, _ = learner.interaction_perturbation(
            batch.next_state.unsqueeze(0).expand(n, b, learner.S), play, batch.next_obs)
        rows_joint = learner.interaction_perturbation_rows(batch.next_state[idx], play, batch.next_obs, idx)
        torch.testing.assert_close(rows_joint, full_joint.gather(1, idx.unsqueeze(-1).expand(n, 7, learner.F)))
        full_v = learner.value_at(learner.adv_critic, batch.next_state.unsqueeze(0).expand(n, b, learner.S),
                                  batch.next_obs)
        rows_v = learner.value_at_rows(learner.adv_critic, batch.next_state, batch.next_obs, idx, play)
        torch.testing.assert_close(rows_v, full_v.gather(1, idx), rtol=1e-5, atol=1e-6)
    assert learner.nature is not None
    raw = learner.environment_raw(batch.state, batch.flat, learner.condition(
        torch.zeros(n, b, learner.delta_dim)))
    full, full_stats = learner.physical_push_loss(raw, batch, lambda x, o: learner.value_at(learner.adv_critic, x, o))
    rows, rows_stats = learner.physical_push_loss(
        raw, batch, lambda x, o: learner.value_at(learner.adv_critic, x, o),
        value_rows=lambda s, o, i: learner.value_at_rows(
            learner.adv_critic, s, o, i, learner.nominal_play(learner.actor_target, o)))
    torch.testing.assert_close(rows, full, rtol=1e-5, atol=1e-6)
    assert rows_stats["charts/push_advantage"] == pytest.approx(full_stats["charts/push_advantage"], rel=1e-5,
                                                               abs=1e-7)
    # and the gradients reaching the physical head are the same
    g_full = torch.autograd.grad(full.sum(), raw, retain_graph=True)[0]
    g_rows = torch.autograd.grad(rows.sum(), raw)[0]
    torch.testing.assert_close(g_rows, g_full, rtol=1e-5, atol=1e-7)


def test_update_impl_is_validated() -> None:
    assert AREACConfig().update_impl == "fused"
    with pytest.raises(ValueError, match="update_impl"):
        AREACConfig(update_impl="fast")


@pytest.mark.parametrize("env_name", ["simple_spread", "halfcheetah_2x3"])
def test_interaction_sigma_equals_its_definition(env_name: str) -> None:
    """:meth:`interaction_sigma`'s gather from the behaviour model's log-variance heads equals the definition
    (behaviour model's Gaussian, clamp, to_flat, others_gather, σ = 1 on padding) entry for entry, at one
    observation (acting) and at a batch, after the behaviour model has been fitted a little."""
    learner = _filled(env_name, False, "are_ac", {"sigma_min": 0.05, "sigma_max": 0.3})
    for _ in range(2):
        learner.update()
    batch = learner.tensor_batch(learner.buffer.sample(int(TINY["batch_size"]), np.random.default_rng(1)))
    for obs in (batch.obs, batch.obs[:, :1], batch.next_obs * 3.0):
        assert torch.equal(learner.interaction_sigma(obs), learner._interaction_sigma_reference(obs))
    fixed = _filled(env_name, False, "are_ac", {"interaction_sigma": 0.2})
    assert torch.equal(fixed.interaction_sigma(batch.obs), fixed._interaction_sigma_reference(batch.obs))


def test_a_checkpoint_written_before_update_impl_loads() -> None:
    """A checkpoint whose config predates ``update_impl`` (no such key) resumes into a learner at the default;
    one that names another value is refused, as any config difference is."""
    learner = _filled("tabular:two_state", None, "are_ac", {})
    state = learner.state_dict()
    fresh = make_learner("are_ac", learner.spec, {**dict(state["config"]), "update_impl": "fused"}, seed=3)
    old = {**state, "config": {k: v for k, v in state["config"].items() if k != "update_impl"}}
    fresh.load_state_dict(old)
    assert len(fresh.buffer) == len(learner.buffer)
    with pytest.raises(ValueError, match="update_impl"):
        fresh.load_state_dict(state)  # the reference learner's checkpoint names "reference"
