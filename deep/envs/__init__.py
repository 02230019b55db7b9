"""Environments of the deep learners, all on one interface (:mod:`deep.envs.base`).

``make_env(name, noise=..., seed=...)`` builds any of :data:`ENV_NAMES` (MPE, Multiwalker, MaMuJoCo; the
paper's §4.1 and Appendix B.1) or a tabular game (``tabular:NAME``), with the noise injection of Appendix B.3
(:mod:`deep.envs.noise`). :func:`check_env` / :func:`assert_conforms` check that an environment honours the
interface. The simulator packages are imported only when an environment of theirs is built, so importing this
package is cheap. See ``docs/environments.md``.
"""

from deep.envs.base import EnvSpec, MultiAgentEnv, PerturbableEnv, StepResult
from deep.envs.conformance import ConformanceReport, assert_conforms, check_env
from deep.envs.noise import (
    NOISE_LEVELS,
    NOISE_SOURCES,
    NoiseSetting,
    NoisyEnv,
    gaussian_noise_scale,
    replacement_probability,
)
from deep.envs.registry import DEFAULT_EPISODE_LENGTH, ENV_NAMES, make_env

__all__ = [
    "EnvSpec",
    "MultiAgentEnv",
    "PerturbableEnv",
    "StepResult",
    "ConformanceReport",
    "assert_conforms",
    "check_env",
    "NOISE_LEVELS",
    "NOISE_SOURCES",
    "NoiseSetting",
    "NoisyEnv",
    "gaussian_noise_scale",
    "replacement_probability",
    "DEFAULT_EPISODE_LENGTH",
    "ENV_NAMES",
    "make_env",
]
