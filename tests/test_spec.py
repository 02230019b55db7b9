"""Tests of are_ref.spec: the uncertainty specification's validation, switches and labels."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from are_ref.spec import FAMILIES, STRUCTURES, UncertaintySpec, check_family


def test_defaults_and_nominal() -> None:
    """The default spec and ``nominal()`` switch both sources off (the nominal Markov game)."""
    for spec in (UncertaintySpec(), UncertaintySpec.nominal()):
        assert spec.family == "kl" and spec.structure == "rectangular" and spec.perturb_own is False
        assert spec.rho_int is None and spec.rho_env is None
        assert not spec.interaction_on and not spec.environment_on


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("structure", STRUCTURES)
def test_every_family_and_structure(family: str, structure: str) -> None:
    spec = UncertaintySpec(family=family, rho_int=0.5, rho_env=0.0, structure=structure)  # type: ignore[arg-type]
    assert spec.interaction_on and spec.environment_on  # radius 0 is on; only None is off
    assert spec.rho_env == 0.0


def test_none_switches_a_source_off() -> None:
    """None is "off", which for the entropy family is not radius 0 (Eq. 8 at ρ = 0 still admits every p at
    least as entropic as ν)."""
    eom = UncertaintySpec(family="entropy", rho_int=None, rho_env=0.3)
    assert not eom.interaction_on and eom.environment_on
    iom = UncertaintySpec(family="entropy", rho_int=0.3, rho_env=None)
    assert iom.interaction_on and not iom.environment_on
    zero = UncertaintySpec(family="entropy", rho_int=0.0)
    assert zero.interaction_on and zero != UncertaintySpec(family="entropy", rho_int=None)


def test_radii_are_stored_as_floats() -> None:
    spec = UncertaintySpec(rho_int=1, rho_env=np.float64(0.25))
    assert type(spec.rho_int) is float and spec.rho_int == 1.0
    assert type(spec.rho_env) is float and spec.rho_env == 0.25


def test_frozen_and_hashable() -> None:
    spec = UncertaintySpec(rho_int=0.1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.rho_int = 0.2  # type: ignore[misc]
    assert {spec: 1}[UncertaintySpec(rho_int=0.1)] == 1


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"family": "wasserstein"}, "unknown uncertainty family 'wasserstein': expected one of entropy, kl"),
        ({"family": "KL"}, "unknown uncertainty family 'KL'"),
        ({"structure": "nested"}, "unknown structure 'nested': expected one of rectangular, sequential"),
        ({"rho_int": -0.1}, "rho_int must be finite and ≥ 0"),
        ({"rho_env": -1e-12}, "rho_env must be finite and ≥ 0"),
        ({"rho_int": math.nan}, "rho_int must be finite"),
        ({"rho_env": math.inf}, "rho_env must be finite"),
        ({"rho_int": -math.inf}, "rho_int must be finite"),
        ({"rho_int": True}, "rho_int must be a float ≥ 0 or None"),
        ({"rho_env": False}, "rho_env must be a float ≥ 0 or None"),
        ({"rho_int": "0.5"}, "rho_int must be a float ≥ 0 or None"),
        ({"rho_env": np.array([0.5])}, "rho_env must be a float ≥ 0 or None"),
        ({"perturb_own": 1}, "perturb_own must be a bool, got 1"),
        ({"perturb_own": "yes"}, "perturb_own must be a bool"),
        ({"perturb_own": None}, "perturb_own must be a bool"),
    ],
)
def test_validation_errors(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        UncertaintySpec(**kwargs)  # type: ignore[arg-type]


def test_check_family() -> None:
    for family in FAMILIES:
        check_family(family)
    with pytest.raises(ValueError, match="unknown uncertainty family 'tv'"):
        check_family("tv")


@pytest.mark.parametrize(
    ("spec", "label"),
    [
        (UncertaintySpec(), "kl/rectangular int=off env=off"),
        (UncertaintySpec(family="kl", rho_int=0.5), "kl/rectangular int=0.5 env=off"),
        (
            UncertaintySpec(family="entropy", rho_env=0.1, structure="pooled"),
            "entropy/pooled int=off env=0.1",
        ),
        (UncertaintySpec(rho_int=0.0, rho_env=2, structure="sequential", perturb_own=True),
         "kl/sequential int=0 env=2 own"),
        (UncertaintySpec(rho_int=1e-6), "kl/rectangular int=1e-06 env=off"),
    ],
)
def test_label(spec: UncertaintySpec, label: str) -> None:
    assert spec.label() == label


def test_labels_distinguish_off_from_zero() -> None:
    assert UncertaintySpec(rho_int=0.0).label() != UncertaintySpec(rho_int=None).label()
