"""Tests of are_ref.games: every built-in game builds, golden equilibria hold, generators are seeded."""

from __future__ import annotations

import itertools

import nashpy
import numpy as np
import pytest

from are_ref import games
from are_ref.game import PROB_ATOL, Game

ONE_STATE = ["matching_pennies", "rps", "biased_rps", "coordination"]


def payoff_matrices(game: Game) -> tuple[np.ndarray, np.ndarray]:
    """The row and column players' payoff matrices of a one-state two-player game."""
    assert game.n_states == 1 and game.n_agents == 2
    return game.rewards[0, 0], game.rewards[1, 0]


def assert_equilibrium(game: Game, x: np.ndarray, y: np.ndarray, tol: float = 1e-12) -> None:
    """Nash conditions: every action in a player's support earns the best payoff against the other's mix.

    For fully mixed equilibria this is the indifference condition: each pure action of the row player earns
    the same payoff against y, and each pure action of the column player the same against x.
    """
    a, b = payoff_matrices(game)
    row_payoffs, col_payoffs = a @ y, x @ b
    for mix, payoffs in ((x, row_payoffs), (y, col_payoffs)):
        best = payoffs.max()
        assert np.all(payoffs[mix > 0] >= best - tol), (mix, payoffs)


def nash_equilibria(game: Game) -> list[tuple[np.ndarray, np.ndarray]]:
    """All equilibria of a nondegenerate bimatrix game by support enumeration (nashpy, independently)."""
    a, b = payoff_matrices(game)
    return list(nashpy.Game(a, b).support_enumeration())


# ------------------------------------------------------------------------------------------------------------
# Registry
# ------------------------------------------------------------------------------------------------------------


def test_names_and_registry_description() -> None:
    listed = games.names()
    assert listed == sorted(listed)
    assert {"matching_pennies", "coordination", "rps", "biased_rps", "two_state", "pursuit", "random"} <= set(
        listed
    )
    text = games.describe_registry()
    for name in listed:
        assert any(line.startswith(f"{name}(") for line in text.splitlines()), name
    assert "pursuit(width=3, height=3, slip=0.1, gamma=0.9" in text


@pytest.mark.parametrize("name", games.names())
def test_every_builtin_builds_and_is_valid(name: str) -> None:
    g = games.make(name)
    assert isinstance(g, Game)
    assert g.name.startswith(name)
    sums = g.transitions.sum(axis=-1)
    assert np.all(np.abs(sums - 1.0) <= PROB_ATOL) and np.all(g.transitions >= 0)
    assert abs(g.initial.sum() - 1.0) <= PROB_ATOL
    assert 0.0 <= g.gamma < 1.0
    if name != "random":
        assert g.agent_names is not None and g.action_names is not None and g.state_names is not None
    assert g.describe().startswith("game: ")
    # Rebuilding from the validated arrays gives the same game: nothing was left unvalidated.
    assert Game(g.rewards, g.transitions, g.gamma, g.initial, g.state_names, g.agent_names, g.action_names,
                g.name) == g


def test_unknown_name_lists_the_valid_names() -> None:
    with pytest.raises(ValueError, match=r"unknown game 'chess'; the built-in games are: .*matching_pennies"):
        games.make("chess")


def test_unknown_parameter_lists_the_valid_ones() -> None:
    message = r"game 'rps': unknown parameter\(s\) size; its parameters are: gamma=0\.9"
    with pytest.raises(ValueError, match=message):
        games.make("rps", size=4)
    with pytest.raises(ValueError, match=r"unknown parameter\(s\) seeds.*n_agents=2.*seed=0"):
        games.make("random", seeds=1)


@pytest.mark.parametrize(
    ("name", "params", "message"),
    [
        ("matching_pennies", {"gamma": 1.0}, r"gamma: must be in \[0, 1\)"),
        ("rps", {"gamma": "high"}, r"gamma: must be a finite real number"),
        ("coordination", {"a": 1.0, "b": 2.0}, r"need a > b > 0"),
        ("coordination", {"b": 0.0}, r"need a > b > 0"),
        ("two_state", {"gamma": -0.5}, r"gamma"),
        ("pursuit", {"width": 0}, r"width: must be >= 1"),
        ("pursuit", {"height": 2.5}, r"height: must be an integer"),
        ("pursuit", {"width": 5, "height": 5}, r"at most 16 cells"),
        ("pursuit", {"slip": 1.5}, r"slip: must be a probability"),
        ("pursuit", {"landmarks": [(3, 0)]}, r"landmarks\[0\]\[0\]: must be in \[0, 2\]"),
        ("pursuit", {"landmarks": []}, r"landmarks: need a non-empty sequence"),
        ("pursuit", {"landmarks": [(0, 0, 1)]}, r"landmarks\[0\]: must be a \(row, col\) pair"),
        ("random", {"n_agents": 0}, r"n_agents: must be >= 1"),
        ("random", {"n_states": True}, r"n_states: must be an integer"),
        ("random", {"n_actions": [2, 2, 2]}, r"n_actions: needs one count per agent \(2\)"),
        ("random", {"n_actions": 0}, r"n_actions: must be >= 1"),
        ("random", {"n_actions": "2"}, r"n_actions: must be an integer or a sequence"),
        ("random", {"seed": -1}, r"seed: must be >= 0"),
        ("random", {"seed": 1.5}, r"seed: must be an integer"),
        ("random", {"concentration": 0.0}, r"concentration: must be > 0"),
        ("random", {"reward_scale": -1.0}, r"reward_scale: must be >= 0"),
        ("random", {"gamma": float("nan")}, r"gamma: must be a finite real number"),
    ],
)
def test_bad_params(name: str, params: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        games.make(name, **params)


def test_matrix_game_rejects_bad_payoffs() -> None:
    with pytest.raises(ValueError, match=r"payoffs: must have shape \(N, A_1, \.\.\., A_N\)"):
        games.matrix_game(np.zeros((2, 2)))


# ------------------------------------------------------------------------------------------------------------
# Golden equilibria of the matrix games
# ------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ONE_STATE)
def test_one_state_games_are_self_loops(name: str) -> None:
    g = games.make(name, gamma=0.75)
    assert g.n_states == 1 and g.gamma == 0.75
    np.testing.assert_array_equal(g.transitions, np.ones(g.transitions.shape))


def test_matching_pennies_equilibrium() -> None:
    """Matching pennies: unique equilibrium (1/2, 1/2) for both, value 0 (von Neumann & Morgenstern 1944)."""
    g = games.make("matching_pennies")
    a, b = payoff_matrices(g)
    np.testing.assert_array_equal(a, [[1, -1], [-1, 1]])
    np.testing.assert_array_equal(b, -a)
    half = np.array([0.5, 0.5])
    np.testing.assert_array_equal(a @ half, [0.0, 0.0])
    np.testing.assert_array_equal(half @ b, [0.0, 0.0])
    assert_equilibrium(g, half, half)
    (x, y), = nash_equilibria(g)
    np.testing.assert_allclose(x, half)
    np.testing.assert_allclose(y, half)


def test_rps_equilibrium() -> None:
    """Rock-paper-scissors: the unique equilibrium is uniform for both players, value 0."""
    g = games.make("rps")
    a, b = payoff_matrices(g)
    uniform = np.full(3, 1 / 3)
    np.testing.assert_allclose(a @ uniform, 0.0, atol=1e-15)
    np.testing.assert_allclose(uniform @ b, 0.0, atol=1e-15)
    assert_equilibrium(g, uniform, uniform)
    (x, y), = nash_equilibria(g)
    np.testing.assert_allclose(x, uniform)
    np.testing.assert_allclose(y, uniform)
    assert g.action_names == (("rock", "paper", "scissors"),) * 2
    assert a[0, 2] == 1.0 and a[0, 1] == -1.0  # rock beats scissors, loses to paper


def test_biased_rps_equilibrium() -> None:
    """Biased RPS: the unique equilibrium is (1/16, 10/16, 5/16) for both (Bosansky et al. 2016, §6.2)."""
    g = games.make("biased_rps")
    a, b = payoff_matrices(g)
    np.testing.assert_array_equal(a, [[0, -0.25, 0.5], [0.25, 0, -0.05], [-0.5, 0.05, 0]])
    np.testing.assert_array_equal(b, -a)
    mix = np.array([1, 10, 5]) / 16
    np.testing.assert_array_equal(games.BIASED_RPS_EQUILIBRIUM, mix)
    # Every pure action earns the same (zero) payoff against the equilibrium mix, for both players.
    np.testing.assert_allclose(a @ mix, 0.0, atol=1e-15)
    np.testing.assert_allclose(mix @ b, 0.0, atol=1e-15)
    assert_equilibrium(g, mix, mix)
    (x, y), = nash_equilibria(g)
    np.testing.assert_allclose(x, mix, atol=1e-12)
    np.testing.assert_allclose(y, mix, atol=1e-12)


@pytest.mark.parametrize(("a", "b"), [(2.0, 1.0), (3.0, 0.5), (1.0, 0.999)])
def test_coordination_equilibria(a: float, b: float) -> None:
    """Coordination: (A, A), (B, B) and the mix with P(A) = b / (a + b), payoff ab / (a + b)."""
    g = games.make("coordination", a=a, b=b)
    m, n = payoff_matrices(g)
    np.testing.assert_array_equal(m, [[a, 0], [0, b]])
    np.testing.assert_array_equal(n, m)
    pure_a, pure_b = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    assert_equilibrium(g, pure_a, pure_a)
    assert_equilibrium(g, pure_b, pure_b)
    mixed = games.coordination_mixed_equilibrium(a, b)
    np.testing.assert_allclose(mixed, [b / (a + b), a / (a + b)])
    # Indifference: both pure actions earn the same against the mix, namely ab / (a + b).
    np.testing.assert_allclose(m @ mixed, a * b / (a + b), rtol=1e-14)
    np.testing.assert_allclose(mixed @ n, a * b / (a + b), rtol=1e-14)
    assert_equilibrium(g, mixed, mixed)
    assert not np.allclose(m @ pure_a, m @ pure_a[::-1])  # (A, B) is not an equilibrium: A is not indifferent
    found = nash_equilibria(g)
    assert len(found) == 3
    expected = [(pure_a, pure_a), (pure_b, pure_b), (mixed, mixed)]
    for x, y in expected:
        assert any(np.allclose(x, fx) and np.allclose(y, fy) for fx, fy in found)


@pytest.mark.parametrize("gamma", [0.0, 0.5, 0.9])
def test_one_state_values_are_stage_values_over_one_minus_gamma(gamma: float) -> None:
    """With S = 1 and a self-loop, V = r / (1 - gamma): solve V = r + gamma P V for a fixed mixed profile."""
    g = games.make("biased_rps", gamma=gamma)
    x = y = games.BIASED_RPS_EQUILIBRIUM
    for i in range(2):
        r = x @ g.rewards[i, 0] @ y
        p = np.einsum("a,b,abt->t", x, y, g.transitions[0])[None, :]
        v = np.linalg.solve(np.eye(1) - gamma * p, np.array([r]))
        np.testing.assert_allclose(v, r / (1 - gamma), atol=1e-15)


# ------------------------------------------------------------------------------------------------------------
# Stochastic games
# ------------------------------------------------------------------------------------------------------------


def test_two_state_numbers_match_the_docstring() -> None:
    g = games.make("two_state")
    assert g.state_names == ("good", "bad") and g.n_agents == 2 and g.action_counts == (2, 2)
    np.testing.assert_array_equal(g.rewards[0, 0], [[3, 0], [4, 1]])
    np.testing.assert_array_equal(g.rewards[0, 1], [[1, -1], [2, 0]])
    np.testing.assert_array_equal(g.rewards[1], g.rewards[0].transpose(0, 2, 1))
    np.testing.assert_allclose(g.transitions[0, ..., 0], [[0.9, 0.5], [0.5, 0.2]])
    np.testing.assert_allclose(g.transitions[1, ..., 0], [[0.6, 0.3], [0.3, 0.1]])
    np.testing.assert_array_equal(g.initial, [1.0, 0.0])
    # The transitions genuinely depend on the joint action and are stochastic everywhere.
    assert np.all((g.transitions > 0) & (g.transitions < 1))


def _cell(game: Game, state: int, width: int, height: int) -> tuple[tuple[int, int], tuple[int, int]]:
    n_cells = width * height
    c0, c1 = divmod(state, n_cells)
    return divmod(c0, width), divmod(c1, width)


def _state(p0: tuple[int, int], p1: tuple[int, int], width: int, height: int) -> int:
    return (p0[0] * width + p0[1]) * (width * height) + p1[0] * width + p1[1]


def test_pursuit_structure() -> None:
    w, h, slip = 3, 3, 0.1
    g = games.make("pursuit")
    assert g.n_states == 81 and g.action_counts == (5, 5) and g.gamma == 0.9
    assert g.action_names == (("stay", "up", "down", "left", "right"),) * 2
    np.testing.assert_array_equal(g.rewards[0], g.rewards[1])  # cooperative
    # Agent 0 at the centre moving right, agent 1 in the corner (0, 0) moving up (into the wall).
    s = _state((1, 1), (0, 0), w, h)
    row = g.transitions[s, 4, 1]
    intended = 1 - slip + slip / 5
    assert row[_state((1, 2), (0, 0), w, h)] == pytest.approx(intended * (intended + 2 * slip / 5))
    # Stay + up + left all keep agent 1 in the corner: 1 - slip + 3 slip / 5 in all.
    assert row[_state((1, 1), (0, 0), w, h)] == pytest.approx((slip / 5) * (intended + 2 * slip / 5))
    assert row[_state((2, 1), (1, 0), w, h)] == pytest.approx((slip / 5) * (slip / 5))
    assert row.sum() == pytest.approx(1.0, abs=1e-15)
    # Rewards: -(distance of the nearest agent to each corner landmark) - collision penalty.
    for state in range(g.n_states):
        p0, p1 = _cell(g, state, w, h)
        cover = sum(min(abs(p[0] - m[0]) + abs(p[1] - m[1]) for p in (p0, p1)) for m in [(0, 0), (2, 2)])
        expected = -cover - (1.0 if p0 == p1 else 0.0)
        np.testing.assert_array_equal(g.rewards[0, state], np.full((5, 5), expected))
    assert g.rewards[0, _state((0, 0), (2, 2), w, h)].max() == 0.0
    assert g.initial[_state((1, 1), (1, 1), w, h)] == 0.0
    np.testing.assert_allclose(g.initial[g.initial > 0], 1 / 72)


def test_pursuit_moves_are_independent_and_deterministic_without_slip() -> None:
    w, h = 3, 2
    g = games.make("pursuit", width=w, height=h, slip=0.0, collision_penalty=2.0, landmarks=[(1, 2)])
    assert g.n_states == 36
    assert np.all(np.isin(g.transitions, [0.0, 1.0]))
    deltas = {0: (0, 0), 1: (-1, 0), 2: (1, 0), 3: (0, -1), 4: (0, 1)}
    for state, a0, a1 in itertools.product(range(g.n_states), range(5), range(5)):
        p0, p1 = _cell(g, state, w, h)
        nxt = []
        for p, a in ((p0, a0), (p1, a1)):
            r, c = p[0] + deltas[a][0], p[1] + deltas[a][1]
            nxt.append((r, c) if 0 <= r < h and 0 <= c < w else p)
        assert g.transitions[state, a0, a1, _state(nxt[0], nxt[1], w, h)] == 1.0
    s = _state((1, 2), (1, 2), w, h)
    assert g.rewards[0, s, 0, 0] == -2.0


def test_pursuit_single_cell() -> None:
    g = games.make("pursuit", width=1, height=1)
    assert g.n_states == 1 and g.initial.tolist() == [1.0]
    np.testing.assert_array_equal(g.transitions, np.ones((1, 5, 5, 1)))


def test_random_is_reproducible_by_seed() -> None:
    a = games.make("random", seed=11, n_agents=3, n_states=4, n_actions=[2, 3, 1])
    b = games.make("random", seed=11, n_agents=3, n_states=4, n_actions=[2, 3, 1])
    assert a == b
    assert a.rewards.tobytes() == b.rewards.tobytes() and a.transitions.tobytes() == b.transitions.tobytes()
    c = games.make("random", seed=12, n_agents=3, n_states=4, n_actions=[2, 3, 1])
    assert not np.array_equal(a.rewards, c.rewards)
    assert not np.array_equal(a.transitions, c.transitions)
    assert a.action_counts == (2, 3, 1) and a.n_states == 4


def test_random_follows_its_documented_draws() -> None:
    g = games.random_game(n_agents=2, n_states=3, n_actions=2, seed=5, reward_scale=2.5, concentration=0.3)
    rng = np.random.default_rng(5)
    rewards = rng.uniform(-2.5, 2.5, size=(2, 3, 2, 2))
    transitions = rng.dirichlet(np.full(3, 0.3), size=(3, 2, 2))
    np.testing.assert_array_equal(g.rewards, rewards)
    np.testing.assert_allclose(g.transitions, transitions, rtol=1e-15, atol=0)
    assert np.all(np.abs(g.rewards) <= 2.5)
    np.testing.assert_array_equal(g.initial, np.full(3, 1 / 3))
    assert games.make("random", reward_scale=0.0).rewards.max() == 0.0


def test_random_zero_sum_negates_agent_zero_and_keeps_the_draws() -> None:
    from tabular.are import is_zero_sum

    general = games.make("random", n_states=3, n_actions=[2, 3], seed=7)
    zs = games.make("random", n_states=3, n_actions=[2, 3], seed=7, zero_sum=True)
    np.testing.assert_array_equal(zs.rewards[1], -zs.rewards[0])
    np.testing.assert_array_equal(zs.rewards[0], general.rewards[0])
    np.testing.assert_array_equal(zs.transitions, general.transitions)
    assert is_zero_sum(zs) and not is_zero_sum(general)
    assert "zero_sum=True" in zs.name and "zero_sum" not in general.name
    for n in (1, 3):
        with pytest.raises(ValueError, match=r"zero_sum: needs n_agents = 2"):
            games.make("random", n_agents=n, zero_sum=True)
    with pytest.raises(ValueError, match=r"zero_sum: must be a bool"):
        games.make("random", zero_sum=1)


def test_random_concentration_controls_spread() -> None:
    peaked = games.make("random", n_states=6, concentration=0.05, seed=1)
    flat = games.make("random", n_states=6, concentration=100.0, seed=1)
    assert peaked.transitions.max(axis=-1).mean() > 0.6
    assert flat.transitions.max(axis=-1).mean() < 0.3
