r"""The entropy claims: Eq. 7 (the decomposition), Eq. 8–9 at radius 0, Eq. 23 (Gaussian entropy), Eq. 27 (the
Monte Carlo joint-action entropy).

Eq. 7 writes H(s' | s) = E_{a∼π} H(s' | s, a) + H(a | s). The chain rule gives

.. math::  H(a, s' \mid s) = H(a \mid s) + H(s' \mid s, a) = H(s' \mid s) + H(a \mid s, s'),

so the right side of Eq. 7 is H(a, s' | s), and Eq. 7 is off by exactly −H(a | s, s'): it is an identity only
when the next state determines the joint action (H(a | s, s') = 0, "action-identifying" kernels).

Eq. 8–9 at ρ = 0: the KL ball {p : KL(p ‖ ν) ≤ 0} is {ν}, so the robust game reduces to the nominal one; the
entropy set {p : H(ν) − H(p) ≤ 0} holds every p at least as entropic as ν (the uniform distribution, every
permutation of ν), so its worst case is strictly below the nominal value unless ν is uniform.

Eq. 23: H(N(μ, diag σ²)) = ½ log((2πe)^d |σ²|) with |σ²| the determinant ∏ σ_k² (checked against scipy).

Eq. 27: Ĥ_K = −(1/K) Σ_k log ∏_i π_i(a_i^k) with a^k drawn from the factorised policy is an average of K
i.i.d. copies of −log p(a), whose mean is H(a | s): unbiased, with standard deviation σ/√K, σ² = Var(−log
p(a)).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from are_ref import games
from are_ref.entropy import gaussian_entropy, shannon_entropy
from are_ref.game import Game
from are_ref.spec import UncertaintySpec
from are_ref.worst_case import in_set
from proofs_check.common import plt_module, save_counterexample
from proofs_check.operators import AUDIT_FAMILIES, AgentProblem, robust_evaluation, safe_worst_case
from proofs_check.verdict import Verdict

__all__ = [
    "Eq7Terms",
    "eq7_terms",
    "action_identifying_game",
    "check_eq7",
    "radius_zero_gap",
    "check_eq89",
    "eq23_errors",
    "check_eq23",
    "MCEntropyStudy",
    "mc_entropy_study",
    "mc_estimator",
    "plugin_estimator",
    "entropy_mc_verdicts",
    "check_eq27",
]

Array = NDArray[np.float64]


# ----------------------------------------------------------------------------------------------------------
# Eq. 7


@dataclass(frozen=True)
class Eq7Terms:
    """The terms of Eq. 7 and of the chain rule, per state (each of shape (S,)).

    Attributes:
        lhs: H(s' | s), the entropy of the next-state marginal Σ_a π(a|s) P(·|s, a).
        rhs: E_a H(s' | s, a) + H(a | s), the right side of Eq. 7 (= H(a, s' | s)).
        h_a_given_next: H(a | s, s') = H(a, s' | s) − H(s' | s).
        joint: H(a, s' | s), computed directly from the joint distribution π(a|s) P(s'|s, a).
    """

    lhs: Array
    rhs: Array
    h_a_given_next: Array
    joint: Array


def eq7_terms(joint_policy: Array, transitions: Array) -> Eq7Terms:
    """The terms of Eq. 7 for a joint-action distribution (S, A) and a kernel (S, A, S)."""
    pi = np.asarray(joint_policy, dtype=np.float64)
    P = np.asarray(transitions, dtype=np.float64)
    if pi.ndim != 2 or P.ndim != 3 or P.shape[:2] != pi.shape or P.shape[2] != P.shape[0]:
        raise ValueError(f"joint_policy must be (S, A) and transitions (S, A, S); got {pi.shape}, {P.shape}")
    marginal = np.einsum("sa,sat->st", pi, P)
    lhs = shannon_entropy(marginal)
    rhs = np.einsum("sa,sa->s", pi, shannon_entropy(P)) + shannon_entropy(pi)
    joint = shannon_entropy((pi[:, :, None] * P).reshape(P.shape[0], -1))
    return Eq7Terms(lhs=lhs, rhs=rhs, h_a_given_next=joint - lhs, joint=joint)


def _joint(game: Game, policy: Sequence[Array]) -> tuple[Array, Array]:
    """π(a | s) over joint actions (S, |A|) and P (S, |A|, S) of a game."""
    S = game.n_states
    q = np.ones((S, 1))
    for p in policy:
        q = (q[:, :, None] * p[:, None, :]).reshape(S, -1)
    return q, game.transitions.reshape(S, -1, S)


def action_identifying_game(rng: np.random.Generator, n_states: int, n_actions: Sequence[int]) -> Game:
    """A random game whose rows P(·|s, a) have disjoint supports across joint actions (s' determines a).

    Needs n_states ≥ |A|: the states are split into |A| blocks, row a is a random distribution on block a.
    """
    counts = tuple(int(a) for a in n_actions)
    A = int(np.prod(counts))
    if n_states < A:
        raise ValueError(f"an action-identifying kernel needs S ≥ |A| = {A}, got S = {n_states}")
    blocks = np.array_split(np.arange(n_states), A)
    P = np.zeros((n_states, A, n_states))
    for s in range(n_states):
        for a, blk in enumerate(blocks):
            P[s, a, blk] = rng.dirichlet(np.ones(len(blk)))
    rewards = rng.uniform(-1, 1, size=(len(counts), n_states, *counts))
    return Game(
        rewards=rewards,
        transitions=P.reshape(n_states, *counts, n_states),
        gamma=0.9,
        initial=np.full(n_states, 1.0 / n_states),
        name=f"action-identifying(S={n_states}, actions={list(counts)})",
    )


def check_eq7(*, quick: bool = False, seed: int = 0, out_dir: str | Path | None = None) -> list[Verdict]:
    """Eq. 7 on random kernels (fails), action-identifying kernels (holds), and the corrected chain rule."""
    rng = np.random.default_rng(seed + 7)
    n_games = 6 if quick else 40
    configs = [(2, [2]), (2, [2, 2]), (3, [2, 2]), (4, [3, 2]), (3, [2, 2, 2])]
    worst: tuple[int, float, Game, list[Array]] | None = None
    diffs, resid = [], []
    for gi in range(n_games):
        S, acts = configs[gi % len(configs)]
        g = games.random_game(
            n_agents=len(acts), n_states=S, n_actions=acts, seed=int(rng.integers(2**31 - 1))
        )
        pol = [rng.dirichlet(np.ones(a), size=S) for a in acts]
        t = eq7_terms(*_joint(g, pol))
        d = t.lhs - t.rhs
        diffs.append(d)
        resid.append(d + t.h_a_given_next)
        size = g.n_states * g.n_joint_actions
        if worst is None or size < worst[0]:
            worst = (size, float(np.max(np.abs(d))), g, pol)
    all_d = np.concatenate(diffs)
    all_r = np.concatenate(resid)
    out = []
    assert worst is not None
    size, dev, g, pol = worst
    t = eq7_terms(*_joint(g, pol))
    path = save_counterexample(
        out_dir,
        "eq7-random-kernel",
        g,
        {
            "claim": "eq7",
            "policy_note": "joint policy: one array per agent",
            "H(s'|s)": t.lhs,
            "E_a H(s'|s,a) + H(a|s)": t.rhs,
            "H(a|s,s')": t.h_a_given_next,
        },
        policy=pol,
    )
    tol = 1e-12
    kind = "fails" if np.max(np.abs(all_d)) > tol else "holds"
    out.append(
        Verdict(
            "eq7",
            "random-kernel",
            kind,  # type: ignore[arg-type]
            float(np.max(np.abs(all_d))),
            f"over {all_d.size} states of {n_games} random games, H(s'|s) − [E_a H(s'|s,a) + H(a|s)] ranges "
            "over "
            f"[{all_d.min():.3g}, {all_d.max():.3g}] nats (evidence: the largest |difference|); it equals "
            f"−H(a|s,s') to {np.max(np.abs(all_r)):.1e}: Eq. 7's right side is H(a, s'|s).",
            path if kind == "fails" else None,
        )
    )
    # action-identifying kernels: s' determines a, H(a|s,s') = 0
    dev_ai = []
    for gi in range(max(3, n_games // 2)):
        acts = [[2], [2, 2], [3, 2]][gi % 3]
        A = int(np.prod(acts))
        g = action_identifying_game(rng, A + int(rng.integers(0, 3)), acts)
        pol = [rng.dirichlet(np.ones(a), size=g.n_states) for a in acts]
        t = eq7_terms(*_joint(g, pol))
        dev_ai.append(np.abs(t.lhs - t.rhs))
    dai = float(np.max(np.concatenate(dev_ai)))
    out.append(
        Verdict(
            "eq7",
            "action-identifying-kernel",
            "holds" if dai <= tol else "fails",
            dai,
            f"kernels whose rows have disjoint supports across joint actions ({len(dev_ai)} games): the "
            "largest "
            f"|H(s'|s) − E_a H(s'|s,a) − H(a|s)| is {dai:.1e} nats (evidence), rounding only.",
            None,
        )
    )
    r = float(np.max(np.abs(all_r)))
    out.append(
        Verdict(
            "eq7",
            "chain-rule: H(s'|s) + H(a|s,s') = E_a H(s'|s,a) + H(a|s)",
            "holds" if r <= tol else "fails",
            r,
            f"the corrected identity on the same {all_d.size} random states: largest residual {r:.1e} nats "
            f"(evidence).",
            None,
        )
    )
    return out


# ----------------------------------------------------------------------------------------------------------
# Eq. 8–9 at radius 0


def radius_zero_gap(costs: Array, nominal: Array, family: str) -> Array:
    """c·ν − min_{p ∈ U(ν, 0)} c·p per row: 0 when radius 0 reduces the set to {ν}."""
    res = safe_worst_case(
        np.asarray(costs, dtype=np.float64), np.asarray(nominal, dtype=np.float64), 0.0, family
    )
    return np.sum(np.asarray(costs) * np.asarray(nominal), axis=-1) - res.value


def check_eq89(*, quick: bool = False, seed: int = 0, out_dir: str | Path | None = None) -> list[Verdict]:
    """Eq. 8–9: does ρ = 0 reduce the robust game to the nominal one, per family and source?"""
    rng = np.random.default_rng(seed + 89)
    n_rows = 200 if quick else 2000
    n_games = 4 if quick else 20
    out: list[Verdict] = []
    for family in AUDIT_FAMILIES:
        n = 3
        nu = rng.dirichlet(np.ones(n), size=n_rows)
        c = rng.uniform(-1, 1, size=(n_rows, n))
        set_gap = radius_zero_gap(c, nu, family)
        uniform_in = bool(np.all(in_set(np.full((n_rows, n), 1.0 / n), nu, 0.0, family)))
        perm_in = bool(np.all(in_set(nu[:, ::-1], nu, 0.0, family)))
        for source in ("interaction", "environment"):
            worst: tuple[int, float, Game, tuple[Array, Array], UncertaintySpec] | None = None
            devs = []
            for gi in range(n_games):
                S, k, m = [(1, 2, 2), (2, 2, 2), (2, 1, 2), (3, 2, 2)][gi % 4]
                if source == "environment" and S == 1:
                    S = 2
                g = games.random_game(
                    n_agents=2, n_states=S, n_actions=[k, m], seed=int(rng.integers(2**31 - 1))
                )
                pol = (rng.dirichlet(np.ones(k), size=S), rng.dirichlet(np.ones(m), size=S))
                spec = UncertaintySpec(
                    family=family,
                    rho_int=0.0 if source == "interaction" else None,
                    rho_env=0.0 if source == "environment" else None,
                )
                robust = robust_evaluation(
                    AgentProblem.from_game(g, list(pol), 0, spec), pol[0], "rectangular"
                )
                nominal = robust_evaluation(
                    AgentProblem.from_game(g, list(pol), 0, UncertaintySpec.nominal()), pol[0], "rectangular"
                )
                dev = float(np.max(np.abs(robust.value - nominal.value)))
                devs.append(dev)
                size = g.n_states * g.n_joint_actions
                if dev > 1e-9 and (worst is None or (size, -dev) < (worst[0], -worst[1])):
                    worst = (size, dev, g, pol, spec)
            dmax = float(np.max(devs))
            reading = f"{family}/{source}"
            if dmax <= 1e-9:
                out.append(
                    Verdict(
                        "eq8-9",
                        reading,
                        "holds",
                        dmax,
                        f"ρ = 0 gives the nominal values: largest |V_ρ=0 − V_nominal| = {dmax:.1e} over "
                        f"{n_games} "
                        "games (evidence); at set level max |c·ν − min_U c·p| = "
                        f"{np.max(np.abs(set_gap)):.1e} on "
                        f"{n_rows} rows; the set at ρ = 0 is {{ν}}.",
                        None,
                    )
                )
                continue
            assert worst is not None
            size, dev, g, pol, spec = worst
            path = save_counterexample(
                out_dir,
                f"eq8-9-{family}-{source}",
                g,
                {
                    "claim": "eq8-9",
                    "reading": reading,
                    "agent": 0,
                    "max_abs_value_difference": dev,
                    "meaning": "robust policy evaluation at radius 0 differs from nominal evaluation",
                },
                policy=pol,
                spec=spec,
            )
            out.append(
                Verdict(
                    "eq8-9",
                    reading,
                    "fails",
                    dmax,
                    f"ρ = 0 does not give the nominal game: largest |V_ρ=0 − V_nominal| = {dmax:.3g} "
                    "(evidence) over "
                    f"{n_games} games; at set level the worst case at ρ = 0 is below c·ν by up to "
                    f"{np.max(set_gap):.3g} (median {np.median(set_gap):.3g}) on {n_rows} rows; the set at "
                    "ρ = 0 "
                    f"contains the uniform distribution ({uniform_in}) and the reversed ν ({perm_in}).",
                    path,
                )
            )
    return out


# ----------------------------------------------------------------------------------------------------------
# Eq. 23


def eq23_errors(formula: Callable[[Array], Array], sigma2: Sequence[Array]) -> Array:
    """|formula(σ²) − scipy's entropy of N(0, diag σ²)| for each variance vector."""
    from scipy.stats import multivariate_normal

    errs = []
    for s2 in sigma2:
        ref = multivariate_normal(mean=np.zeros(len(s2)), cov=np.diag(s2)).entropy()
        errs.append(abs(float(formula(np.asarray(s2))) - float(ref)))
    return np.asarray(errs)


def _eq23_scalar_reading(s2: Array) -> Array:
    """Eq. 23 with |σ²| read as one scalar variance (the mean of σ²) instead of the determinant."""
    d = s2.shape[-1]
    return 0.5 * np.log((2 * np.pi * np.e) ** d * np.mean(s2, axis=-1))


def check_eq23(*, quick: bool = False, seed: int = 0, out_dir: str | Path | None = None) -> list[Verdict]:
    """Eq. 23 against scipy.stats.multivariate_normal(..).entropy(), per reading of |σ²|."""
    rng = np.random.default_rng(seed + 23)
    n = 40 if quick else 400
    sig = [np.exp(rng.uniform(-4, 3, size=int(rng.integers(1, 9)))) for _ in range(n)]
    e_det = eq23_errors(lambda s: gaussian_entropy(s), sig)
    e_sc = eq23_errors(_eq23_scalar_reading, sig)
    return [
        Verdict(
            "eq23",
            "|σ²| = det diag(σ²) (are_ref.gaussian_entropy)",
            "holds" if e_det.max() <= 1e-10 else "fails",
            float(e_det.max()),
            f"largest |H_Eq.23 − H_scipy| = {e_det.max():.1e} nats (evidence) over {n} Gaussians, d = 1..8, "
            f"σ² from e^-4 to e^3.",
            None,
        ),
        Verdict(
            "eq23",
            "|σ²| = one scalar variance",
            "holds" if e_sc.max() <= 1e-10 else "fails",
            float(e_sc.max()),
            f"reading |σ²| as a single variance (the mean of σ²) instead of ∏σ_k² is off by up to "
            f"{e_sc.max():.3g} nats (evidence; exact only for d = 1): the determinant is the reading that "
            "holds.",
            None,
        ),
    ]


# ----------------------------------------------------------------------------------------------------------
# Eq. 27


Estimator = Callable[[NDArray[np.int64], Sequence[Array]], Array]


def mc_estimator(samples: NDArray[np.int64], policies: Sequence[Array]) -> Array:
    """Eq. 27: −(1/K) Σ_k Σ_i log π_i(a_i^k), for samples (R, K, N) → (R,)."""
    logp = np.zeros(samples.shape[:2])
    for i, p in enumerate(policies):
        logp += np.log(p[samples[..., i]])
    return -logp.mean(axis=1)


def plugin_estimator(samples: NDArray[np.int64], policies: Sequence[Array]) -> Array:
    """A biased contrast: the entropy of the empirical distribution of the K sampled joint actions."""
    R, K, N = samples.shape
    counts = [len(p) for p in policies]
    flat = np.ravel_multi_index(tuple(samples[..., i] for i in range(N)), counts)
    A = int(np.prod(counts))
    out = np.empty(R)
    for r in range(R):
        f = np.bincount(flat[r], minlength=A) / K
        out[r] = float(shannon_entropy(f))
    return out


@dataclass(frozen=True)
class MCEntropyStudy:
    """Bias and spread of an entropy estimator against the exact H(a | s), as a function of K.

    Attributes:
        ks: the sample sizes K.
        exact: the exact entropy Σ_i H(π_i).
        sigma: the standard deviation of −log p(a) (the 1/√K constant of Eq. 27's estimator).
        mean, std: mean and standard deviation of the estimates per K (over the replications).
        replications: number of independent estimates per K.
    """

    ks: tuple[int, ...]
    exact: float
    sigma: float
    mean: Array
    std: Array
    replications: int

    @property
    def bias(self) -> Array:
        return self.mean - self.exact

    @property
    def z(self) -> Array:
        """bias / standard error of the mean."""
        se = self.std / np.sqrt(self.replications)
        return self.bias / np.maximum(se, 1e-300)  # a constant biased estimator (se = 0) gets a huge |z|

    @property
    def slope(self) -> float:
        """Least-squares slope of log std against log K (−1/2 for a 1/√K law)."""
        pos = self.std > 0
        if pos.sum() < 2:
            return 0.0
        return float(np.polyfit(np.log(np.asarray(self.ks)[pos]), np.log(self.std[pos]), 1)[0])


def mc_entropy_study(
    policies: Sequence[Array],
    ks: Sequence[int],
    replications: int,
    rng: np.random.Generator,
    estimator: Estimator = mc_estimator,
) -> MCEntropyStudy:
    """Draw ``replications`` estimates per K from the factorised policy (Eq. 26) and summarise them."""
    pols = [np.asarray(p, dtype=np.float64) for p in policies]
    exact = float(sum(shannon_entropy(p) for p in pols))
    # σ² = Var(−log p(a)) over the joint action, enumerated
    joint = np.ones(1)
    logj = np.zeros(1)
    for p in pols:
        joint = np.outer(joint, p).ravel()
        logj = (logj[:, None] + np.log(p)[None, :]).ravel()
    sigma = float(np.sqrt(np.sum(joint * (logj + exact) ** 2)))
    means, stds = [], []
    for K in ks:
        samples = np.stack([rng.choice(len(p), size=(replications, K), p=p) for p in pols], axis=-1).astype(
            np.int64
        )
        est = estimator(samples, pols)
        means.append(est.mean())
        stds.append(est.std(ddof=1))
    return MCEntropyStudy(
        tuple(int(k) for k in ks), exact, sigma, np.asarray(means), np.asarray(stds), replications
    )


def entropy_mc_verdicts(study: MCEntropyStudy, label: str = "") -> tuple[Verdict, Verdict]:
    """('unbiased' verdict, '1/√K' verdict) for a study; thresholds from sampling theory.

    Unbiased: every |z| ≤ 4.5 (a Bonferroni-style bound for a handful of K at 1e-5 each). 1/√K: the fitted
    slope within 0.06 of −1/2 and std·√K/σ within 15 % of 1 at every K (the std of a sample std is ≈ 1/√(2R)).
    """
    zmax = float(np.max(np.abs(study.z)))
    rel = np.abs(study.std * np.sqrt(np.asarray(study.ks)) / study.sigma - 1.0)
    tol_rel = max(0.15, 5.0 / np.sqrt(2 * study.replications))
    ok_slope = abs(study.slope + 0.5) <= 0.06 and bool(np.all(rel <= tol_rel))
    suffix = f" ({label})" if label else ""
    v1 = Verdict(
        "eq27",
        f"unbiased{suffix}",
        "holds" if zmax <= 4.5 else "fails",
        zmax,
        f"bias of Ĥ_K against the exact H(a|s) = {study.exact:.4f} nats for K in {list(study.ks)}: "
        f"{', '.join(f'{b:+.2g}' for b in study.bias)}; largest |bias|/s.e. = {zmax:.2f} (evidence) over "
        f"{study.replications} replications per K.",
        None,
    )
    v2 = Verdict(
        "eq27",
        f"std ∝ 1/√K{suffix}",
        "holds" if ok_slope else "fails",
        study.slope,
        f"fitted slope of log std against log K = {study.slope:.3f} (evidence; −0.5 for 1/√K); std·√K/σ "
        "within "
        f"{np.max(rel):.1%} of 1 (σ = std of −log p(a) = {study.sigma:.4f}).",
        None,
    )
    return v1, v2


def check_eq27(*, quick: bool = False, seed: int = 0, out_dir: str | Path | None = None) -> list[Verdict]:
    """Eq. 27: the Monte Carlo joint-action entropy is unbiased and its std falls like 1/√K."""
    rng = np.random.default_rng(seed + 27)
    policies = [rng.dirichlet(np.ones(4)) for _ in range(3)]
    ks = (1, 4, 16, 64, 256) if quick else (1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024)
    R = 400 if quick else 3000
    study = mc_entropy_study(policies, ks, R, rng)
    v1, v2 = entropy_mc_verdicts(study)
    if out_dir is not None:
        _plot27(study, Path(out_dir))
    return [v1, v2]


def _plot27(study: MCEntropyStudy, out_dir: Path) -> None:
    plt = plt_module()
    ks = np.asarray(study.ks)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.6))
    se = study.std / np.sqrt(study.replications)
    a1.errorbar(ks, study.bias, yerr=2 * se, fmt="o-", capsize=3)
    a1.axhline(0.0, color="red", lw=1)
    a1.set_xscale("log")
    a1.set_xlabel("K")
    a1.set_ylabel("mean(Ĥ_K) − H  (± 2 s.e.)")
    a1.set_title("Eq. 27: bias")
    a2.loglog(ks, study.std, "o", label="std of Ĥ_K")
    a2.loglog(ks, study.sigma / np.sqrt(ks), "-", label="σ/√K")
    a2.set_xlabel("K")
    a2.legend()
    a2.set_title("Eq. 27: spread")
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_dir / "eq27-mc-entropy.png", dpi=110)
    plt.close(fig)
