"""The uncertainty specification: which family of sets, which radii, how the two sources combine.

See ``docs/formulation.md`` for the definitions. In short, for agent i at state s nature perturbs

- the others' joint action distribution q(· | s) within U(π_{−i}(· | s), ρ_int)  (interaction, Eq. 8), and
- the transition rows P̄(· | s, a) within U(P(· | s, a), ρ_env)                    (environment, Eq. 9),

where U is the ``family`` (``"entropy"``: H(ν) − H(p) ≤ ρ, the paper's sets; ``"kl"``: KL(p ‖ ν) ≤ ρ; any family
registered in :mod:`are_ref.sets`), and the
``structure`` says how the two sources are combined (``"rectangular"``, ``"sequential"``, ``"pooled"``). A radius of
``None`` switches the source off, which for the entropy family is not the same as radius 0 (Eq. 8 at ρ = 0 still
admits every p at least as entropic as ν).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, TypeAlias

from are_ref.sets import FAMILIES, SetFamily, get_family, validate_radius

__all__ = ["UncertaintySpec", "FAMILIES", "STRUCTURES", "Family", "Structure", "check_family"]

#: A family name: one of :data:`~are_ref.sets.FAMILIES` or a family registered in :mod:`are_ref.sets`.
Family: TypeAlias = str
Structure = Literal["rectangular", "sequential", "pooled"]
STRUCTURES: tuple[str, ...] = ("rectangular", "sequential", "pooled")


def check_family(family: str) -> None:
    """Raise ValueError unless ``family`` is a registered family (:func:`are_ref.sets.get_family`)."""
    get_family(family)


def _check_radius(name: str, value: float | None) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a float ≥ 0 or None (source off), got {value!r}")
    return validate_radius(value, name)


@dataclass(frozen=True)
class UncertaintySpec:
    """What nature may do to agent i (see the module docstring and ``docs/formulation.md``).

    Attributes
    ----------
    family : "entropy" | "kl" | a registered name
        The set family of Eq. 8–9 (``"entropy"``), the anchored KL ball (``"kl"``), or any family registered in
        :mod:`are_ref.sets`.
    rho_int : float | None
        Interaction radius ρ_int (Eq. 8) on the others' joint action distribution; ``None`` = no interaction
        perturbation.
    rho_env : float | None
        Environment radius ρ_env (Eq. 9) on each transition row; ``None`` = no environment perturbation.
    structure : "rectangular" | "sequential" | "pooled"
        How the two sources combine (product of sets; environment responding to the worst-case play of the
        nominal problem; one environment budget per state weighted by the perturbed play).
    perturb_own : bool
        If True, the interaction set is taken on the full joint action, the agent's own action included
        (Alg. 1 line 9); by default nature perturbs only the others' play.
    """

    family: Family = "kl"
    rho_int: float | None = None
    rho_env: float | None = None
    structure: Structure = "rectangular"
    perturb_own: bool = False

    def __post_init__(self) -> None:
        check_family(self.family)
        if self.structure not in STRUCTURES:
            raise ValueError(
                f"unknown structure {self.structure!r}: expected one of {', '.join(STRUCTURES)}"
            )
        object.__setattr__(self, "rho_int", _check_radius("rho_int", self.rho_int))
        object.__setattr__(self, "rho_env", _check_radius("rho_env", self.rho_env))
        if not isinstance(self.perturb_own, bool):
            raise ValueError(f"perturb_own must be a bool, got {self.perturb_own!r}")

    @property
    def set_family(self) -> SetFamily:
        """The family object of :mod:`are_ref.sets` (its divergence, KL ball, closed forms)."""
        return get_family(self.family)

    @property
    def interaction_on(self) -> bool:
        return self.rho_int is not None

    @property
    def environment_on(self) -> bool:
        return self.rho_env is not None

    @classmethod
    def nominal(cls) -> UncertaintySpec:
        """Both sources off: the nominal Markov game."""
        return cls(family="kl", rho_int=None, rho_env=None)

    def label(self) -> str:
        """A short human-readable label, e.g. ``kl/rectangular int=0.5 env=off``."""

        def r(v: float | None) -> str:
            return "off" if v is None else f"{v:g}"

        own = " own" if self.perturb_own else ""
        return f"{self.family}/{self.structure} int={r(self.rho_int)} env={r(self.rho_env)}{own}"
