"""deep.envs.roles: the role table against the environments and mpe2's reward signs, and the metric's arithmetic."""

from __future__ import annotations

import numpy as np
import pytest

from deep.envs import make_env
from deep.envs.roles import (
    ROLE_TABLE,
    TABLE1_COLUMN,
    TABLE1_ENVS,
    evaluation_columns,
    role_returns,
    roles_of,
)


def test_table1_columns_in_the_papers_order() -> None:
    assert TABLE1_ENVS == ("simple_push", "simple_adversary", "simple_tag", "multiwalker")
    assert {ROLE_TABLE[e].metric_role for e in TABLE1_ENVS} == {"adversary", "good", "walkers"}
    assert all(ROLE_TABLE[e].per_step for e in TABLE1_ENVS)
    assert not ROLE_TABLE["simple_spread"].per_step and not ROLE_TABLE["simple_spread"].table1


@pytest.mark.parametrize("env", ["simple_push", "simple_adversary", "simple_tag", "simple_spread"])
def test_roles_cover_every_agent_once_and_name_mpe2s_adversaries(env: str) -> None:
    e = make_env(env, seed=0)
    try:
        table = ROLE_TABLE[env]
        idx = sorted(i for ix in table.roles.values() for i in ix)
        assert idx == list(range(e.spec.n_agents))
        names = e.agent_names  # type: ignore[attr-defined]
        for role, ix in table.roles.items():
            assert all(names[i].startswith("adversary") == (role == "adversary") for i in ix), (role, names)
    finally:
        e.close()


@pytest.mark.parametrize("env", ["simple_push", "simple_adversary", "simple_tag"])
def test_the_metric_role_can_have_table1s_sign_and_the_others_cannot(env: str) -> None:
    """Over random episodes, the sign of every step's reward per role: Keep-Away's adversary and Physical
    Deception's good agents are the only roles with positive rewards; Predator-Prey's good agents the only one
    with negative rewards (mpe2's reward functions, read in the module docstring)."""
    e = make_env(env, seed=3)
    rng = np.random.default_rng(0)
    lo = {role: np.inf for role in ROLE_TABLE[env].roles}
    hi = {role: -np.inf for role in ROLE_TABLE[env].roles}
    try:
        for ep in range(6):
            e.reset(seed=ep)
            done = False
            while not done:
                acts = [rng.uniform(0, 1, d).astype(np.float32) for d in e.spec.action_dims]
                res = e.step(acts)
                for role, ix in ROLE_TABLE[env].roles.items():
                    lo[role] = min(lo[role], float(res.rewards[list(ix)].min()))
                    hi[role] = max(hi[role], float(res.rewards[list(ix)].max()))
                done = res.terminated or res.truncated
    finally:
        e.close()
    metric = ROLE_TABLE[env].metric_role
    if env == "simple_tag":
        assert lo[metric] < 0 and lo["adversary"] >= 0
    else:
        assert hi[metric] > 0
        assert all(hi[r] <= 0 for r in hi if r != metric)


def test_role_returns_arithmetic() -> None:
    returns = np.array([[10.0, -2.0, -4.0, -6.0], [0.0, 0.0, -30.0, 0.0]])  # simple_tag: adversary first
    rr = role_returns("simple_tag", returns, [50, 25])
    assert rr.per_role == {"adversary": 5.0, "good": pytest.approx(-7.0)}
    assert rr.metric == pytest.approx([-4.0 / 50, -10.0 / 25])  # good agents' mean, per step of each episode
    cols = evaluation_columns("simple_tag", returns, [50, 25])
    assert cols[TABLE1_COLUMN] == pytest.approx((-0.08 - 0.4) / 2)
    assert cols[f"{TABLE1_COLUMN}_std"] == pytest.approx(0.16)
    assert cols["eval/return/good"] == pytest.approx(-7.0)
    spread = role_returns("simple_spread", [[-3.0, -6.0, -9.0]], [50])
    assert spread.table1 == pytest.approx(-6.0)  # per episode, mean over the agents
    tab = role_returns("tabular:matching_pennies", [[1.0, -1.0]], [10])
    assert tab.per_role == {"agents": 0.0} and roles_of("tabular:x", 2).roles == {"agents": (0, 1)}


def test_role_returns_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="agents"):
        role_returns("simple_tag", [[1.0, 2.0]], [50])
    with pytest.raises(ValueError, match="lengths"):
        role_returns("simple_push", [[1.0, 2.0]], [0])
    with pytest.raises(ValueError, match="lengths"):
        role_returns("simple_push", [[1.0, 2.0]], [50, 50])
    with pytest.raises(ValueError, match="non-finite"):
        role_returns("simple_push", [[np.nan, 2.0]], [50])
    with pytest.raises(ValueError, match="shape"):
        role_returns("simple_push", np.array([1.0, 2.0]), [50])
    with pytest.raises(ValueError, match="agent count"):
        roles_of("unknown_env")
