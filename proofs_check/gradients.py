r"""Eq. 17–19: the paper's policy gradients against exact gradients on small games.

Setting (Eq. 14–15, Alg. 1). Each agent j has softmax logits θ_j (S, A_j): π_j = softmax(θ_j). Its
perturbation δ_j is additive, π̃_j = π_j + δ_j, and must keep π̃_j on the simplex. Two parameterisations:

- ``additive`` (δ depends on ω only, as the derivation of A.5 assumes, ∇_θ δ = 0):
  δ_j(· | s) = c_j(s)·(softmax(ω_j(s)) − 1/A_j), with the constant c_j(s) = 0.9·A_j·min_a π_j(a | s) fixed at
  the point where the gradient is taken, so that π_j + δ_j ≥ 0.1·min π_j > 0 there;
- ``mixture`` (the natural way to stay on the simplex for every θ): δ_j = ε (softmax(ω_j) − π_j), ε = 0.3, so
  π̃_j = (1 − ε) π_j + ε softmax(ω_j). Here δ depends on θ.

The transition model is P_ξ(· | s, a) = softmax(ξ(s, a)). The objective is J_i = Σ_s μ₀(s) V_i(s) with V_i the
exact value of the joint strategy π̃ under P_ξ: V = (I − γ P_π̃)⁻¹ r_π̃. Two readings of whose play is
perturbed:

- ``own-perturbed``: every agent acts from π̃_j, its own included (Alg. 1 line 9; what A.5's
  ∇ log π̃(a | s) = ∇ log(π_i + δ_i) needs);
- ``eq15``: Eq. 15 literally, agent i acts from π_i and the others from π_j + δ_j.

The paper's estimators are evaluated as exact expectations under the distribution the derivation assumes: ζ(s)
the discounted visitation Σ_t γ^t Pr(s_t = s) of π̃ from μ₀ (unnormalised, as defined under Eq. 17), a ∼ π̃(·
| s), and Q_ψ the exact Q-function of π̃ (a perfect critic):

- Eq. 17: Σ_{s,a} ζ(s) π̃(a|s) [π_i/(π_i + δ_i)](a_i|s) ∇_θ log π_i(a_i|s) Q(s, a);
- Eq. 18: Σ_{s,a} ζ(s) π̃(a|s) ∇_ω δ_i(a_i|s) / (π_i + δ_i)(a_i|s) Q(s, a);
- Eq. 19: the REINFORCE estimate over sampled trajectories of length T of (Σ_t ∇_ξ log P_ξ(s_{t+1}|s_t,
  a_t))·G,
  G = Σ_{t<T} γ^t r_t, whose expectation is the gradient of the T-step objective J_T.

Exact gradients come from torch autograd (float64) of the exact objective; the tests check them against
central finite differences. Relative error: ‖ĝ − g‖₂ / max(‖g‖₂, 1e-12).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from are_ref import games
from are_ref.game import Game
from proofs_check.verdict import Verdict

__all__ = [
    "GradientSetup",
    "make_setup",
    "objective",
    "exact_gradients",
    "paper_eq17",
    "paper_eq18",
    "derivation_steps",
    "reinforce_eq19",
    "relative_error",
    "gradient_verdict",
    "check_eq17",
    "check_eq18",
    "check_eq19",
]

Array = NDArray[np.float64]

#: relative error below which an estimator counts as exact (float64 linear algebra on tiny games)
EXACT_RTOL = 1e-8
MIXTURE_EPS = 0.3


@dataclass(frozen=True)
class GradientSetup:
    """A game, the parameters (θ, ω, ξ) and the fixed constants c_j of the additive perturbation.

    Attributes:
        game: the game (agent ``agent``'s objective).
        agent: i.
        theta, omega: per-agent logits, each (S, A_j).
        xi: transition logits (S, A_1, ..., A_N, S).
        c: per-agent constants of the additive δ, each (S,).
    """

    game: Game
    agent: int
    theta: tuple[Array, ...]
    omega: tuple[Array, ...]
    xi: Array
    c: tuple[Array, ...]


def _softmax(z: Array) -> Array:
    e = np.exp(z - z.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


def make_setup(
    rng: np.random.Generator, n_states: int = 3, n_actions: tuple[int, ...] = (2, 2)
) -> GradientSetup:
    """A random game with random logits; P_ξ replaces the game's kernel, ξ = log P + noise."""
    g = games.random_game(
        n_agents=len(n_actions),
        n_states=n_states,
        n_actions=list(n_actions),
        gamma=0.8,
        seed=int(rng.integers(2**31 - 1)),
    )
    theta = tuple(rng.normal(size=(n_states, a)) for a in n_actions)
    omega = tuple(rng.normal(size=(n_states, a)) for a in n_actions)
    xi = rng.normal(size=g.transitions.shape)
    c = tuple(0.9 * a * _softmax(t).min(axis=1) for a, t in zip(n_actions, theta, strict=True))
    return GradientSetup(g, 0, theta, omega, xi, c)


def _torch() -> Any:
    import torch

    torch.set_num_threads(1)
    return torch


def _perturbed(torch: Any, theta: Any, omega: Any, c: Any, kind: str) -> tuple[Any, Any]:
    """(π, π̃) of one agent in torch."""
    pi = torch.softmax(theta, dim=-1)
    sig = torch.softmax(omega, dim=-1)
    if kind == "additive":
        delta = c[:, None] * (sig - 1.0 / theta.shape[-1])
    elif kind == "mixture":
        delta = MIXTURE_EPS * (sig - pi)
    else:
        raise ValueError(f"unknown perturbation kind {kind!r}")
    return pi, pi + delta


def _joint_torch(torch: Any, parts: list[Any]) -> Any:
    S = parts[0].shape[0]
    q = torch.ones((S, 1), dtype=torch.float64)
    for p in parts:
        q = (q[:, :, None] * p[:, None, :]).reshape(S, -1)
    return q


def objective(
    setup: GradientSetup,
    reading: str,
    kind: str,
    horizon: int | None = None,
    params: dict[str, Any] | None = None,
) -> tuple[Any, dict[str, Any]]:
    """J_i as a torch scalar, and the torch leaves (θ_i, ω_i, ξ) it was built from.

    reading: "own-perturbed" or "eq15"; kind: "additive" or "mixture"; horizon: None (infinite, exact linear
    solve) or T (the T-step objective Σ_{t<T} γ^t μ_t·r_π̃).
    """
    torch = _torch()
    g = setup.game
    S, N, i = g.n_states, g.n_agents, setup.agent
    leaves = params or {
        "theta": torch.tensor(setup.theta[i], dtype=torch.float64, requires_grad=True),
        "omega": torch.tensor(setup.omega[i], dtype=torch.float64, requires_grad=True),
        "xi": torch.tensor(setup.xi, dtype=torch.float64, requires_grad=True),
    }
    parts = []
    for j in range(N):
        th = leaves["theta"] if j == i else torch.tensor(setup.theta[j], dtype=torch.float64)
        om = leaves["omega"] if j == i else torch.tensor(setup.omega[j], dtype=torch.float64)
        pi, pt = _perturbed(torch, th, om, torch.tensor(setup.c[j], dtype=torch.float64), kind)
        parts.append(pi if (reading == "eq15" and j == i) else pt)
    if reading not in ("own-perturbed", "eq15"):
        raise ValueError(f"unknown reading {reading!r}")
    joint = _joint_torch(torch, parts)  # (S, |A|)
    R = torch.tensor(g.rewards[i].reshape(S, -1), dtype=torch.float64)
    P = torch.softmax(leaves["xi"], dim=-1).reshape(S, -1, S)
    r = (joint * R).sum(dim=1)
    Pm = torch.einsum("sa,sat->st", joint, P)
    mu = torch.tensor(g.initial, dtype=torch.float64)
    if horizon is None:
        V = torch.linalg.solve(torch.eye(S, dtype=torch.float64) - g.gamma * Pm, r)
        J = mu @ V
    else:
        J = torch.zeros((), dtype=torch.float64)
        d = mu
        for t in range(horizon):
            J = J + (g.gamma**t) * (d @ r)
            d = d @ Pm
    return J, leaves


def exact_gradients(
    setup: GradientSetup, reading: str, kind: str, horizon: int | None = None
) -> dict[str, Array]:
    """∇_{θ_i}, ∇_{ω_i}, ∇_ξ of J_i (autograd), and J itself under key "J"."""
    torch = _torch()
    J, leaves = objective(setup, reading, kind, horizon)
    gt, go, gx = torch.autograd.grad(J, [leaves["theta"], leaves["omega"], leaves["xi"]], allow_unused=True)
    z = {"theta": gt, "omega": go, "xi": gx}
    out = {k: (np.zeros(leaves[k].shape) if v is None else v.detach().numpy().copy()) for k, v in z.items()}
    out["J"] = np.asarray(float(J.detach()))
    return out


@dataclass(frozen=True)
class _Pieces:
    """Exact ζ, π̃, Q and the agent's own π, δ (numpy)."""

    zeta: Array  # (S,)
    joint: Array  # (S, A_1, ..., A_N)
    Q: Array  # (S, A_1, ..., A_N)
    pi_i: Array  # (S, A_i)
    delta_i: Array  # (S, A_i)
    sig_i: Array  # (S, A_i) softmax(ω_i)
    J: float


def _pieces(setup: GradientSetup, reading: str, kind: str) -> _Pieces:
    g = setup.game
    S, N, i = g.n_states, g.n_agents, setup.agent
    parts = []
    pi_i = delta_i = sig_i = np.zeros(0)
    for j in range(N):
        pi = _softmax(setup.theta[j])
        sig = _softmax(setup.omega[j])
        delta = (
            setup.c[j][:, None] * (sig - 1.0 / pi.shape[1])
            if kind == "additive"
            else MIXTURE_EPS * (sig - pi)
        )
        if j == i:
            pi_i, delta_i, sig_i = pi, delta, sig
        parts.append(pi if (reading == "eq15" and j == i) else pi + delta)
    joint = np.ones((S, 1))
    for p in parts:
        joint = (joint[:, :, None] * p[:, None, :]).reshape(S, -1)
    R = g.rewards[i].reshape(S, -1)
    P = _softmax(setup.xi).reshape(S, -1, S)
    r = (joint * R).sum(axis=1)
    Pm = np.einsum("sa,sat->st", joint, P)
    M = np.linalg.inv(np.eye(S) - g.gamma * Pm)
    V = M @ r
    zeta = g.initial @ M
    Q = R + g.gamma * np.einsum("sat,t->sa", P, V)
    shape = (S, *g.action_counts)
    return _Pieces(zeta, joint.reshape(shape), Q.reshape(shape), pi_i, delta_i, sig_i, float(g.initial @ V))


def _own_axis(arr: Array, agent: int) -> Array:
    """Sum a (S, A_1, ..., A_N) array over every action axis except agent's: (S, A_i)."""
    axes = tuple(1 + j for j in range(arr.ndim - 1) if j != agent)
    return arr.sum(axis=axes)


def paper_eq17(setup: GradientSetup, reading: str, kind: str, *, ratio: bool = True) -> Array:
    """Eq. 17 as an exact expectation; ``ratio=False`` drops π/(π + δ) (a deliberately wrong variant)."""
    p = _pieces(setup, reading, kind)
    i = setup.agent
    w = p.zeta[:, None] * _own_axis(p.joint * p.Q, i)  # Σ_{a_{-i}} ζ π̃ Q, (S, A_i)
    fac = p.pi_i / (p.pi_i + p.delta_i) if ratio else np.ones_like(p.pi_i)
    # ∇_{θ(s, ·)} log π_i(a_i|s) = e_{a_i} − π_i(·|s)
    coef = w * fac  # (S, A_i): weight of each a_i
    return coef - coef.sum(axis=1, keepdims=True) * p.pi_i


def paper_eq18(setup: GradientSetup, reading: str, kind: str) -> Array:
    """Eq. 18 as an exact expectation: Σ ζ π̃ ∇_ω δ_i(a_i|s) / (π_i + δ_i) Q."""
    p = _pieces(setup, reading, kind)
    i = setup.agent
    w = p.zeta[:, None] * _own_axis(p.joint * p.Q, i)
    scale = setup.c[i][:, None] if kind == "additive" else MIXTURE_EPS
    # ∇_{ω(s, ·)} δ_i(a_i|s) = scale·σ(a_i)(e_{a_i} − σ)
    coef = w * scale * p.sig_i / (p.pi_i + p.delta_i)
    return coef - coef.sum(axis=1, keepdims=True) * p.sig_i


def derivation_steps(setup: GradientSetup, kind: str = "additive") -> dict[str, float]:
    """The two steps of A.5 that do not hold, as relative errors (own-perturbed reading).

    - "J = Σ ζ(s,a) Q(s,a)": |Σ_{s,a} ζ(s) π̃(a|s) Q(s,a) − J| / |J| (the true identity is J = Σ ζ π̃ R);
    - "∇ log ζ(s,a) = ∇ log π̃(a|s)": ‖Σ ∇_θ[ζ(s)π̃(a|s)]·Q − Σ ζ π̃ ∇_θ log π̃ · Q‖ / ‖second‖, with Q
      held fixed (the state-visitation gradient ∇ζ(s) is what the step drops).
    """
    torch = _torch()
    p = _pieces(setup, "own-perturbed", kind)
    step1 = abs(float(np.sum(p.zeta[:, None] * (p.joint * p.Q).reshape(len(p.zeta), -1))) - p.J) / abs(p.J)
    g = setup.game
    S, N, i = g.n_states, g.n_agents, setup.agent
    th = torch.tensor(setup.theta[i], dtype=torch.float64, requires_grad=True)
    parts = []
    for j in range(N):
        t = th if j == i else torch.tensor(setup.theta[j], dtype=torch.float64)
        _, pt = _perturbed(
            torch,
            t,
            torch.tensor(setup.omega[j], dtype=torch.float64),
            torch.tensor(setup.c[j], dtype=torch.float64),
            kind,
        )
        parts.append(pt)
    joint = _joint_torch(torch, parts)
    P = torch.softmax(torch.tensor(setup.xi, dtype=torch.float64), dim=-1).reshape(S, -1, S)
    Pm = torch.einsum("sa,sat->st", joint, P)
    mu = torch.tensor(g.initial, dtype=torch.float64)
    zeta = torch.linalg.solve((torch.eye(S, dtype=torch.float64) - g.gamma * Pm).T, mu)
    Qt = torch.tensor(p.Q.reshape(S, -1), dtype=torch.float64)
    total = (zeta[:, None] * joint * Qt).sum()
    (grad_zq,) = torch.autograd.grad(total, [th])
    g17 = paper_eq17(setup, "own-perturbed", kind)
    step2 = relative_error(grad_zq.numpy(), g17)
    return {"J = Σ ζ(s,a) Q(s,a)": step1, "∇ log ζ(s,a) = ∇ log π̃(a|s)": step2}


def relative_error(estimate: Array, exact: Array) -> float:
    """‖ĝ − g‖₂ / max(‖g‖₂, 1e-12)."""
    e = np.asarray(estimate, dtype=np.float64).ravel()
    g = np.asarray(exact, dtype=np.float64).ravel()
    return float(np.linalg.norm(e - g)) / max(float(np.linalg.norm(g)), 1e-12)


def gradient_verdict(estimate: Array, exact: Array, rtol: float = EXACT_RTOL) -> str:
    """'holds' if the relative error is ≤ rtol, else 'fails'."""
    return "holds" if relative_error(estimate, exact) <= rtol else "fails"


def reinforce_eq19(
    setup: GradientSetup, reading: str, kind: str, horizon: int, n_traj: int, rng: np.random.Generator
) -> tuple[Array, Array]:
    """Eq. 19 by sampling: mean and standard error of (Σ_t ∇_ξ log P_ξ(s_{t+1}|s_t, a_t))·G over trajectories.

    Trajectories of length T from μ₀ under π̃ and P_ξ; G = Σ_{t<T} γ^t r_t. ∇_ξ log P_ξ(s'|s, a) is
    e_{s'} − P_ξ(·|s, a) in the block (s, a). Returns (mean, s.e.), each of the shape of ξ.
    """
    g = setup.game
    p = _pieces(setup, reading, kind)
    S = g.n_states
    joint = p.joint.reshape(S, -1)
    A = joint.shape[1]
    R = g.rewards[setup.agent].reshape(S, -1)
    P = _softmax(setup.xi).reshape(S, A, S)
    s = rng.choice(S, size=n_traj, p=g.initial)
    score = np.zeros((n_traj, S, A, S))
    G = np.zeros(n_traj)
    idx = np.arange(n_traj)
    cj = np.cumsum(joint, axis=1)
    cP = np.cumsum(P, axis=2)
    for t in range(horizon):
        a = np.minimum((rng.random(n_traj)[:, None] > cj[s]).sum(axis=1), A - 1)
        G += g.gamma**t * R[s, a]
        s2 = np.minimum((rng.random(n_traj)[:, None] > cP[s, a]).sum(axis=1), S - 1)
        score[idx, s, a, :] -= P[s, a]
        score[idx, s, a, s2] += 1.0
        s = s2
    samples = score * G[:, None, None, None]
    mean = samples.mean(axis=0)
    se = samples.std(axis=0, ddof=1) / np.sqrt(n_traj)
    shape = setup.xi.shape
    return mean.reshape(shape), se.reshape(shape)


# ----------------------------------------------------------------------------------------------------------


def _setups(seed: int, count: int) -> list[GradientSetup]:
    rng = np.random.default_rng(seed)
    shapes = [(3, (2, 2)), (2, (3, 2)), (3, (2, 3)), (2, (2, 2, 2))]
    return [make_setup(rng, *shapes[k % len(shapes)]) for k in range(count)]


def _grad_readings(claim: str, setups: list[GradientSetup]) -> list[Verdict]:
    out = []
    key = "theta" if claim == "eq17" else "omega"
    paper = paper_eq17 if claim == "eq17" else paper_eq18
    for reading, kind in (("own-perturbed", "additive"), ("own-perturbed", "mixture"), ("eq15", "additive")):
        errs = []
        for st in setups:
            exact = exact_gradients(st, reading, kind)[key]
            errs.append(relative_error(paper(st, reading, kind), exact))
        e = float(max(errs))
        verdict = "holds" if e <= EXACT_RTOL else "fails"
        what = {
            (
                "own-perturbed",
                "additive",
            ): "every agent acts from π̃ = π + δ, δ = c(softmax(ω) − 1/A) (∇_θ δ = 0)",
            (
                "own-perturbed",
                "mixture",
            ): "every agent acts from π̃ = (1−ε)π + ε softmax(ω), i.e. δ depends on θ",
            ("eq15", "additive"): "Eq. 15: agent i acts from π_i, only the others from π_j + δ_j",
        }[(reading, kind)]
        extra = ""
        if claim == "eq18" and reading == "eq15":
            extra = " (J_i does not depend on ω_i at all under Eq. 15, so the exact gradient is 0)"
        out.append(
            Verdict(
                claim,
                f"{reading}/{kind}",
                verdict,  # type: ignore[arg-type]
                e,
                f"{what}: largest relative error of the paper's estimator (as an exact expectation under the "
                f"discounted visitation of π̃, exact Q) against the exact gradient, over {len(setups)} "
                "games: "
                f"{e:.2e} (evidence){extra}.",
                None,
            )
        )
    return out


def check_eq17(*, quick: bool = False, seed: int = 0, out_dir: str | Path | None = None) -> list[Verdict]:
    """Eq. 17 (∇_θ with the ratio π/(π + δ)) under each reading, and the two steps of A.5 that do not hold."""
    setups = _setups(seed + 17, 3 if quick else 12)
    out = _grad_readings("eq17", setups)
    steps: dict[str, list[float]] = {}
    for st in setups:
        for k, v in derivation_steps(st).items():
            steps.setdefault(k, []).append(v)
    for k, vals in steps.items():
        e = float(min(vals))
        out.append(
            Verdict(
                "eq17",
                f"derivation step: {k}",
                "holds" if max(vals) <= EXACT_RTOL else "fails",
                e,
                f"Appendix A.5's step, own-perturbed/additive: smallest relative error over {len(vals)} "
                "games "
                f"{e:.3g} (evidence), largest {max(vals):.3g}; the final Eq. 17 is still exact (it is the "
                "policy "
                f"gradient theorem, Q carrying the future) although this step is not.",
                None,
            )
        )
    return out


def check_eq18(*, quick: bool = False, seed: int = 0, out_dir: str | Path | None = None) -> list[Verdict]:
    """Eq. 18 (∇_ω of the interaction adversary) under each reading."""
    return _grad_readings("eq18", _setups(seed + 18, 3 if quick else 12))


def check_eq19(*, quick: bool = False, seed: int = 0, out_dir: str | Path | None = None) -> list[Verdict]:
    """Eq. 19 (the likelihood-ratio gradient for ξ): unbiased for the T-step objective, biased ~γ^T for J."""
    rng = np.random.default_rng(seed + 19)
    setup = make_setup(rng, 2, (2, 2))
    T = 12 if quick else 20
    n_traj = 20000 if quick else 200000
    exact_T = exact_gradients(setup, "own-perturbed", "additive", horizon=T)["xi"]
    exact_inf = exact_gradients(setup, "own-perturbed", "additive")["xi"]
    mean, se = reinforce_eq19(setup, "own-perturbed", "additive", T, n_traj, rng)
    z = np.abs(mean - exact_T) / np.maximum(se, 1e-300)
    live = se > 0
    zmax = float(np.max(z[live])) if np.any(live) else 0.0
    rel = relative_error(mean, exact_T)
    # truncation bias against the infinite-horizon gradient, as a function of T
    Ts = (5, 10, 20, 40)
    bias = [
        relative_error(exact_gradients(setup, "own-perturbed", "additive", horizon=t)["xi"], exact_inf)
        for t in Ts
    ]
    rate = float(np.polyfit(np.asarray(Ts, dtype=float), np.log(bias), 1)[0])
    lg = float(np.log(setup.game.gamma))
    out = [
        Verdict(
            "eq19",
            f"REINFORCE vs ∇J_T (T = {T})",
            "holds" if zmax <= 5.0 else "fails",
            zmax,
            f"{n_traj} sampled trajectories: largest |estimate − exact ∇_ξ J_T| / s.e. over the "
            f"{int(live.sum())} "
            f"live components = {zmax:.2f} (evidence; ≤ 5 expected), relative error {rel:.2e}: unbiased for "
            "the "
            f"T-step objective.",
            None,
        ),
        Verdict(
            "eq19",
            "∇J_T vs ∇J (the ≈ of Eq. 19)",
            "holds" if rate <= 0.8 * lg else "fails",
            bias[Ts.index(20)],
            f"relative bias of the T-step gradient against the infinite-horizon one: "
            f"{', '.join(f'T={t}: {b:.2e}' for t, b in zip(Ts, bias, strict=True))} (evidence: T = 20); it "
            "decays "
            f"at rate {rate:.3f} per step against log γ = {lg:.3f}.",
            None,
        ),
    ]
    return out
