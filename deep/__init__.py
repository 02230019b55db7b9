"""Deep learners of the paper (§3.3–3.4, Alg. 1): ARE-AC, its ablations (GUM, EOM, IOM) and the baselines MADDPG,
M3DDPG and R-MADDPG, on the environments of :mod:`deep.envs` (MPE, Multiwalker, multi-agent MuJoCo, tabular games).

Modules (``docs/deep.md`` has the full account):

- :mod:`deep.algorithms`: ``ALGORITHMS`` and ``make_learner(name, spec, overrides, seed=, device=)``;
- one file per algorithm: :mod:`deep.are_ac` (ARE-AC, GUM, EOM, IOM), :mod:`deep.maddpg`, :mod:`deep.m3ddpg`,
  :mod:`deep.rmaddpg`, over the shared :mod:`deep.learner`;
- building blocks: :mod:`deep.nets` (batched or per-agent networks), :mod:`deep.buffer` (replay),
  :mod:`deep.adversary` (perturbations inside their sets), :mod:`deep.dynamics` (φ of Eq. 24, behaviour model),
  :mod:`deep.entropy_estimates` (Eq. 23, Eq. 27), :mod:`deep.common` (seeding, checkpoints, divergence);
- :mod:`deep.train` (``TrainConfig``, ``train``), :mod:`deep.decomposition` (§4.4), :mod:`deep.cli`
  (``are-ref train``).

Importing :mod:`deep` is cheap (torch is imported by the submodules, on first use of the names below).
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["ALGORITHMS", "TrainConfig", "TrainResult", "make_learner", "run_decomposition", "train"]

_LAZY = {
    "ALGORITHMS": "deep.algorithms",
    "make_learner": "deep.algorithms",
    "TrainConfig": "deep.train",
    "TrainResult": "deep.train",
    "train": "deep.train",
    "run_decomposition": "deep.decomposition",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'deep' has no attribute {name!r}")
