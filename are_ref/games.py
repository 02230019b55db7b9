r"""Built-in games, by name: matrix games with known equilibria, small stochastic games and generators.

Every entry builds a :class:`~are_ref.game.Game` (the paper, Eq. 1): ``make(name, **params)``. The names and
their parameters are listed by :func:`names` and :func:`describe_registry`.

One-state games. A matrix game with payoffs :math:`M_i(a)` is the Markov game with :math:`S = 1`, a self-loop
:math:`P(0 \mid 0, a) = 1` and :math:`R_i(0, a) = M_i(a)`. Its stationary policies are mixed strategies, its
Markov perfect equilibria are the Nash equilibria of :math:`M` played at every step, and every value equals
the stage value divided by :math:`1 - \gamma`. They take ``gamma`` as a parameter (default 0.9).

Golden equilibria (row player's mix; column player's mix), checked numerically in ``tests/test_games.py``:

- ``matching_pennies``: unique, (1/2, 1/2); (1/2, 1/2); value 0 (von Neumann & Morgenstern 1944; Osborne &
  Rubinstein 1994, §2.3).
- ``rps``: unique, uniform; uniform; value 0.
- ``biased_rps``: unique, (1/16, 10/16, 5/16) for both; value 0 (Bosansky et al. 2016, §6.2; OpenSpiel).
- ``coordination``: (A, A), (B, B), and the mixed one where both play A with probability b / (a + b).

References
----------
- J. von Neumann, O. Morgenstern (1944). Theory of Games and Economic Behavior. Princeton University Press.
- M. J. Osborne, A. Rubinstein (1994). A Course in Game Theory. MIT Press (Matching Pennies, §2.3).
- B. Bosansky, V. Lisy, M. Lanctot, J. Cermak, M. H. M. Winands (2016). Algorithms for computing strategies in
  two-player simultaneous move games. Artificial Intelligence 237, §6.2 (biased rock-paper-scissors).
- R. Lowe et al. (2017). Multi-agent actor-critic for mixed cooperative-competitive environments (the
  cooperative-navigation task that ``pursuit`` is a tabular analogue of).
"""

from __future__ import annotations

import inspect
import math
import numbers
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from are_ref.game import Game
from are_ref.game_format import check_array_bytes

__all__ = [
    "BIASED_RPS_EQUILIBRIUM",
    "BIASED_RPS_PAYOFF",
    "biased_rps",
    "coordination",
    "coordination_mixed_equilibrium",
    "describe_registry",
    "make",
    "matching_pennies",
    "matrix_game",
    "names",
    "pursuit",
    "random_game",
    "rps",
    "two_state",
]


# ----------------------------------------------------------------------------------------------------
# Parameter checks
# ----------------------------------------------------------------------------------------------------


def _real(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(float(value)):
        raise ValueError(f"{name}: must be a finite real number, got {value!r}")
    return float(value)


def _integer(value: Any, name: str, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name}: must be an integer, got {value!r}")
    v = int(value)
    if v < low or (high is not None and v > high):
        bound = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ValueError(f"{name}: must be {bound}, got {v}")
    return v


def _gamma(value: Any) -> float:
    g = _real(value, "gamma")
    if not 0.0 <= g < 1.0:
        raise ValueError(f"gamma: must be in [0, 1), got {g!r}")
    return g


# ----------------------------------------------------------------------------------------------------
# One-state (matrix) games
# ----------------------------------------------------------------------------------------------------


def matrix_game(
    payoffs: Any,
    *,
    gamma: float = 0.9,
    name: str = "",
    agent_names: Sequence[str] | None = None,
    action_names: Sequence[Sequence[str]] | None = None,
) -> Game:
    """The one-state Markov game of a normal-form game: ``S = 1``, a self-loop, ``R_i(0, a) = payoffs[i][a]``.

    Args:
        payoffs: array-like of shape ``(N, A_1, ..., A_N)``, ``payoffs[i][a]`` agent ``i``'s payoff.
        gamma: discount in ``[0, 1)``; every value is the stage value divided by ``1 - gamma``.
        name, agent_names, action_names: as in :class:`~are_ref.game.Game`.
    """
    m = np.asarray(payoffs, dtype=np.float64)
    if m.ndim < 1 or m.ndim != m.shape[0] + 1:
        raise ValueError(f"payoffs: must have shape (N, A_1, ..., A_N), got {m.shape}")
    rewards = m[:, None, ...]
    transitions = np.ones((1, *m.shape[1:], 1))
    return Game(
        rewards=rewards,
        transitions=transitions,
        gamma=_gamma(gamma),
        initial=np.ones(1),
        state_names=("s",),
        agent_names=None if agent_names is None else tuple(agent_names),
        action_names=None if action_names is None else tuple(tuple(a) for a in action_names),
        name=name,
    )


def _zero_sum(row: np.ndarray) -> np.ndarray:
    return np.stack([row, -row])


def matching_pennies(gamma: float = 0.9) -> Game:
    """Matching pennies: zero-sum, the row player (``matcher``) wins 1 when the coins match.

    Row payoff ``[[1, -1], [-1, 1]]`` (actions heads, tails), the column player gets its negative. The unique
    Nash equilibrium is (1/2, 1/2) for both, with stage value 0 (von Neumann & Morgenstern 1944; Osborne &
    Rubinstein 1994, §2.3).
    """
    row = np.array([[1.0, -1.0], [-1.0, 1.0]])
    return matrix_game(
        _zero_sum(row),
        gamma=gamma,
        name="matching_pennies",
        agent_names=("matcher", "mismatcher"),
        action_names=(("heads", "tails"), ("heads", "tails")),
    )


def rps(gamma: float = 0.9) -> Game:
    """Rock-paper-scissors: zero-sum, row payoff ``[[0, -1, 1], [1, 0, -1], [-1, 1, 0]]``.

    Actions (rock, paper, scissors); the unique Nash equilibrium is uniform for both, stage value 0.
    """
    row = np.array([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]])
    moves = ("rock", "paper", "scissors")
    return matrix_game(
        _zero_sum(row), gamma=gamma, name="rps", agent_names=("row", "column"), action_names=(moves, moves)
    )


BIASED_RPS_PAYOFF = np.array([[0.0, -0.25, 0.5], [0.25, 0.0, -0.05], [-0.5, 0.05, 0.0]])
"""Row payoff of OpenSpiel's biased rock-paper-scissors (rows and columns: rock, paper, scissors)."""
BIASED_RPS_PAYOFF.setflags(write=False)

BIASED_RPS_EQUILIBRIUM = np.array([1.0, 10.0, 5.0]) / 16.0
"""The unique equilibrium mix of biased RPS, (1/16, 10/16, 5/16), the same for both players (Bosansky et al.
2016, §6.2)."""
BIASED_RPS_EQUILIBRIUM.setflags(write=False)


def biased_rps(gamma: float = 0.9) -> Game:
    """Biased rock-paper-scissors (OpenSpiel): zero-sum with row payoff :data:`BIASED_RPS_PAYOFF`.

    The payoff matrix is antisymmetric, so the game is symmetric with value 0; its unique equilibrium is
    (1/16, 10/16, 5/16) for both players (Bosansky et al. 2016, §6.2).
    """
    moves = ("rock", "paper", "scissors")
    return matrix_game(
        _zero_sum(BIASED_RPS_PAYOFF.copy()),
        gamma=gamma,
        name="biased_rps",
        agent_names=("row", "column"),
        action_names=(moves, moves),
    )


def coordination_mixed_equilibrium(a: float = 2.0, b: float = 1.0) -> np.ndarray:
    """The mixed equilibrium of :func:`coordination`: each player plays ``(b / (a + b), a / (a + b))``.

    Against the mix ``(p, 1 - p)``, action A earns ``p a`` and action B earns ``(1 - p) b``; they are equal at
    ``p = b / (a + b)``, and the stage payoff is then ``a b / (a + b)``.
    """
    a, b = _coordination_params(a, b)
    return np.array([b / (a + b), a / (a + b)])


def _coordination_params(a: Any, b: Any) -> tuple[float, float]:
    a_f, b_f = _real(a, "a"), _real(b, "b")
    if not a_f > b_f > 0.0:
        raise ValueError(f"a, b: need a > b > 0, got a = {a_f!r}, b = {b_f!r}")
    return a_f, b_f


def coordination(a: float = 2.0, b: float = 1.0, gamma: float = 0.9) -> Game:
    """A 2x2 pure coordination game: both get ``a`` at (A, A), ``b`` at (B, B), 0 otherwise; ``a > b > 0``.

    Its Nash equilibria are (A, A) (payoff a, payoff dominant), (B, B) (payoff b), and the mixed one where
    each plays A with probability ``b / (a + b)`` (payoff ``a b / (a + b)``); see
    :func:`coordination_mixed_equilibrium`.
    """
    a_f, b_f = _coordination_params(a, b)
    common = np.array([[a_f, 0.0], [0.0, b_f]])
    return matrix_game(
        np.stack([common, common]),
        gamma=gamma,
        name="coordination",
        agent_names=("row", "column"),
        action_names=(("A", "B"), ("A", "B")),
    )


# ----------------------------------------------------------------------------------------------------
# Stochastic games
# ----------------------------------------------------------------------------------------------------


def two_state(gamma: float = 0.9) -> Game:
    """A small general-sum stochastic game: 2 agents, 2 states, actions (cooperate, defect).

    State ``good`` (0) plays a prisoner's dilemma, state ``bad`` (1) a poorer one; cooperation keeps the game
    in, or brings it back to, the good state. Row player's reward ``R_0(s, a_0, a_1)`` (the column player's is
    the transpose, ``R_1(s, a_0, a_1) = R_0(s, a_1, a_0)``)::

        good: [[3, 0],     bad: [[1, -1],
               [4, 1]]           [2,  0]]

    Probability of moving to ``good`` next, ``P(good | s, a_0, a_1)`` (the rest goes to ``bad``)::

        from good: [[0.9, 0.5],     from bad: [[0.6, 0.3],
                    [0.5, 0.2]]                [0.3, 0.1]]

    The game starts in ``good``: ``mu_0 = (1, 0)``.
    """
    r_good = np.array([[3.0, 0.0], [4.0, 1.0]])
    r_bad = np.array([[1.0, -1.0], [2.0, 0.0]])
    r0 = np.stack([r_good, r_bad])
    rewards = np.stack([r0, r0.transpose(0, 2, 1)])
    to_good = np.array([[[0.9, 0.5], [0.5, 0.2]], [[0.6, 0.3], [0.3, 0.1]]])
    transitions = np.stack([to_good, 1.0 - to_good], axis=-1)
    return Game(
        rewards=rewards,
        transitions=transitions,
        gamma=_gamma(gamma),
        initial=np.array([1.0, 0.0]),
        state_names=("good", "bad"),
        agent_names=("row", "column"),
        action_names=(("cooperate", "defect"), ("cooperate", "defect")),
        name="two_state",
    )


_MOVES = ("stay", "up", "down", "left", "right")
_DELTAS = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))
_MAX_CELLS = 16


def pursuit(
    width: int = 3,
    height: int = 3,
    slip: float = 0.1,
    gamma: float = 0.9,
    collision_penalty: float = 1.0,
    landmarks: Sequence[Sequence[int]] | None = None,
) -> Game:
    """A stochastic grid for two cooperative agents: a tabular analogue of cooperative navigation.

    Cells are ``(row, col)`` with ``0 <= row < height`` and ``0 <= col < width``, numbered
    ``row * width + col``. The state is the pair of positions, ``s = cell_0 * (width * height) + cell_1``, so
    ``S = (width * height)^2`` (81 by default; at most 16 cells, S = 256, are allowed). Each agent picks one
    of (stay, up, down, left, right) (up decreases the row); with probability ``1 - slip`` it makes that move,
    and with probability ``slip`` the move is replaced by one drawn uniformly from the five (so the intended
    move happens with probability ``1 - slip + slip / 5``). A move into a wall leaves the agent in place. The
    two agents move independently and may share a cell.

    Both agents get the same reward, that of the current state (it does not depend on the action)::

        R(s) = - sum_l min_k |pos_k - l|_1  -  collision_penalty * [pos_0 == pos_1]

    over the landmarks ``l`` (default: the two opposite corners (0, 0) and (height - 1, width - 1)), as in the
    cooperative-navigation task (Lowe et al. 2017): the agents should cover every landmark and avoid each
    other. The initial distribution is uniform over the states where the agents are in different cells (over
    all states when the grid has a single cell).
    """
    w = _integer(width, "width", 1)
    h = _integer(height, "height", 1)
    if w * h > _MAX_CELLS:
        raise ValueError(
            f"width, height: at most {_MAX_CELLS} cells (S = cells^2 states), got {w} x {h} = {w * h} cells"
        )
    p_slip = _real(slip, "slip")
    if not 0.0 <= p_slip <= 1.0:
        raise ValueError(f"slip: must be a probability in [0, 1], got {p_slip!r}")
    penalty = _real(collision_penalty, "collision_penalty")
    g = _gamma(gamma)
    if landmarks is None:
        marks = [(0, 0), (h - 1, w - 1)]
    else:
        if isinstance(landmarks, str) or not isinstance(landmarks, Sequence) or len(landmarks) == 0:
            raise ValueError(f"landmarks: need a non-empty sequence of (row, col) cells, not {landmarks!r}")
        marks = []
        for k, cell in enumerate(landmarks):
            if isinstance(cell, str) or not isinstance(cell, Sequence) or len(cell) != 2:
                raise ValueError(f"landmarks[{k}]: must be a (row, col) pair, got {cell!r}")
            marks.append((_integer(cell[0], f"landmarks[{k}][0]", 0, h - 1),
                          _integer(cell[1], f"landmarks[{k}][1]", 0, w - 1)))

    cells = [(r, c) for r in range(h) for c in range(w)]
    n_cells = len(cells)
    n_moves = len(_MOVES)

    # Single-agent kernel: move[cell, action, next_cell].
    move = np.zeros((n_cells, n_moves, n_cells))
    for k, (r, c) in enumerate(cells):
        for action in range(n_moves):
            for executed, (dr, dc) in enumerate(_DELTAS):
                prob = p_slip / n_moves + (1.0 - p_slip if executed == action else 0.0)
                nr, nc = r + dr, c + dc
                if not (0 <= nr < h and 0 <= nc < w):
                    nr, nc = r, c
                move[k, action, nr * w + nc] += prob
    # Joint kernel: P((c0', c1') | (c0, c1), (a0, a1)) = move[c0, a0, c0'] * move[c1, a1, c1'].
    joint = np.einsum("xay,ubv->xuabyv", move, move)
    transitions = joint.reshape(n_cells * n_cells, n_moves, n_moves, n_cells * n_cells)
    # Remove rounding drift of the products so rows sum to 1 to machine precision (the construction is exact).
    transitions = transitions / transitions.sum(axis=-1, keepdims=True)

    reward = np.zeros(n_cells * n_cells)
    for k0, p0 in enumerate(cells):
        for k1, p1 in enumerate(cells):
            cover = sum(min(abs(p[0] - m[0]) + abs(p[1] - m[1]) for p in (p0, p1)) for m in marks)
            reward[k0 * n_cells + k1] = -cover - (penalty if k0 == k1 else 0.0)
    per_state = np.broadcast_to(reward[:, None, None], (n_cells * n_cells, n_moves, n_moves))
    rewards = np.stack([per_state, per_state])

    apart = np.array([float(k0 != k1) for k0 in range(n_cells) for k1 in range(n_cells)])
    if apart.sum() == 0:
        apart = np.ones_like(apart)
    initial = apart / apart.sum()
    state_names = tuple(f"({p0[0]},{p0[1]})|({p1[0]},{p1[1]})" for p0 in cells for p1 in cells)
    return Game(
        rewards=rewards,
        transitions=transitions,
        gamma=g,
        initial=initial,
        state_names=state_names,
        agent_names=("agent_0", "agent_1"),
        action_names=(_MOVES, _MOVES),
        name="pursuit",
    )


def random_game(
    n_agents: int = 2,
    n_states: int = 3,
    n_actions: int | Sequence[int] = 2,
    gamma: float = 0.9,
    seed: int = 0,
    concentration: float = 1.0,
    reward_scale: float = 1.0,
    zero_sum: bool = False,
) -> Game:
    """A seeded random general-sum Markov game (registered as ``"random"``); with ``zero_sum``, two-agent zero-sum.

    Drawn from ``numpy.random.default_rng(seed)`` in this order: rewards i.i.d. uniform on
    ``[-reward_scale, reward_scale]``, shape ``(N, S, A_1, ..., A_N)``; then every transition row
    ``P(. | s, a) ~ Dirichlet(concentration * 1_S)``. The initial distribution is uniform. The same arguments
    give the identical game on every run.

    Args:
        n_agents: N >= 1.
        n_states: S >= 1.
        n_actions: one count for every agent, or a sequence of N counts, each >= 1.
        gamma: discount in [0, 1).
        seed: a non-negative integer.
        concentration: the Dirichlet parameter, > 0 (small: nearly deterministic rows; large: nearly uniform).
        reward_scale: >= 0.
        zero_sum: two agents only: after the same draws, R_2 = −R_1 (agent 1's rewards are the negated agent 0's;
            the kernel and agent 0's rewards are those of the general-sum game with the same seed).

    Raises:
        ValueError: a bad argument, or ``zero_sum`` with N != 2.
    """
    n = _integer(n_agents, "n_agents", 1)
    s = _integer(n_states, "n_states", 1)
    if isinstance(n_actions, numbers.Integral) and not isinstance(n_actions, bool):
        counts = (_integer(n_actions, "n_actions", 1),) * n
    elif isinstance(n_actions, Sequence) and not isinstance(n_actions, str):
        if len(n_actions) != n:
            raise ValueError(f"n_actions: needs one count per agent ({n}), got {list(n_actions)!r}")
        counts = tuple(_integer(a, f"n_actions[{i}]", 1) for i, a in enumerate(n_actions))
    else:
        raise ValueError(f"n_actions: must be an integer or a sequence of {n} integers, got {n_actions!r}")
    g = _gamma(gamma)
    sd = _integer(seed, "seed", 0)
    alpha = _real(concentration, "concentration")
    if alpha <= 0.0:
        raise ValueError(f"concentration: must be > 0, got {alpha!r}")
    scale = _real(reward_scale, "reward_scale")
    if scale < 0.0:
        raise ValueError(f"reward_scale: must be >= 0, got {scale!r}")

    if not isinstance(zero_sum, bool):
        raise ValueError(f"zero_sum: must be a bool, got {zero_sum!r}")
    if zero_sum and n != 2:
        raise ValueError(f"zero_sum: needs n_agents = 2 (R_2 = -R_1), got n_agents = {n}")
    check_array_bytes((s, *counts, s), "transitions")  # before drawing: n_states = 10⁶ would ask for TiBs
    check_array_bytes((n, s, *counts), "rewards")
    rng = np.random.default_rng(sd)
    rewards = rng.uniform(-scale, scale, size=(n, s, *counts))
    if zero_sum:
        rewards[1] = -rewards[0]
    transitions = rng.dirichlet(np.full(s, alpha), size=(s, *counts))
    # Dirichlet samples sum to 1 up to rounding; dividing by the sum keeps them on the simplex to machine
    # precision (this is the generator's choice; Game itself never renormalises).
    transitions = transitions / transitions.sum(axis=-1, keepdims=True)
    counts_label = counts[0] if len(set(counts)) == 1 else list(counts)
    return Game(
        rewards=rewards,
        transitions=transitions,
        gamma=g,
        initial=np.full(s, 1.0 / s),
        name=f"random(n_agents={n}, n_states={s}, n_actions={counts_label}, seed={sd}"
             f"{', zero_sum=True' if zero_sum else ''})",
    )


# ----------------------------------------------------------------------------------------------------
# Registry
# ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Entry:
    factory: Callable[..., Game]
    summary: str

    def parameters(self) -> dict[str, Any]:
        """Parameter name -> default value."""
        sig = inspect.signature(self.factory)
        return {p.name: p.default for p in sig.parameters.values()}


_REGISTRY: dict[str, _Entry] = {
    "matching_pennies": _Entry(matching_pennies, "zero-sum 2x2, unique equilibrium (1/2, 1/2)"),
    "rps": _Entry(rps, "rock-paper-scissors, zero-sum 3x3, unique equilibrium uniform"),
    "biased_rps": _Entry(biased_rps, "OpenSpiel's biased RPS, unique equilibrium (1/16, 10/16, 5/16)"),
    "coordination": _Entry(coordination, "2x2 pure coordination (a > b > 0): (A,A), (B,B), mixed b/(a+b)"),
    "two_state": _Entry(two_state, "2 agents, 2 states, prisoner's dilemmas, action-dependent transitions"),
    "pursuit": _Entry(pursuit, "two cooperative agents on a slippery grid covering landmarks (S = cells^2)"),
    "random": _Entry(random_game, "seeded random general-sum game, Dirichlet transition rows"),
}


def names() -> list[str]:
    """The names of the built-in games, sorted."""
    return sorted(_REGISTRY)


def describe_registry() -> str:
    """One line per built-in game: ``name(param=default, ...): description``."""
    lines = []
    for key in names():
        entry = _REGISTRY[key]
        params = ", ".join(f"{k}={v!r}" for k, v in entry.parameters().items())
        lines.append(f"{key}({params}): {entry.summary}")
    return "\n".join(lines)


def make(name: str, **params: Any) -> Game:
    """Build the built-in game ``name`` with keyword parameters ``params``.

    Raises:
        ValueError: for an unknown name (the message lists the valid names), an unknown parameter (it lists
        the
            valid ones) or an invalid parameter value.
    """
    if name not in _REGISTRY:
        raise ValueError(f"unknown game {name!r}; the built-in games are: {', '.join(names())}")
    entry = _REGISTRY[name]
    valid = entry.parameters()
    unknown = sorted(set(params) - set(valid))
    if unknown:
        listed = ", ".join(f"{k}={v!r}" for k, v in valid.items()) or "(none)"
        raise ValueError(
            f"game {name!r}: unknown parameter(s) {', '.join(unknown)}; its parameters are: {listed}"
        )
    return entry.factory(**params)
