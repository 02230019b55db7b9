"""Shared pieces of the audit's checks: random problems, counterexample files, plotting setup."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from are_ref import games
from are_ref.game import Game
from are_ref.spec import UncertaintySpec
from proofs_check.operators import AgentProblem
from proofs_check.verdict import atomic_write_text

__all__ = [
    "RandomCase",
    "random_case",
    "case_sizes",
    "save_counterexample",
    "slug",
    "plt_module",
]

#: game sizes (S, own actions k, the other agent's actions n), smallest first
SIZES: tuple[tuple[int, int, int], ...] = (
    (2, 1, 2),
    (2, 2, 2),
    (3, 1, 2),
    (3, 2, 2),
    (2, 2, 3),
    (3, 2, 3),
    (4, 2, 2),
    (2, 3, 3),
)


@dataclass(frozen=True)
class RandomCase:
    """A random two-agent game, a joint policy and a spec: agent 0's robust problem.

    Attributes:
        game: the game (agent 0 audited; agent 1 the other).
        policy: the joint policy (agent 0's row is x, agent 1's is the nominal ν).
        spec: the uncertainty spec (structure field unused by the checks).
        problem: agent 0's :class:`AgentProblem`.
    """

    game: Game
    policy: tuple[NDArray[np.float64], ...]
    spec: UncertaintySpec
    problem: AgentProblem

    @property
    def x(self) -> NDArray[np.float64]:
        return self.policy[0]

    @property
    def size(self) -> int:
        """S · |A|: the order in which counterexamples count as smaller."""
        return self.game.n_states * self.game.n_joint_actions


def case_sizes(count: int) -> list[tuple[int, int, int]]:
    """``count`` sizes cycling through :data:`SIZES` from the smallest."""
    return [SIZES[i % len(SIZES)] for i in range(count)]


def random_case(
    rng: np.random.Generator,
    size: tuple[int, int, int],
    family: str,
    *,
    gamma: float = 0.7,
    rho_int: float | None = None,
    rho_env: float | None = None,
    interaction: bool = True,
    environment: bool = True,
    concentration: float = 1.0,
) -> RandomCase:
    """A seeded random case of the given size; radii drawn log-uniform in [0.05, 0.8] unless given."""
    S, k, n = size
    seed = int(rng.integers(0, 2**31 - 1))
    game = games.random_game(
        n_agents=2, n_states=S, n_actions=[k, n], gamma=gamma, seed=seed, concentration=concentration
    )
    x = rng.dirichlet(np.ones(k), size=S)
    nu = rng.dirichlet(np.ones(n), size=S)
    ri = float(np.exp(rng.uniform(np.log(0.05), np.log(0.8)))) if rho_int is None else rho_int
    re = float(np.exp(rng.uniform(np.log(0.05), np.log(0.8)))) if rho_env is None else rho_env
    spec = UncertaintySpec(
        family=family,
        rho_int=ri if interaction else None,
        rho_env=re if environment else None,
    )
    policy = (x, nu)
    return RandomCase(game, policy, spec, AgentProblem.from_game(game, list(policy), 0, spec))


def slug(text: str) -> str:
    """A file-name-safe version of a claim/reading label."""
    return "".join(c if c.isalnum() or c in "-_." else "-" for c in text).strip("-")


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.floating | np.integer):
        return value.item()
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def save_counterexample(
    out_dir: str | Path | None,
    name: str,
    game: Game,
    witness: dict[str, Any],
    policy: Sequence[NDArray[np.float64]] | None = None,
    spec: UncertaintySpec | None = None,
) -> str | None:
    """Save ``game`` as ``out_dir/counterexamples/NAME.json`` (``Game.save``) and a witness beside it.

    The witness ``NAME.witness.json`` holds what else is needed to re-check the claim (the policy, the spec,
    value functions, the numbers found). Returns the game file's path, or None when ``out_dir`` is None.
    """
    if out_dir is None:
        return None
    folder = Path(out_dir) / "counterexamples"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{slug(name)}.json"
    tmp = folder / f".{slug(name)}.tmp.json"
    game.save(tmp)
    tmp.replace(path)
    full: dict[str, Any] = {"game": path.name}
    if policy is not None:
        full["policy"] = [np.asarray(p) for p in policy]
    if spec is not None:
        full["spec"] = {
            "family": spec.family,
            "rho_int": spec.rho_int,
            "rho_env": spec.rho_env,
            "structure": spec.structure,
        }
    full.update(witness)
    atomic_write_text(folder / f"{slug(name)}.witness.json", json.dumps(_jsonable(full), indent=2) + "\n")
    return str(path)


def plt_module() -> Any:
    """matplotlib.pyplot with the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
