"""``are-ref train``: the command line of the deep learners, a thin layer over :func:`deep.train.train` and
:func:`deep.decomposition.run_decomposition`.

The main CLI (``are_ref/cli.py``) wires it in with :func:`add_train_parser` (it adds the ``train`` subcommand and
sets ``func=run_train``). Examples::

    are-ref train --env simple_spread --algo are_ac --noise mid --seed 111
    are-ref train --env tabular:coordination --algo maddpg --episodes 200 --preset tiny --out runs/coord
    are-ref train --env simple_spread --algo are_ac --resume --out runs/train/simple_spread-are_ac-mid-111
    are-ref train --env tabular:two_state --decomposition --episodes 50 --preset tiny
    are-ref train --env simple_spread --algo are_ac --num-envs 64 --device cuda

Exit status (:mod:`are_ref.cli_args`): 0 finished, 1 diverged (the message names the network and the step), 2 bad
input (one line on stderr naming the problem: an option given twice, a seed outside 0..2**32-1, ``--threads 0``,
``--num-envs 0``, a damaged or refused checkpoint), 3 a fault of the machine or the files (a run folder made
read-only: the message says where the last checkpoint is), 130 interrupted (Ctrl-C: the same).

``--resume --out DIR`` reads the run's configuration from ``DIR/config.json``: options given beside it must agree
with it, except those a resume may change (``--episodes``, ``--device``, ``--threads``, progress and TensorBoard);
the folder may have been moved or copied.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from are_ref.cli_args import check_output_dir, given, guarded, key_values, positive_int, seed, strict
from deep.algorithms import ALGORITHMS
from deep.envs.noise import NOISE_LEVELS
from deep.envs.registry import ENV_NAMES, TABULAR_PREFIX

__all__ = ["add_train_parser", "run_train", "parse_overrides"]


def parse_overrides(items: list[str] | None) -> dict[str, str]:
    """``["k=v", ...]`` → ``{k: v}`` (values stay strings; the config converts them to the field's type).
    ValueError on an item without ``=``, an empty key or a key given twice."""
    return {key: value.strip() for key, value in key_values(items, "--config")}


def _env_name(value: str) -> str:
    if value in ENV_NAMES or value.startswith(TABULAR_PREFIX):
        return value
    raise argparse.ArgumentTypeError(
        f"unknown environment {value!r}; choose one of {', '.join(ENV_NAMES)}, or tabular:NAME / tabular:PATH"
    )


def add_train_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``train`` subcommand to ``subparsers`` (from ``ArgumentParser.add_subparsers``); returns it."""
    p = subparsers.add_parser(
        "train",
        help="train a deep learner (ARE-AC, its ablations or a baseline) on an environment",
        description="Train ARE-AC (Alg. 1), an ablation (gum, eom, iom) or a baseline (maddpg, m3ddpg, rmaddpg) "
        "under the injected noise of Appendix B.3; write metrics, TensorBoard events, checkpoints and the final "
        "evaluation to --out.",
    )
    p.add_argument("--env", type=_env_name, default="simple_spread", metavar="ENV",
                   help=f"environment: {', '.join(ENV_NAMES)}, or tabular:NAME (a built-in game) / tabular:PATH "
                   "(a .json/.npz game file) (default: simple_spread)")
    p.add_argument("--algo", choices=sorted(ALGORITHMS), default="are_ac",
                   help="algorithm (default: are_ac)")
    p.add_argument("--noise", choices=list(NOISE_LEVELS), default="mid",
                   help="noise level for both sources, ρ = none/0.1/0.5/1.5 (default: mid); it also sets the "
                   "adversaries' radii unless --config names rho_int/rho_env")
    p.add_argument("--seed", type=seed, default=111,
                   help="seed of everything, 0..2**32-1 (the paper uses 111-120; default 111)")
    p.add_argument("--episodes", type=int, default=1000, help="training episodes (default: 1000)")
    p.add_argument("--out", default=None,
                   help="output folder (default: runs/train/ENV-ALGO-NOISE-SEED; tabular names without 'tabular:')")
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda", "auto"],
                   help="torch device (default: cpu; auto = cuda when available)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint, exactly")
    p.add_argument("--eval-every", type=int, default=50, metavar="K",
                   help="evaluate every K episodes under the combined noise (0: only at the end; default: 50)")
    p.add_argument("--eval-episodes", type=int, default=10, metavar="M",
                   help="episodes per evaluation (default: 10)")
    p.add_argument("--checkpoint-every", type=int, default=50, metavar="K",
                   help="checkpoint every K episodes and at the end (default: 50)")
    p.add_argument("--config", action="append", metavar="KEY=VALUE",
                   help="override an algorithm config field, e.g. --config batch_size=128 --config "
                   "critic_hidden=64,32 (repeatable; fields are listed in docs/deep.md)")
    p.add_argument("--preset", choices=["paper", "tiny"], default="paper",
                   help="algorithm config preset: paper (Tables 2-3) or tiny (small networks for quick checks)")
    p.add_argument("--episode-length", type=int, default=None, help="steps per episode (default: 50)")
    p.add_argument("--discrete", action="store_true", help="MPE only: discrete actions instead of continuous")
    p.add_argument("--no-train-noise", action="store_true",
                   help="train on the nominal environment (noise only at evaluation)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar (by default one is drawn when stderr is a terminal)")
    p.add_argument("--no-tensorboard", action="store_true", help="no TensorBoard events")
    p.add_argument("--threads", type=positive_int, default=None,
                   help="torch CPU threads, 1 or more (default: torch's choice)")
    p.add_argument("--num-envs", type=positive_int, default=1, metavar="K",
                   help="environment copies stepped together (vectorised rollouts: every network evaluated once "
                   "per step on the K observations; the update schedule counts every copy's steps, so the updates "
                   "per environment step do not change; default: 1, the single environment)")
    p.add_argument("--decomposition", action="store_true",
                   help="run the uncertainty-decomposition analysis of §4.4 instead (train on the nominal "
                   "environment for --episodes, then measure the entropies of Eq. 23 and Eq. 27 under "
                   "environment-only, interaction-only and combined noise; radar plot and heatmaps in --out)")
    p.add_argument("--decomposition-levels", default="none,low,mid,high", metavar="L1,L2,...",
                   help="noise levels of the decomposition grid, comma-separated (default: none,low,mid,high)")
    p.add_argument("--decomposition-rollouts", type=int, default=10, metavar="M",
                   help="rollout episodes per decomposition setting (default: 10)")
    p.add_argument("--decomposition-fit-steps", type=int, default=500, metavar="K",
                   help="gradient steps fitting the dynamics and behaviour models per setting (default: 500)")
    p.set_defaults(func=run_train)
    return strict(p)


def _default_out(args: argparse.Namespace) -> str:
    env = args.env[len(TABULAR_PREFIX):] if args.env.startswith(TABULAR_PREFIX) else args.env
    env = env.replace("/", "_").replace("\\", "_")
    tag = "decomposition" if args.decomposition else args.noise
    return f"runs/train/{env}-{args.algo}-{tag}-{args.seed}"


#: The ``train`` options that set a TrainConfig field, and the field (the ``--no-*`` flags invert theirs).
_FIELD_OF = {"env": "env", "algo": "algo", "noise": "noise", "seed": "seed", "episodes": "episodes",
             "device": "device", "eval_every": "eval_every", "eval_episodes": "eval_episodes",
             "checkpoint_every": "checkpoint_every", "preset": "preset", "config": "config",
             "no_train_noise": "train_noise", "episode_length": "episode_length", "discrete": "discrete",
             "no_progress": "progress", "no_tensorboard": "tensorboard", "threads": "threads",
             "num_envs": "num_envs"}


def _saved_config(out: str) -> dict[str, Any]:
    """The TrainConfig fields recorded in ``out/config.json`` (what ``--resume --out DIR`` starts from)."""
    from deep.train import TrainConfig

    path = Path(out) / "config.json"
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
        saved = info["train"]
        if not isinstance(saved, dict):
            raise TypeError("'train' is not a mapping")
    except FileNotFoundError:
        raise ValueError(f"--resume: {path} does not exist (is {out} a run folder?)") from None
    except (ValueError, KeyError, TypeError, RecursionError) as err:
        raise ValueError(f"--resume: cannot read the run's configuration from {path}: {err}") from None
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    return {k: v for k, v in saved.items() if k in names}


@guarded("train")
def run_train(args: argparse.Namespace) -> int:
    """Run ``are-ref train`` with parsed ``args``; returns the exit status (module docstring)."""
    overrides = parse_overrides(args.config)
    out = args.out if args.out is not None else _default_out(args)
    check_output_dir(out, "--out")  # before computing: '' (refused, not the default), a file, an unwritable folder
    if args.decomposition:
        if args.num_envs != 1:
            raise ValueError("--num-envs applies to training; --decomposition runs one environment")
        from deep.decomposition import run_decomposition

        report = run_decomposition(
            args.env, out=out, algo=args.algo, seed=args.seed, train_episodes=args.episodes,
            preset=args.preset, config=overrides, device=args.device, episode_length=args.episode_length,
            discrete=True if args.discrete else None, progress=False if args.no_progress else None,
            grid_levels=tuple(v.strip() for v in args.decomposition_levels.split(",") if v.strip()),
            rollout_episodes=args.decomposition_rollouts, fit_steps=args.decomposition_fit_steps,
        )
        print(report.summary())
        print(f"decomposition written to {out}")
        return 0
    from deep.train import TrainConfig, train

    mine: dict[str, Any] = dict(
        env=args.env, algo=args.algo, noise=args.noise, seed=args.seed, episodes=args.episodes, out=out,
        device=args.device, resume=args.resume, eval_every=args.eval_every, eval_episodes=args.eval_episodes,
        checkpoint_every=args.checkpoint_every, preset=args.preset, config=overrides,
        train_noise=not args.no_train_noise, episode_length=args.episode_length,
        discrete=True if args.discrete else None, progress=False if args.no_progress else None,
        tensorboard=not args.no_tensorboard, threads=args.threads, num_envs=args.num_envs,
    )
    if args.resume:
        if args.out is None:
            raise ValueError("--resume needs --out DIR, the run folder to continue")
        kw = _saved_config(out)
        kw.pop("progress", None)  # how this process shows progress is its own business
        for dest in given(args) & set(_FIELD_OF):
            kw[_FIELD_OF[dest]] = mine[_FIELD_OF[dest]]
        kw.update(out=out, resume=True, progress=mine["progress"])
    else:
        kw = mine
    result = train(TrainConfig(**kw))
    if result.status != "finished":
        print(f"are-ref train: {result.message}", file=sys.stderr)
        return 1
    ev = result.final_eval
    print(f"{kw['algo']} on {kw['env']}: {result.episodes} episodes, {result.steps} steps; final eval/return "
          f"{ev['eval/return']:.4g} ± {ev['eval/return_std']:.3g} over {kw['eval_episodes']} episodes")
    print(f"outputs in {result.out}")
    return 0
