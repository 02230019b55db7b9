"""Hypothesis strategies shared by the project's tests: builders of VALID inputs only (nothing is filtered).

Import them as ``from strategies import games, distributions, ...`` (pytest puts ``tests/`` on ``sys.path``).

- :func:`distributions` ``(n)``: a probability vector of length n (point masses and exact zeros included).
- :func:`simplex_vectors` ``(min_n, max_n)``: a distribution of a drawn length.
- :func:`stochastic_kernels` ``(shape, n)``: an array of shape ``(*shape, n)`` whose last-axis rows are
  distributions.
- :func:`radii`: an uncertainty radius, 0.0 sometimes, otherwise in [1e-6, 5].
- :func:`games` ``(max_agents, max_states, max_actions)``: a valid :class:`~are_ref.game.Game`.
- :func:`policies` ``(game)``: a valid joint Markov policy of ``game``.

Every distribution sums to 1 within a few ulps, far inside ``PROB_ATOL``.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import strategies as st

from are_ref.game import Game

__all__ = [
    "distributions",
    "games",
    "policies",
    "radii",
    "simplex_vectors",
    "stochastic_kernels",
]

# Above this many entries an array is drawn from a numpy Generator seeded by Hypothesis: Hypothesis' own
# choice buffer is too small for hundreds of floats. Small arrays keep Hypothesis' element-wise shrinking.
_ELEMENTWISE_LIMIT = 64

_ROW_KINDS = ("dense", "sparse", "point", "uniform")


def _normalise(weights: np.ndarray) -> np.ndarray:
    return weights / weights.sum(axis=-1, keepdims=True)


@st.composite
def distributions(draw: st.DrawFn, n: int) -> np.ndarray:
    """A probability vector of length ``n >= 1``, float64, entries >= 0, sum within a few ulps of 1.

    A mixture of point masses, the uniform vector, vectors with exact zeros and dense vectors.
    """
    if n < 1:
        raise ValueError(f"n: must be >= 1, got {n}")
    kind = draw(st.sampled_from(_ROW_KINDS))
    if kind == "point":
        out = np.zeros(n)
        out[draw(st.integers(0, n - 1))] = 1.0
        return out
    if kind == "uniform":
        return np.full(n, 1.0 / n)
    weights = np.array(draw(st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n)), dtype=np.float64)
    if kind == "sparse":
        keep = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)), dtype=bool)
        weights = np.where(keep, weights, 0.0)
    if weights.sum() <= 0.0:  # all zero: put the mass on one entry (a valid draw, not a rejection)
        weights = np.zeros(n)
        weights[draw(st.integers(0, n - 1))] = 1.0
    return _normalise(weights)


@st.composite
def simplex_vectors(draw: st.DrawFn, min_n: int = 1, max_n: int = 6) -> np.ndarray:
    """A probability vector of a length drawn in ``[min_n, max_n]`` (see :func:`distributions`)."""
    n = draw(st.integers(min_n, max_n))
    return draw(distributions(n))


def _numpy_rows(rng: np.random.Generator, n_rows: int, n: int) -> np.ndarray:
    """``n_rows`` distributions of length ``n`` with the same mixture of kinds as :func:`distributions`."""
    rows = np.empty((n_rows, n))
    for r in range(n_rows):
        kind = _ROW_KINDS[int(rng.integers(len(_ROW_KINDS)))]
        if kind == "point":
            rows[r] = 0.0
            rows[r, rng.integers(n)] = 1.0
        elif kind == "uniform":
            rows[r] = 1.0 / n
        else:
            weights = rng.random(n)
            if kind == "sparse":
                weights[rng.random(n) < 0.5] = 0.0
            if weights.sum() <= 0.0:
                weights[rng.integers(n)] = 1.0
            rows[r] = weights / weights.sum()
    return rows


@st.composite
def stochastic_kernels(
    draw: st.DrawFn,
    shape: tuple[int, ...] | None = None,
    n: int | None = None,
    max_rows: int = 4,
    max_n: int = 4,
) -> np.ndarray:
    """An array of shape ``(*shape, n)`` whose rows along the last axis are distributions.

    ``shape`` defaults to a drawn ``(rows,)`` with ``1 <= rows <= max_rows`` and ``n`` to a drawn
    ``1 <= n <= max_n``. Small kernels are drawn row by row with :func:`distributions`; large ones from a
    numpy Generator seeded by Hypothesis, with the same mixture of row kinds.
    """
    if shape is None:
        shape = (draw(st.integers(1, max_rows)),)
    if n is None:
        n = draw(st.integers(1, max_n))
    n_rows = math.prod(shape)
    if n_rows * n <= _ELEMENTWISE_LIMIT:
        rows = np.array([draw(distributions(n)) for _ in range(n_rows)]).reshape(n_rows, n)
    else:
        rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
        rows = _numpy_rows(rng, n_rows, n)
    return rows.reshape(*shape, n)


@st.composite
def radii(draw: st.DrawFn) -> float:
    """An uncertainty radius: exactly 0.0 sometimes, otherwise a float in ``[1e-6, 5]``."""
    return draw(st.one_of(st.just(0.0), st.floats(1e-6, 5.0)))


@st.composite
def games(
    draw: st.DrawFn,
    max_agents: int = 3,
    max_states: int = 4,
    max_actions: int = 3,
    max_gamma: float = 0.95,
) -> Game:
    """A valid :class:`~are_ref.game.Game` with ``1..max_agents`` agents, ``1..max_states`` states and
    ``1..max_actions`` actions per agent.

    Discount in ``[0, max_gamma]`` (0, 0.5 and 0.9 often); rewards either small integers (many ties) or
    uniform floats on a drawn scale; transition rows a mixture of deterministic, sparse, uniform and dense
    distributions; the initial distribution from :func:`distributions`; names sometimes.
    """
    n_agents = draw(st.integers(1, max_agents))
    n_states = draw(st.integers(1, max_states))
    counts = tuple(draw(st.lists(st.integers(1, max_actions), min_size=n_agents, max_size=n_agents)))
    gamma = draw(st.one_of(st.sampled_from([0.0, 0.5, 0.9]), st.floats(0.0, max_gamma)))
    gamma = min(gamma, max_gamma)

    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    reward_shape = (n_agents, n_states, *counts)
    if draw(st.booleans()):
        rewards = rng.integers(-2, 3, size=reward_shape).astype(np.float64)
    else:
        scale = draw(st.sampled_from([1e-3, 1.0, 10.0, 1e3]))
        rewards = rng.uniform(-scale, scale, size=reward_shape)
    transitions = draw(stochastic_kernels(shape=(n_states, *counts), n=n_states))
    initial = draw(distributions(n_states))

    named = draw(st.booleans())
    action_names = tuple(tuple(f"a{i}.{b}" for b in range(a)) for i, a in enumerate(counts))
    return Game(
        rewards=rewards,
        transitions=transitions,
        gamma=gamma,
        initial=initial,
        state_names=tuple(f"state{k}" for k in range(n_states)) if named else None,
        agent_names=tuple(f"agent{i}" for i in range(n_agents)) if named else None,
        action_names=action_names if named else None,
        name=draw(st.sampled_from(["", "hypothesis game"])),
    )


@st.composite
def policies(draw: st.DrawFn, game: Game) -> list[np.ndarray]:
    """A joint Markov policy of ``game``: ``N`` arrays of shape ``(S, A_i)`` with rows on the simplex."""
    return [draw(stochastic_kernels(shape=(game.n_states,), n=a)) for a in game.action_counts]
