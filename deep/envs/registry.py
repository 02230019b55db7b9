"""Build any environment of the project by name: ``make_env("simple_spread", noise="mid", seed=111)``.

Names (:data:`ENV_NAMES`): the MPE scenarios of Appendix B.1.1–B.1.4 (:mod:`deep.envs.mpe`), Multiwalker
(:mod:`deep.envs.multiwalker`), the MaMuJoCo tasks of B.1.5 (:mod:`deep.envs.mamujoco`), and ``tabular:NAME``
(a built-in game of :mod:`are_ref.games`) or ``tabular:PATH`` (a game file, ``.json`` or ``.npz``), run by
``deep.envs.tabular.TabularEnv``. The simulator packages are imported only when an environment of theirs is
built, so ``import deep.envs`` stays cheap.

Noise (Appendix B.3, :mod:`deep.envs.noise`): ``noise="low"|"mid"|"high"`` sets ρ_env = ρ_int to that level
(the combined setting of the evaluation); ``rho_env=`` / ``rho_int=`` set one or both radii directly (for the
env-only or interaction-only runs of §4.4–4.5). Giving both ``noise`` and a radius is ambiguous and refused.
Without noise the bare environment is returned, otherwise a :class:`deep.envs.noise.NoisyEnv` around it (for a
tabular game, which has no physical state, ``deep.envs.tabular.NoisyTabularEnv``: interaction noise by action
replacement, environmental noise by mixing the kernel row, both with weight 1 − e^{−ρ}).
"""

from __future__ import annotations

import os
from typing import Any

from deep.envs.base import MultiAgentEnv
from deep.envs.noise import NoiseSetting, NoisyEnv

__all__ = ["ENV_NAMES", "DEFAULT_EPISODE_LENGTH", "TABULAR_PREFIX", "make_env"]

DEFAULT_EPISODE_LENGTH = 50
"""Steps per episode, the paper's Table 2 ("Episode Length: 50"), for every environment unless overridden."""

TABULAR_PREFIX = "tabular:"

_MPE = ("simple_spread", "simple_tag", "simple_push", "simple_adversary")
_MAMUJOCO = ("halfcheetah_2x3", "halfcheetah_6x1", "swimmer_2x1", "walker2d_2x3")
ENV_NAMES: tuple[str, ...] = (*_MPE, "multiwalker", *_MAMUJOCO)
"""The simulator environments; tabular games are named ``tabular:NAME`` or ``tabular:PATH`` besides these."""


def _valid_names() -> str:
    return ", ".join(ENV_NAMES) + ", tabular:NAME (a game of are_ref.games) or tabular:PATH (.json/.npz)"


def _tabular_game(spec: str) -> Any:
    """The game named by the part after ``tabular:``: a built-in game, else a game file."""
    from are_ref import games
    from are_ref.game import load_game

    if spec in games.names():
        return games.make(spec)
    if spec.endswith((".json", ".npz")) or os.sep in spec or os.path.exists(spec):
        return load_game(spec)
    raise ValueError(
        f"unknown tabular game {spec!r}: not a built-in game ({', '.join(games.names())}) nor a .json/.npz path"
    )


def _make_tabular(
    name: str, setting: NoiseSetting, *, seed: int, discrete: bool | None, episode_length: int
) -> MultiAgentEnv:
    """A ``TabularEnv``, wrapped in ``NoisyTabularEnv`` when a noise source is on.

    A finite game has no physical state, so :class:`NoisyEnv` does not apply; ``deep.envs.tabular`` injects its own
    noise (action replacement and kernel mixing).
    """
    if discrete is False:
        raise ValueError(f"{name}: tabular games have discrete actions only, got discrete=False")
    game = _tabular_game(name[len(TABULAR_PREFIX) :])
    from deep.envs.tabular import NoisyTabularEnv, TabularEnv

    env = TabularEnv(game, episode_length=episode_length)
    if setting.is_off:
        return env
    return NoisyTabularEnv(env, rho_int=setting.rho_int, rho_env=setting.rho_env, seed=seed)


def _make_bare(name: str, *, seed: int, discrete: bool | None, episode_length: int) -> MultiAgentEnv:
    if name in _MPE:
        from deep.envs.mpe import MPEEnv

        return MPEEnv(name, discrete=bool(discrete), episode_length=episode_length, seed=seed)
    if discrete:
        raise ValueError(f"{name} has continuous actions only; discrete=True is available for the MPE scenarios")
    if name == "multiwalker":
        from deep.envs.multiwalker import MultiwalkerEnv

        return MultiwalkerEnv(episode_length=episode_length, seed=seed)
    if name in _MAMUJOCO:
        from deep.envs.mamujoco import MaMuJoCoEnv

        return MaMuJoCoEnv(name, episode_length=episode_length, seed=seed)
    raise ValueError(f"unknown environment {name!r}; valid names: {_valid_names()}")


def make_env(
    name: str,
    *,
    noise: str | None = None,
    rho_env: float | None = None,
    rho_int: float | None = None,
    seed: int = 0,
    discrete: bool | None = None,
    episode_length: int | None = None,
) -> MultiAgentEnv:
    """Build environment ``name`` (see the module docstring), optionally with the noise of Appendix B.3.

    Parameters
    ----------
    name : one of :data:`ENV_NAMES`, or ``tabular:NAME`` / ``tabular:PATH``.
    noise : a level of :data:`deep.envs.noise.NOISE_LEVELS` for both sources, or None.
    rho_env, rho_int : the radii directly (None: that source off); not together with ``noise``.
    seed : the first ``reset()``'s seed (when called without one) and the noise generators' seed.
    discrete : MPE only: discrete actions instead of the default continuous ones (tabular: always discrete).
    episode_length : steps before truncation (default :data:`DEFAULT_EPISODE_LENGTH`).

    Raises ValueError for an unknown name or level, a conflicting or invalid argument.
    """
    if not isinstance(name, str):
        raise ValueError(f"environment name must be a string, got {name!r}")
    if noise is not None and (rho_env is not None or rho_int is not None):
        raise ValueError("give either noise (a level for both sources) or rho_env/rho_int, not both")
    setting = NoiseSetting.from_level(noise) if noise is not None else NoiseSetting(rho_env, rho_int)
    if episode_length is None:
        episode_length = DEFAULT_EPISODE_LENGTH
    if isinstance(episode_length, bool) or not isinstance(episode_length, int) or episode_length < 1:
        raise ValueError(f"episode_length must be an integer ≥ 1, got {episode_length!r}")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    if name not in ENV_NAMES and not name.startswith(TABULAR_PREFIX):
        raise ValueError(f"unknown environment {name!r}; valid names: {_valid_names()}")
    if name.startswith(TABULAR_PREFIX):
        return _make_tabular(name, setting, seed=seed, discrete=discrete, episode_length=episode_length)
    env = _make_bare(name, seed=seed, discrete=discrete, episode_length=episode_length)
    if setting.is_off:
        return env
    try:
        return NoisyEnv(env, setting.rho_env, setting.rho_int, seed=seed)
    except ValueError:
        env.close()
        raise
