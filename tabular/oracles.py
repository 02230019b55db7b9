"""sgamesolver as an external oracle, run in its own virtualenv (``make oracles``; issue 18).

``sgamesolver`` (Eibelshäuser & Poensgen; the QRE homotopy for stationary equilibria of stochastic games) cannot
go in the main install: its sdist needs numpy at build time and Cython < 3, and numpy 2 needs the ``np.NaN``
alias restored before the import (``shared/notes/external-oracles.md``). ``make oracles`` builds ``.venv-oracles``
with it; this module talks to that interpreter through a subprocess (JSON in, JSON out), so nothing here imports
it. It solves the *nominal* game only (both sources off).

Conventions match ours: sgamesolver's values are V = u + δ P V (not normalised by 1 − δ), its strategies
sigma[s, p, a]; ``check`` is its ``check_equilibrium`` (per state and player, the gain of the best one-shot
deviation).
"""

from __future__ import annotations

import json
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from are_ref.game import Game, validate_policy

__all__ = ["ORACLE_VENV", "OracleSolution", "oracle_python", "sgamesolver_solve", "sgamesolver_check"]

#: The oracle virtualenv built by ``make oracles`` (at the repository root).
ORACLE_VENV = Path(__file__).resolve().parents[1] / ".venv-oracles"

_SCRIPT = r"""
import json, sys, time
out_stream, sys.stdout = sys.stdout, sys.stderr  # sgamesolver reports its progress on stdout
import numpy as np
np.NaN = np.nan  # sgamesolver 1.0.2 uses the alias numpy 2 removed
import sgamesolver
req = json.load(sys.stdin)
R = np.array(req["rewards"]); P = np.array(req["transitions"]); S = P.shape[0]
game = sgamesolver.SGame([R[:, s] for s in range(S)], [P[s] for s in range(S)], req["gamma"])
out = {}
if req["op"] == "solve":
    t0 = time.perf_counter(); c0 = time.process_time()
    h = sgamesolver.homotopy.QRE(game)
    h.solver_setup()
    h.solve()
    out["seconds"] = time.perf_counter() - t0
    out["cpu_seconds"] = time.process_time() - c0
    sigma = np.nan_to_num(h.equilibrium.strategies)
    out["strategies"] = sigma.tolist()
    out["losses"] = game.check_equilibrium(sigma).tolist()
else:
    out["losses"] = game.check_equilibrium(np.array(req["strategies"])).tolist()
json.dump(out, out_stream)
"""


@dataclass(frozen=True)
class OracleSolution:
    """sgamesolver's QRE equilibrium of a nominal game.

    Attributes
    ----------
    policy : list of N float64 arrays (S, A_i)
    losses : (S, N) float64      its own one-shot-deviation check (``check_equilibrium``).
    seconds : float              wall-clock time of setup + solve inside the oracle process (import excluded).
    cpu_seconds : float          CPU time of the same.
    """

    policy: list[NDArray[np.float64]]
    losses: NDArray[np.float64]
    seconds: float
    cpu_seconds: float


def oracle_python() -> Path | None:
    """The oracle virtualenv's interpreter, or None when ``make oracles`` has not been run."""
    py = ORACLE_VENV / "bin" / "python"
    return py if py.exists() and (ORACLE_VENV / ".installed").exists() else None


def _run(request: dict[str, object], timeout: float) -> dict[str, object]:
    py = oracle_python()
    if py is None:
        raise RuntimeError(f"the sgamesolver oracle is not installed ({ORACLE_VENV} is absent): run `make oracles`")
    proc = subprocess.run([str(py), "-c", _SCRIPT], input=json.dumps(request), capture_output=True, text=True,
                          timeout=timeout, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"sgamesolver oracle failed (exit {proc.returncode}): {proc.stderr[-2000:]}")
    out = json.loads(proc.stdout)
    assert isinstance(out, dict)
    return out


def _request(game: Game, op: str) -> dict[str, object]:
    return {"op": op, "rewards": game.rewards.tolist(), "transitions": game.transitions.tolist(),
            "gamma": float(game.gamma)}


def _to_sigma(game: Game, policy: list[NDArray[np.float64]]) -> list[list[list[float]]]:
    amax = max(game.action_counts)
    sigma = np.zeros((game.n_states, game.n_agents, amax))
    for i, p in enumerate(policy):
        sigma[:, i, :p.shape[1]] = p
    out: list[list[list[float]]] = sigma.tolist()
    return out


def sgamesolver_solve(game: Game, timeout: float = 600.0) -> OracleSolution:
    """sgamesolver's QRE homotopy on the nominal ``game`` (N ≥ 2): the equilibrium, its check and its time.

    Raises:
        RuntimeError: the oracle is not installed, or it failed.
    """
    if game.n_agents < 2:
        raise ValueError(f"sgamesolver_solve: needs N >= 2 agents, got {game.n_agents}")
    out = _run(_request(game, "solve"), timeout)
    sigma = np.array(out["strategies"], dtype=np.float64)
    policy = [sigma[:, i, :a].copy() for i, a in enumerate(game.action_counts)]
    policy = [p / p.sum(axis=1, keepdims=True) for p in policy]
    return OracleSolution(policy=policy, losses=np.array(out["losses"], dtype=np.float64),
                          seconds=float(str(out["seconds"])), cpu_seconds=float(str(out["cpu_seconds"])))


def sgamesolver_check(game: Game, policy: list[NDArray[np.float64]], timeout: float = 120.0) -> NDArray[np.float64]:
    """sgamesolver's ``check_equilibrium`` of our ``policy`` on the nominal game: (S, N) one-shot gains."""
    pol = validate_policy(game, policy)
    req = _request(game, "check")
    req["strategies"] = _to_sigma(game, pol)
    out = _run(req, timeout)
    return np.array(out["losses"], dtype=np.float64)
