"""The registry of learners: ``make_learner(name, spec, overrides, seed, device)``.

========== ===================================================================== ==========================
name       what                                                                  module
========== ===================================================================== ==========================
are_ac     ARE-AC, Alg. 1: the hierarchy (sequential) of the two adversaries     :mod:`deep.are_ac`
gum        ablation: the max-of-both, one joint adversary (rectangular)          :mod:`deep.are_ac`
eom        ablation: environment source only                                     :mod:`deep.are_ac`
iom        ablation: interaction source only                                     :mod:`deep.are_ac`
maddpg     MADDPG (Lowe et al. 2017)                                             :mod:`deep.maddpg`
m3ddpg     M3DDPG (Li et al. 2019): one-step adversarial perturbation            :mod:`deep.m3ddpg`
rmaddpg    R-MADDPG (Zhang et al. 2020b): reward + transition nature             :mod:`deep.rmaddpg`
========== ===================================================================== ==========================
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from typing import Any

import torch

from are_ref.spec import UncertaintySpec
from deep.are_ac import AREAC, EOM, GUM, IOM
from deep.config import LearnerConfig
from deep.envs.base import EnvSpec
from deep.learner import MultiAgentLearner
from deep.m3ddpg import M3DDPG
from deep.maddpg import MADDPG
from deep.rmaddpg import RMADDPG

__all__ = ["ALGORITHMS", "LEARNERS", "config_for", "make_learner", "parse_value", "spec_overrides"]

LEARNERS: dict[str, type[MultiAgentLearner]] = {
    "are_ac": AREAC,
    "gum": GUM,
    "eom": EOM,
    "iom": IOM,
    "maddpg": MADDPG,
    "m3ddpg": M3DDPG,
    "rmaddpg": RMADDPG,
}
ALGORITHMS: frozenset[str] = frozenset(LEARNERS)
"""The seven algorithm names."""


def _check_name(name: str) -> type[MultiAgentLearner]:
    if name not in LEARNERS:
        raise ValueError(f"unknown algorithm {name!r}: expected one of {', '.join(sorted(LEARNERS))}")
    return LEARNERS[name]


def parse_value(field: dataclasses.Field[Any], raw: Any) -> Any:
    """Convert a command-line string to a config field's type (int, float, bool, str, tuple[int, ...], None)."""
    if not isinstance(raw, str):
        return tuple(raw) if isinstance(raw, list) else raw
    hint = field.type if not isinstance(field.type, str) else None
    text = raw.strip()
    kind = str(field.type)
    if text.lower() in ("none", "null") and ("None" in kind or (hint is not None and _optional(hint))):
        return None
    if "tuple" in kind:
        parts = [p for p in text.replace("(", "").replace(")", "").split(",") if p.strip()]
        try:
            return tuple(int(p) for p in parts)
        except ValueError as err:
            raise ValueError(f"{field.name}: expected comma-separated integers, got {raw!r}") from err
    if "bool" in kind:
        if text.lower() in ("true", "1", "yes"):
            return True
        if text.lower() in ("false", "0", "no"):
            return False
        raise ValueError(f"{field.name}: expected true/false, got {raw!r}")
    if "int" in kind and "float" not in kind:
        try:
            return int(text)
        except ValueError as err:
            raise ValueError(f"{field.name}: expected an integer, got {raw!r}") from err
    if "float" in kind:
        try:
            return float(text)
        except ValueError as err:
            raise ValueError(f"{field.name}: expected a number, got {raw!r}") from err
    return text


def _optional(hint: Any) -> bool:
    return isinstance(hint, types.UnionType | typing._UnionGenericAlias) and type(None) in typing.get_args(hint)  # type: ignore[attr-defined]


def config_for(name: str, overrides: Mapping[str, Any] | None = None) -> LearnerConfig:
    """The config of algorithm ``name``: its variant's defining fields, then ``overrides`` (values may be strings
    from the command line). ValueError names an unknown field or a bad value."""
    cls = _check_name(name)
    config_cls = cls.config_class
    fields = {f.name: f for f in dataclasses.fields(config_cls)}
    values: dict[str, Any] = dict(getattr(cls, "variant", {}))
    for key, raw in (overrides or {}).items():
        if key not in fields:
            raise ValueError(
                f"{name}: unknown config field {key!r}; fields of {config_cls.__name__}: {', '.join(sorted(fields))}"
            )
        values[key] = parse_value(fields[key], raw)
    return config_cls(**values)


def spec_overrides(name: str, spec: UncertaintySpec) -> dict[str, Any]:
    """The config fields of robust learner ``name`` that a core :class:`are_ref.spec.UncertaintySpec` sets: the
    family, the radii, the structure (ARE-AC and its ablations), a source switched off (``None``) as
    ``interaction=False`` / ``environment=False`` (ARE-AC; R-MADDPG has no interaction source). ValueError for a
    learner without a nature, for ``perturb_own`` and for ``pooled`` (solver options only), and for a spec that
    contradicts the variant (GUM is ``rectangular`` with both sources; EOM has no interaction, IOM no environment)."""
    cls = _check_name(name)
    fields = {f.name for f in dataclasses.fields(cls.config_class)}
    if "rho_env" not in fields:
        raise ValueError(f"{name} has no nature: an uncertainty spec does not apply")
    if spec.perturb_own:
        raise ValueError("perturb_own is a solver option; the deep learners perturb the others' play only")
    out: dict[str, Any] = {"family": spec.family}
    if spec.rho_int is not None:
        out["rho_int"] = spec.rho_int
    if spec.rho_env is not None:
        out["rho_env"] = spec.rho_env
    if "structure" in fields:
        out["structure"] = spec.structure
        out["interaction"], out["environment"] = spec.interaction_on, spec.environment_on
    elif spec.interaction_on or not spec.environment_on:
        raise ValueError(f"{name} perturbs the environment only: need rho_int=None and a rho_env")
    variant = getattr(cls, "variant", {})
    wrong = {k: out[k] for k, v in variant.items() if k in out and out[k] != v}
    if wrong:
        raise ValueError(f"{name} is defined by {variant}; the spec asks for {wrong}")
    return out


def make_learner(
    name: str,
    spec: EnvSpec,
    overrides: Mapping[str, Any] | LearnerConfig | None = None,
    *,
    seed: int = 0,
    device: str | torch.device = "cpu",
) -> MultiAgentLearner:
    """Build learner ``name`` for ``spec`` with config overrides (a mapping, or a ready config), a seed and a device."""
    cls = _check_name(name)
    config = overrides if isinstance(overrides, LearnerConfig) else config_for(name, overrides)
    return cls(spec, config, seed=seed, device=device)
