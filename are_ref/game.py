r"""The finite robust Markov game: the model every solver in are-ref works on.

A finite Markov game (the paper, Eq. 1; Littman 1994) is the tuple

.. math::

    \mathcal{G} = \langle \mathcal{S}, N, \{\mathcal{A}_i\}_{i=1}^N, \{R_i\}_{i=1}^N, P, \gamma \rangle

with a finite state set :math:`\mathcal{S} = \{0, \dots, S-1\}`, agents :math:`i = 0, \dots, N-1` with finite
action sets :math:`\mathcal{A}_i = \{0, \dots, A_i - 1\}`, joint actions
:math:`\mathcal{A} = \mathcal{A}_1 \times \dots \times \mathcal{A}_N`, rewards :math:`R_i(s, a)`, the
nominal kernel :math:`P(s' \mid s, a)`, a discount :math:`\gamma \in [0, 1)` and an initial distribution
:math:`\mu_0`.
The robust Markov game of Eq. 4 adds uncertainty sets around :math:`P` (the environment) and around the other
agents' policies (the interaction); those sets live in their own modules, and :class:`Game` holds only the
nominal model they are centred on.

Array layout (all ``float64``, read-only once inside a :class:`Game`):

- ``rewards[i, s, a_1, ..., a_N]`` :math:`= R_i(s, a)`, shape ``(N, S, A_1, ..., A_N)``;
- ``transitions[s, a_1, ..., a_N, s']`` :math:`= P(s' \mid s, a)`, shape ``(S, A_1, ..., A_N, S)``;
- ``initial[s]`` :math:`= \mu_0(s)`, shape ``(S,)``.

Policies are Markov and mixed: a joint policy is a list of ``N`` arrays, ``policy[i][s, a_i]``
:math:`= \pi_i(a_i \mid s)`, shape ``(S, A_i)``.

Probabilities are checked against :data:`PROB_ATOL` and are never renormalised: a row that does not sum to one
is an error, not something to repair silently.

Discount. The paper writes :math:`\gamma \in (0, 1]` under Eq. 1; the discounted operators of the formulation
(``docs/formulation.md``) are contractions only for :math:`\gamma < 1`, so are-ref requires
:math:`\gamma \in [0, 1)`.

References
----------
- M. L. Littman (1994). Markov games as a framework for multi-agent reinforcement learning. ICML.
- The ARE paper, Eq. 1 (Markov game) and Eq. 4 (robust Markov game).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from are_ref.game_format import FORMAT_NAME, FORMAT_VERSION, game_json, read_game_file, write_game_file

__all__ = [
    "PROB_ATOL",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "AgentView",
    "Game",
    "load_game",
    "validate_policy",
]

PROB_ATOL = 1e-9
"""Tolerance on probability rows: a row p is accepted when every entry is finite and ``>= 0`` exactly and
``|sum(p) - 1| <= PROB_ATOL``."""


# --------------------------------------------------------------------------------------------------
# Validation helpers
# ----------------------------------------------------------------------------------------------------


def _as_float_array(value: Any, field: str) -> np.ndarray:
    """A fresh float64 copy of ``value``; ValueError naming ``field`` if it is not a real numeric array."""
    try:
        raw = np.asarray(value)
    except (ValueError, TypeError) as exc:  # ragged nested sequences
        raise ValueError(f"{field}: cannot be read as a rectangular numeric array ({exc})") from exc
    if raw.dtype.kind not in "biuf":
        raise ValueError(f"{field}: must hold real numbers, got an array of dtype {raw.dtype}")
    return np.array(raw, dtype=np.float64, copy=True)


def _first_index(mask: np.ndarray) -> tuple[int, ...]:
    """The first index (C order) where the boolean ``mask`` is true."""
    return tuple(int(i) for i in np.argwhere(mask)[0])


def _check_finite(array: np.ndarray, field: str) -> None:
    bad = ~np.isfinite(array)
    if bad.any():
        idx = _first_index(bad)
        raise ValueError(
            f"{field}: entries must be finite, but {field}{list(idx)} = {float(array[idx])!r} "
            f"({int(bad.sum())} non-finite entries in all)"
        )


def _check_rows(array: np.ndarray, field: str, row_label: str) -> None:
    """Every row along the last axis of ``array`` is a probability distribution within PROB_ATOL.

    ``row_label`` names the leading axes in messages, e.g. ``"(s, a_1, ..., a_N)"``.
    """
    _check_finite(array, field)
    negative = array < 0
    if negative.any():
        idx = _first_index(negative)
        raise ValueError(
            f"{field}: probabilities must be >= 0, but {field}{list(idx)} = {float(array[idx])!r} "
            f"(below 0 by {-array[idx]:.3g}; nothing is clipped)"
        )
    sums = array.sum(axis=-1)
    off = np.abs(sums - 1.0) > PROB_ATOL
    if off.any() and array.ndim == 1:
        total = float(sums)
        raise ValueError(
            f"{field}: must sum to 1 within PROB_ATOL = {PROB_ATOL:g}, but sums to {total!r}, "
            f"off by {total - 1.0:+.3g} (nothing is renormalised)"
        )
    if off.any():
        idx = _first_index(off)
        total = float(sums[idx])
        where = f"{field}[{', '.join(str(i) for i in idx)}{', ' if idx else ''}:]"
        raise ValueError(
            f"{field}: each row must sum to 1 within PROB_ATOL = {PROB_ATOL:g}; the row at {row_label} = "
            f"{idx} ({where}) sums to {total!r}, off by {total - 1.0:+.3g} (nothing is renormalised)"
        )


def _check_names(value: Any, expected: int, field: str, what: str) -> tuple[str, ...] | None:
    """A tuple of ``expected`` distinct strings, or None."""
    if value is None:
        return None
    if isinstance(value, str) or not isinstance(value, Sequence):
        raise ValueError(f"{field}: must be a sequence of {expected} strings (one per {what}), got {value!r}")
    names = tuple(value)
    if len(names) != expected:
        raise ValueError(f"{field}: needs {expected} names (one per {what}), got {len(names)}: {names!r}")
    for k, item in enumerate(names):
        if not isinstance(item, str):
            raise ValueError(f"{field}[{k}]: names must be strings, got {item!r}")
    seen: dict[str, int] = {}
    for k, item in enumerate(names):
        if item in seen:
            raise ValueError(f"{field}: duplicate name {item!r} at positions {seen[item]} and {k}")
        seen[item] = k
    return names


def _check_permutation(perm: Any, n: int, field: str) -> np.ndarray:
    arr = np.asarray(perm)
    if arr.shape != (n,) or arr.dtype.kind not in "iu" or sorted(arr.tolist()) != list(range(n)):
        raise ValueError(f"{field}: must be a permutation of range({n}), got {perm!r}")
    return arr.astype(np.intp)


# --------------------------------------------------------------------------------------------------
# Game
# ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False, repr=False)
class Game:
    """A finite Markov game with its nominal kernel (the paper, Eq. 1; the nominal part of Eq. 4).

    Construction copies the arrays to float64, makes the copies read-only and validates everything; every
    problem is a ``ValueError`` naming the array, the first offending index and by how much.
    ``dataclasses.replace`` re-validates. Equality compares every field exactly (arrays entry by entry);
    games are not hashable.

    Attributes:
        rewards: ``R_i(s, a)``, float64, shape ``(N, S, A_1, ..., A_N)``.
        transitions: ``P(s' | s, a)``, float64, shape ``(S, A_1, ..., A_N, S)``; each row along the last axis
            is a distribution (entries >= 0, sum within :data:`PROB_ATOL` of 1).
        gamma: discount factor, a finite float in ``[0, 1)``.
        initial: ``mu_0(s)``, float64, shape ``(S,)``, a distribution.
        state_names: optional distinct names of the ``S`` states.
        agent_names: optional distinct names of the ``N`` agents.
        action_names: optional ``N`` tuples, the ``i``-th holding the ``A_i`` distinct action names of agent
            ``i``.
        name: a short name of the game ("" if none).
    """

    rewards: np.ndarray
    transitions: np.ndarray
    gamma: float
    initial: np.ndarray
    state_names: tuple[str, ...] | None = None
    agent_names: tuple[str, ...] | None = None
    action_names: tuple[tuple[str, ...], ...] | None = None
    name: str = ""

    def __post_init__(self) -> None:
        rewards = _as_float_array(self.rewards, "rewards")
        if rewards.ndim < 2:
            raise ValueError(
                f"rewards: needs shape (N, S, A_1, ..., A_N) with at least one agent, "
                f"got shape {rewards.shape}"
            )
        n_agents = rewards.shape[0]
        if n_agents == 0:
            raise ValueError(f"rewards: needs at least one agent (first axis N >= 1), got {rewards.shape}")
        if rewards.ndim != n_agents + 2:
            raise ValueError(
                f"rewards: its first axis says N = {n_agents} agents, so it needs N + 2 = {n_agents + 2} "
                f"axes "
                f"(N, S, A_1, ..., A_N), but has shape {rewards.shape} ({rewards.ndim} axes)"
            )
        n_states = rewards.shape[1]
        if n_states == 0:
            raise ValueError(f"rewards: needs at least one state (S >= 1), got shape {rewards.shape}")
        actions = tuple(int(a) for a in rewards.shape[2:])
        for i, a in enumerate(actions):
            if a == 0:
                raise ValueError(
                    f"rewards: agent {i} has an empty action set (A_{i + 1} = 0 in shape {rewards.shape})"
                )
        _check_finite(rewards, "rewards")

        transitions = _as_float_array(self.transitions, "transitions")
        expected = (n_states, *actions, n_states)
        if transitions.shape != expected:
            raise ValueError(
                f"transitions: must have shape (S, A_1, ..., A_N, S) = {expected} to match rewards of shape "
                f"{rewards.shape}, got {transitions.shape}"
            )
        _check_rows(transitions, "transitions", "(s, a_1, ..., a_N)")

        initial = _as_float_array(self.initial, "initial")
        if initial.shape != (n_states,):
            raise ValueError(f"initial: must have shape (S,) = ({n_states},), got {initial.shape}")
        _check_rows(initial, "initial", "")

        gamma = self.gamma
        if isinstance(gamma, bool) or not isinstance(gamma, numbers.Real):
            raise ValueError(f"gamma: must be a real number in [0, 1), got {gamma!r}")
        gamma_f = float(gamma)
        if not math.isfinite(gamma_f) or not 0.0 <= gamma_f < 1.0:
            raise ValueError(f"gamma: must be a finite float in [0, 1), got {gamma_f!r}")

        state_names = _check_names(self.state_names, n_states, "state_names", "state")
        agent_names = _check_names(self.agent_names, n_agents, "agent_names", "agent")
        action_names: tuple[tuple[str, ...], ...] | None = None
        if self.action_names is not None:
            raw = self.action_names
            if isinstance(raw, str) or not isinstance(raw, Sequence) or len(raw) != n_agents:
                raise ValueError(
                    f"action_names: needs one sequence of names per agent ({n_agents} in all), got {raw!r}"
                )
            checked = []
            for i, names in enumerate(raw):
                got = _check_names(names, actions[i], f"action_names[{i}]", f"action of agent {i}")
                if got is None:
                    raise ValueError(f"action_names[{i}]: must list {actions[i]} strings, not None")
                checked.append(got)
            action_names = tuple(checked)
        if not isinstance(self.name, str):
            raise ValueError(f"name: must be a string, got {self.name!r}")

        for array in (rewards, transitions, initial):
            array.setflags(write=False)
        object.__setattr__(self, "rewards", rewards)
        object.__setattr__(self, "transitions", transitions)
        object.__setattr__(self, "initial", initial)
        object.__setattr__(self, "gamma", gamma_f)
        object.__setattr__(self, "state_names", state_names)
        object.__setattr__(self, "agent_names", agent_names)
        object.__setattr__(self, "action_names", action_names)

    # -----------------------------------------------------------------------------------------------
    # Sizes
    # ------------------------------------------------------------------------------------------------

    @property
    def n_agents(self) -> int:
        """N, the number of agents."""
        return int(self.rewards.shape[0])

    @property
    def n_states(self) -> int:
        """S, the number of states."""
        return int(self.rewards.shape[1])

    @property
    def action_counts(self) -> tuple[int, ...]:
        """(A_1, ..., A_N), the size of each agent's action set."""
        return tuple(int(a) for a in self.rewards.shape[2:])

    @property
    def n_joint_actions(self) -> int:
        """|A| = A_1 * ... * A_N."""
        return math.prod(self.action_counts)

    # -----------------------------------------------------------------------------------------------
    # Equality
    # ------------------------------------------------------------------------------------------------

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Game):
            return NotImplemented
        return (
            self.gamma == other.gamma
            and self.name == other.name
            and self.state_names == other.state_names
            and self.agent_names == other.agent_names
            and self.action_names == other.action_names
            and self.rewards.shape == other.rewards.shape
            and bool(np.array_equal(self.rewards, other.rewards))
            and bool(np.array_equal(self.transitions, other.transitions))
            and bool(np.array_equal(self.initial, other.initial))
        )

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return (
            f"Game(name={self.name!r}, n_agents={self.n_agents}, n_states={self.n_states}, "
            f"action_counts={self.action_counts}, gamma={self.gamma!r})"
        )

    # -----------------------------------------------------------------------------------------------
    # Views for solvers
    # ------------------------------------------------------------------------------------------------

    def agent_view(self, agent: int) -> AgentView:
        """Agent ``agent``'s view of the game: its own action against the others' joint action.

        The others' joint action ``b`` ranges over ``A_{-i} = prod_{j != i} A_j`` values, enumerated in C
        order over the other agents taken in increasing index (the last other agent varies fastest).

        Args:
            agent: the agent index ``i``, ``0 <= i < N``.

        Returns:
            An :class:`AgentView` with ``rewards`` of shape ``(S, A_i, A_{-i})`` and ``transitions`` of shape
            ``(S, A_i, A_{-i}, S)``.
        """
        i = self._check_agent(agent)
        n, s = self.n_agents, self.n_states
        others = tuple(j for j in range(n) if j != i)
        own = self.action_counts[i]
        n_other = math.prod(self.action_counts[j] for j in others)
        rewards = np.moveaxis(self.rewards[i], 1 + i, 1).reshape(s, own, n_other).copy()
        transitions = np.moveaxis(self.transitions, 1 + i, 1).reshape(s, own, n_other, s).copy()
        rewards.setflags(write=False)
        transitions.setflags(write=False)
        return AgentView(
            agent=i,
            others=others,
            action_counts=self.action_counts,
            rewards=rewards,
            transitions=transitions,
        )

    def _check_agent(self, agent: int) -> int:
        if isinstance(agent, bool) or not isinstance(agent, numbers.Integral):
            raise ValueError(f"agent: must be an integer index in [0, {self.n_agents}), got {agent!r}")
        if not 0 <= int(agent) < self.n_agents:
            raise ValueError(f"agent: index {agent} out of range, the game has {self.n_agents} agents")
        return int(agent)

    # -----------------------------------------------------------------------------------------------
    # Transformations
    # ------------------------------------------------------------------------------------------------

    def with_rewards(self, rewards: Any) -> Game:
        """The same game with ``rewards`` (shape ``(N, S, A_1, ..., A_N)``) in place of the current ones."""
        return dataclasses.replace(self, rewards=rewards)

    def relabel(
        self,
        state_perm: Sequence[int] | np.ndarray | None = None,
        action_perms: Sequence[Sequence[int] | np.ndarray | None] | None = None,
    ) -> Game:
        """The same game with its states and each agent's actions renumbered.

        Convention (that of numpy fancy indexing): new state ``k`` is old state ``state_perm[k]``, and new
        action ``b`` of agent ``i`` is old action ``action_perms[i][b]``. Hence, with ``σ = state_perm`` and
        ``τ_i = action_perms[i]``::

            new.rewards[j, k, b_1, ..., b_N]         = old.rewards[j, σ[k], τ_1[b_1], ..., τ_N[b_N]]
            new.transitions[k, b_1, ..., b_N, k']    = old.transitions[σ[k], τ_1[b_1], ..., τ_N[b_N], σ[k']]
            new.initial[k]                           = old.initial[σ[k]]

        and names follow their states and actions. A policy ``π`` of the old game corresponds to
        ``π_i[σ][:, τ_i]`` in the new one, with the same values state by state.

        Args:
            state_perm: a permutation of ``range(S)``, or None to keep the states.
            action_perms: None, or ``N`` entries, each a permutation of ``range(A_i)`` or None to keep agent
                ``i``'s actions.
        """
        n, s, counts = self.n_agents, self.n_states, self.action_counts
        sigma = np.arange(s) if state_perm is None else _check_permutation(state_perm, s, "state_perm")
        if action_perms is None:
            taus = [np.arange(a) for a in counts]
        else:
            if isinstance(action_perms, str) or len(action_perms) != n:
                raise ValueError(f"action_perms: needs one entry (a permutation or None) per agent ({n}), "
                                 f"got {action_perms!r}")
            taus = [
                np.arange(counts[i]) if p is None else _check_permutation(p, counts[i], f"action_perms[{i}]")
                for i, p in enumerate(action_perms)
            ]
        index = np.ix_(sigma, *taus)
        rewards = np.stack([self.rewards[j][index] for j in range(n)])
        transitions = self.transitions[index][..., sigma]
        initial = self.initial[sigma]
        state_names = None if self.state_names is None else tuple(self.state_names[k] for k in sigma)
        action_names = (
            None
            if self.action_names is None
            else tuple(tuple(self.action_names[i][b] for b in taus[i]) for i in range(n))
        )
        return dataclasses.replace(
            self,
            rewards=rewards,
            transitions=transitions,
            initial=initial,
            state_names=state_names,
            action_names=action_names,
        )

    # -----------------------------------------------------------------------------------------------
    # Description
    # ------------------------------------------------------------------------------------------------

    def state_label(self, s: int) -> str:
        """The name of state ``s``, or ``"s{s}"`` when the game has no state names."""
        return self.state_names[s] if self.state_names is not None else f"s{s}"

    def agent_label(self, i: int) -> str:
        """The name of agent ``i``, or ``"agent {i}"`` when the game has no agent names."""
        return self.agent_names[i] if self.agent_names is not None else f"agent {i}"

    def describe(self) -> str:
        """A human-readable multi-line summary (printed by ``are-ref game FILE``)."""
        n, s = self.n_agents, self.n_states
        lines = [f"game: {self.name or '(unnamed)'}"]
        lines.append(f"agents: {n}" + (f" ({', '.join(self.agent_names)})" if self.agent_names else ""))
        lines.append(f"states: {s}")
        lines.append(f"joint actions: {self.n_joint_actions}")
        lines.append("actions:")
        for i, a in enumerate(self.action_counts):
            names = f" ({', '.join(self.action_names[i])})" if self.action_names is not None else ""
            lines.append(f"  {self.agent_label(i)}: {a}{names}")
        lines.append(f"discount gamma: {self.gamma!r}")
        lines.append("reward range:")
        for i in range(n):
            lo, hi = float(self.rewards[i].min()), float(self.rewards[i].max())
            lines.append(f"  {self.agent_label(i)}: [{lo:.6g}, {hi:.6g}]")
        deterministic = bool((self.transitions.max(axis=-1) >= 1.0 - PROB_ATOL).all())
        lines.append(f"transitions: {'deterministic' if deterministic else 'stochastic'}")
        absorbing = [k for k in range(s) if bool((self.transitions[k, ..., k] >= 1.0 - PROB_ATOL).all())]
        shown = ", ".join(self.state_label(k) for k in absorbing[:10])
        shown += ", ..." if len(absorbing) > 10 else ""
        lines.append(f"absorbing states: {len(absorbing)}" + (f" ({shown})" if absorbing else ""))
        support = np.flatnonzero(self.initial > 0)
        head = f"initial distribution: support {len(support)} of {s} states"
        if np.all(self.initial[support] == self.initial[support[0]]) and len(support) > 1:
            head += ", uniform on it"
        shown = ", ".join(f"{self.state_label(int(k))}: {self.initial[k]:.4g}" for k in support[:5])
        if len(support) > 5:
            shown += ", ..."
        lines.append(f"{head} ({shown})")
        return "\n".join(lines)

    # -----------------------------------------------------------------------------------------------
    # Files
    # ------------------------------------------------------------------------------------------------

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the game to ``path``: ``.json`` (human-writable) or ``.npz`` (compressed, for large games).

        The format is described in ``docs/game-format.md`` (:mod:`are_ref.game_format`); :func:`load_game` reads
        both back bit for bit. The file is written atomically.

        Raises:
            ValueError: if the suffix is neither ``.json`` nor ``.npz``.
        """
        write_game_file(path, self._file_fields())

    def _file_fields(self) -> dict[str, Any]:
        """The fields a game file stores (:mod:`are_ref.game_format`)."""
        return {"name": self.name, "agent_names": self.agent_names, "action_names": self.action_names,
                "state_names": self.state_names, "gamma": self.gamma, "initial": self.initial,
                "rewards": self.rewards, "transitions": self.transitions}

    def _to_json(self) -> str:
        """The ``.json`` text :meth:`save` writes."""
        return game_json(self._file_fields())


@dataclass(frozen=True)
class AgentView:
    """Agent ``i``'s view of a game: its own action ``a_i`` against the others' joint action ``b``.

    ``b`` enumerates ``A_{-i}`` in C order over ``others`` (the other agents in increasing index), so that
    ``rewards[s, a_i, b] = R_i(s, a)`` and ``transitions[s, a_i, b, s'] = P(s' | s, a)`` where ``a`` is the
    joint action made of ``a_i`` and ``b``.

    Attributes:
        agent: the agent index ``i``.
        others: the other agents' indices, increasing.
        action_counts: ``(A_1, ..., A_N)`` of the game.
        rewards: float64, shape ``(S, A_i, A_{-i})``, read-only.
        transitions: float64, shape ``(S, A_i, A_{-i}, S)``, read-only.
    """

    agent: int
    others: tuple[int, ...]
    action_counts: tuple[int, ...]
    rewards: np.ndarray
    transitions: np.ndarray

    @property
    def n_own_actions(self) -> int:
        """A_i."""
        return self.action_counts[self.agent]

    @property
    def n_other_actions(self) -> int:
        """A_{-i} = prod_{j != i} A_j (1 when N = 1)."""
        return int(self.rewards.shape[2])

    def joint_other(self, policy: Sequence[np.ndarray]) -> np.ndarray:
        """The product distribution of the others' joint action under a joint policy.

        .. math::  q(b \\mid s) = \\prod_{j \\ne i} \\pi_j(b_j \\mid s)

        Args:
            policy: ``N`` arrays, ``policy[j]`` of shape ``(S, A_j)``. Agent ``i``'s own entry is
                shape-checked but not used. Rows are not checked to be distributions (see
                :func:`validate_policy`).

        Returns:
            float64 array of shape ``(S, A_{-i})``, in the C order of :class:`AgentView`. With ``N = 1`` it is
            a column of ones.
        """
        n = len(self.action_counts)
        n_states = int(self.rewards.shape[0])
        if isinstance(policy, np.ndarray) or len(policy) != n:
            raise ValueError(f"policy: needs a list of {n} per-agent arrays, got {type(policy).__name__} "
                             f"of length {len(policy)}")
        arrays = []
        for j, pj in enumerate(policy):
            arr = np.asarray(pj, dtype=np.float64)
            if arr.shape != (n_states, self.action_counts[j]):
                raise ValueError(
                    f"policy[{j}]: must have shape (S, A_{j + 1}) = {(n_states, self.action_counts[j])}, "
                    f"got {arr.shape}"
                )
            arrays.append(arr)
        q = np.ones((n_states, 1))
        for j in self.others:
            q = (q[:, :, None] * arrays[j][:, None, :]).reshape(n_states, -1)
        return q


def validate_policy(game: Game, policy: Sequence[Any]) -> list[np.ndarray]:
    """Check a joint Markov policy for ``game`` and return float64 copies of its parts.

    Args:
        game: the game.
        policy: ``N`` arrays, ``policy[i][s, a_i] = π_i(a_i | s)``, each of shape ``(S, A_i)`` with rows in
            the simplex (entries >= 0, sums within :data:`PROB_ATOL` of 1).

    Returns:
        A list of ``N`` new float64 arrays of shapes ``(S, A_i)``.

    Raises:
        ValueError: naming the agent, the state and the problem.
    """
    n, s = game.n_agents, game.n_states
    if isinstance(policy, np.ndarray | str) or not isinstance(policy, Sequence) or len(policy) != n:
        raise ValueError(f"policy: needs a list of {n} per-agent arrays of shapes (S, A_i), got {policy!r}")
    out = []
    for i, part in enumerate(policy):
        field = f"policy[{i}]"
        arr = _as_float_array(part, field)
        shape = (s, game.action_counts[i])
        if arr.shape != shape:
            raise ValueError(f"{field}: must have shape (S, A_{i + 1}) = {shape}, got {arr.shape}")
        _check_rows(arr, field, "(s,)")
        out.append(arr)
    return out


# --------------------------------------------------------------------------------------------------
# Loading
# ----------------------------------------------------------------------------------------------------

def load_game(path: str | os.PathLike[str]) -> Game:
    """Read a game written by :meth:`Game.save` or by hand (``docs/game-format.md``).

    The format is chosen by the suffix, ``.json`` or ``.npz`` (:func:`are_ref.game_format.read_game_file`).

    Raises:
        ValueError: for an unknown suffix, an unreadable file, a missing or unknown field, a field of the
            wrong type or nested-list shape, an unknown format version, or an invalid game; the message starts
            with the path and names the field.
    """
    fields = read_game_file(path)
    try:
        return Game(**fields)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc
