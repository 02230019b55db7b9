"""Run functions: what one run of a sweep is, how a sweep names one, and the project's own (torch only in workers).

A run function is ``fn(params, run_dir) -> summary`` (:class:`RunFn`), optionally with ``check(params)``
(ValueError naming a parameter it cannot take, called before any run starts), ``resumable = True`` and
``env_steps(params)`` (for ``--estimate``); :func:`resolve_run_fn` turns a ``"module:function"`` path (or None,
the default) into one. The engine (:mod:`deep.sweep.runner`) and the estimate (:mod:`deep.sweep.estimate`) both
import from here; this module imports neither.

- :data:`train_run` (the default): one ``deep.train.train(TrainConfig(...))`` run per sweep run, resumed from
  deep.train's checkpoint when an earlier attempt died; its ``metrics.csv`` feeds Table 1 and Figs. 2–5, 8.
- :data:`decomposition_run`: one ``deep.decomposition.run_decomposition(...)`` analysis (§4.4) per sweep run
  (an environment and a seed); its ``decomposition.json`` feeds Figs. 6–7.

Both import their programs (``deep.train``, ``deep.decomposition``) when first called, so that the driver and the
estimate need no torch.

Steps of a training run (:func:`training_steps`, for the estimate): with E = ``episodes``, T = ``episode_length``
and deep.train's evaluation of M = ``eval_episodes`` episodes every K = ``eval_every`` training episodes and once
after the last (K = 0: only then), steps = T · (E + M · (⌊E / K⌋ + 1)).
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol

from deep.envs import DEFAULT_EPISODE_LENGTH

__all__ = [
    "DEFAULT_RUN_FN",
    "DecompositionRun",
    "RunFn",
    "TrainRun",
    "decomposition_run",
    "make_train_config",
    "resolve_run_fn",
    "train_run",
    "training_steps",
]

#: The run function of a sweep that names none.
DEFAULT_RUN_FN = "deep.sweep.runfns:train_run"


class RunFn(Protocol):
    """``run_fn(params, run_dir) -> summary``, optionally with ``check(params)`` and ``resumable``; see the module
    docstring and :mod:`deep.sweep.runner`."""

    def __call__(self, params: dict[str, Any], run_dir: Path, /) -> Mapping[str, Any] | None: ...


def resolve_run_fn(run_fn: RunFn | str | None) -> RunFn:
    """A run function from a callable, a ``"module:function"`` path, or None (:data:`train_run`)."""
    if run_fn is None:
        return train_run
    if callable(run_fn):
        return run_fn
    if not isinstance(run_fn, str) or run_fn.count(":") != 1:
        raise ValueError(f"run function must be 'module:function', got {run_fn!r}")
    module_name, attr = run_fn.split(":")
    try:
        obj = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"run function {run_fn!r} cannot be imported: {err}") from err
    if not callable(obj):
        raise ValueError(f"run function {run_fn!r} is not callable")
    fn: RunFn = obj
    return fn


def training_steps(params: Mapping[str, Any], defaults: Mapping[str, Any] | None = None) -> int:
    """T · (E + M · (⌊E / K⌋ + 1)) environment steps of a training run (see the module docstring).

    ``defaults`` fill what ``params`` does not set (the run function's, e.g. TrainConfig's); ``episode_length``
    defaults to the environments' :data:`deep.envs.DEFAULT_EPISODE_LENGTH` (Table 2's 50). ValueError without
    ``episodes``.
    """
    p = {**(defaults or {}), **params}
    if p.get("episodes") is None:
        raise ValueError("the estimate needs an 'episodes' parameter")
    length = int(p.get("episode_length") or DEFAULT_EPISODE_LENGTH)
    episodes = int(p["episodes"])
    every, per_eval = int(p.get("eval_every") or 0), int(p.get("eval_episodes") or 0)
    return length * (episodes + per_eval * ((episodes // every if every > 0 else 0) + 1))


_OUT_FIELDS = ("out", "out_dir", "output_dir", "run_dir", "logdir", "log_dir")


def _import(module_name: str, *names: str) -> list[Any]:
    """``module.name`` for each name; ValueError saying what is missing (the run function needs it)."""
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise ValueError(
            f"this run function needs {module_name} ({', '.join(names)}), which cannot be imported: {err}"
        ) from err
    missing = [n for n in names if not hasattr(module, n)]
    if missing:
        raise ValueError(f"{module_name} lacks {', '.join(missing)}, which this run function needs")
    return [getattr(module, n) for n in names]


def _train_api() -> tuple[type, Callable[[Any], Any]]:
    config_cls, train = _import("deep.train", "TrainConfig", "train")
    return config_cls, train


def _defaults(fn_or_cls: Any) -> dict[str, Any]:
    """Default values of a dataclass's fields, or of a function's parameters."""
    if dataclasses.is_dataclass(fn_or_cls):
        return {f.name: f.default for f in dataclasses.fields(fn_or_cls) if f.default is not dataclasses.MISSING}
    sig = inspect.signature(fn_or_cls)
    return {n: p.default for n, p in sig.parameters.items() if p.default is not inspect.Parameter.empty}


def _config_fields(config_cls: type) -> dict[str, str]:
    """Field name → annotation text of a dataclass (or of a plain class's constructor)."""
    if dataclasses.is_dataclass(config_cls):
        return {f.name: str(f.type) for f in dataclasses.fields(config_cls) if f.init}
    sig = inspect.signature(config_cls)
    return {n: str(p.annotation) for n, p in sig.parameters.items() if p.kind is not p.VAR_KEYWORD}


def make_train_config(config_cls: type, params: Mapping[str, Any], run_dir: Path | None) -> Any:
    """``TrainConfig(**params, <out field>=run_dir)``; ValueError naming parameters it has no field for.

    The output folder goes to the first field named one of ``out, out_dir, output_dir, run_dir, logdir,
    log_dir`` (as a Path when that field's annotation mentions Path, else as a string). With ``run_dir=None``
    only the names are checked.
    """
    fields = _config_fields(config_cls)
    unknown = sorted(set(params) - set(fields))
    if unknown:
        raise ValueError(
            f"deep.train.TrainConfig has no field {', '.join(map(repr, unknown))}; its fields: {', '.join(fields)}"
        )
    out_field = next((n for n in _OUT_FIELDS if n in fields), None)
    if out_field is None:
        raise ValueError(f"deep.train.TrainConfig has no output-folder field (one of {', '.join(_OUT_FIELDS)})")
    if out_field in params:
        raise ValueError(f"parameter {out_field!r} is set by the sweep engine (the run folder); remove it")
    if run_dir is None:
        return None
    kwargs = dict(params)
    kwargs[out_field] = run_dir if "Path" in fields[out_field] else str(run_dir)
    return config_cls(**kwargs)


def _scalar(v: Any) -> Any:
    """``v`` as JSON data if it is a scalar (numbers, strings, paths, 0-d arrays), else None."""
    if isinstance(v, (str, int, float, bool)):
        return v
    if isinstance(v, Path):
        return str(v)
    if hasattr(v, "item") and getattr(v, "size", 2) == 1:
        return v.item()
    return None


def _summary_of(result: Any) -> dict[str, Any]:
    """The JSON summary of a TrainResult: its scalar fields, short lists of scalars, mappings of scalars."""
    if result is None:
        return {}
    if dataclasses.is_dataclass(result) and not isinstance(result, type):
        raw: Any = {f.name: getattr(result, f.name) for f in dataclasses.fields(result)}
    elif isinstance(result, Mapping):
        raw = dict(result)
    else:
        return {"result": repr(result)}
    out: dict[str, Any] = {}
    for k, v in raw.items():
        if v is None or _scalar(v) is not None:
            out[k] = None if v is None else _scalar(v)
        elif isinstance(v, (list, tuple)) and len(v) <= 64 and all(_scalar(x) is not None for x in v):
            out[k] = [_scalar(x) for x in v]
        elif isinstance(v, Mapping) and len(v) <= 256 and all(_scalar(x) is not None for x in v.values()):
            out[k] = {str(kk): _scalar(x) for kk, x in v.items()}
    return out


#: TrainConfig fields the engine sets itself (a sweep may not).
_ENGINE_FIELDS = ("resume",)
#: TrainConfig fields given a value in workers unless the sweep sets them: no progress bar in a log file, one
#: torch thread per run (parallelism comes from Ray).
_WORKER_DEFAULTS = {"progress": False, "threads": 1}
_CHECKPOINT = "checkpoint.pt"


class TrainRun:
    """The default run function: ``deep.train.train(TrainConfig(**params, out=run_dir))``, summary = TrainResult.

    - The parameters of a run must be fields of ``TrainConfig``, except the output folder and ``resume``, which
      the engine sets; ``check`` names the others before any run starts.
    - In a worker ``progress`` defaults to False and ``threads`` to 1 (unless the sweep sets them).
    - Resumable: when an earlier attempt of the run died after writing a ``checkpoint.pt`` in the run's ``work/``
      folder, the retry passes ``resume=True`` and deep.train continues exactly from it; without a checkpoint the
      earlier attempt's files are removed and training starts over.
    - A run that ends with status "diverged" raises (the run is failed, with deep.train's message).
    - The summary keeps TrainResult's scalar fields and its ``final_eval``.
    """

    resumable = True

    def check(self, params: Mapping[str, Any]) -> None:
        """ValueError naming a parameter TrainConfig has no field for, one the engine sets, or a bad value
        (TrainConfig's own validation, on a config built with a placeholder folder)."""
        config_cls, _ = _train_api()
        for key in _ENGINE_FIELDS:
            if key in params:
                raise ValueError(f"parameter {key!r} is set by the sweep engine (retries resume by themselves)")
        make_train_config(config_cls, params, Path("unused"))

    def env_steps(self, params: Mapping[str, Any]) -> int:
        """:func:`training_steps` with TrainConfig's defaults for what the run does not set."""
        try:
            config_cls, _ = _train_api()
        except ValueError:
            return training_steps(params)
        return training_steps(params, _defaults(config_cls))

    def __call__(self, params: dict[str, Any], run_dir: Path) -> dict[str, Any]:
        self.check(params)
        config_cls, train = _train_api()
        fields = _config_fields(config_cls)
        kwargs = {k: v for k, v in _WORKER_DEFAULTS.items() if k in fields and k not in params} | dict(params)
        if (run_dir / _CHECKPOINT).exists() and "resume" in fields:
            kwargs["resume"] = True
        else:
            _clear(run_dir)  # an earlier attempt that died before its first checkpoint
        result = train(make_train_config(config_cls, kwargs, run_dir))
        summary = _summary_of(result)
        if summary.get("status") not in (None, "finished"):
            raise RuntimeError(f"training {summary.get('status')}: {summary.get('message')}")
        summary["resumed"] = bool(kwargs.get("resume", False))
        return summary


#: The default run function (see :class:`TrainRun`).
train_run = TrainRun()


def _clear(folder: Path) -> None:
    for p in list(folder.iterdir()):
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()


class DecompositionRun:
    """The uncertainty-decomposition analysis of §4.4 as a run: ``deep.decomposition.run_decomposition(**params,
    out=run_dir)``.

    - The parameters are run_decomposition's keyword arguments (``env``, ``algo``, ``seed``, ``train_episodes``,
      ``rollout_episodes``, ``fit_steps``, ``level``, ``grid_levels``, ``preset``, ``config``, ``device``,
      ``episode_length``, ``discrete``); ``out`` and ``learner`` are not parameters.
    - Resumable: run_decomposition reuses a policy already trained in ``run_dir/policy`` (an earlier attempt that
      died while measuring); an attempt that died while training the policy leaves no checkpoint and starts over.
    - The summary: the level, the number of settings, and the entropies of Fig. 6's three settings.
    """

    resumable = True

    def _api(self) -> tuple[Callable[..., Any], dict[str, inspect.Parameter]]:
        (fn,) = _import("deep.decomposition", "run_decomposition")
        return fn, dict(inspect.signature(fn).parameters)

    def check(self, params: Mapping[str, Any]) -> None:
        _, sig = self._api()
        names = set(sig) - {"out", "learner"}
        unknown = sorted(set(params) - names)
        if unknown:
            raise ValueError(
                f"deep.decomposition.run_decomposition has no parameter {', '.join(map(repr, unknown))}; its"
                f" parameters: {', '.join(sorted(names))}"
            )

    def env_steps(self, params: Mapping[str, Any]) -> int:
        """T · (train_episodes + L² · rollout_episodes): the nominal training, then rollouts at each of the L × L
        noise settings (L levels: grid_levels plus none and level). Model fitting takes no environment steps."""
        fn, _ = self._api()
        p = {**_defaults(fn), **params}
        length = int(p.get("episode_length") or DEFAULT_EPISODE_LENGTH)
        levels = len(dict.fromkeys([*p["grid_levels"], "none", p["level"]]))
        return length * (int(p["train_episodes"]) + levels * levels * int(p["rollout_episodes"]))

    def __call__(self, params: dict[str, Any], run_dir: Path) -> dict[str, Any]:
        self.check(params)
        fn, _ = self._api()
        if not (run_dir / "policy" / "checkpoint.pt").exists():
            _clear(run_dir)
        report = fn(**{"progress": False, **params}, out=run_dir)
        summary: dict[str, Any] = {"level": report.level, "settings": len(report.rows)}
        for name, (e, i) in report.settings().items():
            row = report.row(e, i)
            summary[name] = {
                "environment_entropy": row.environment_entropy,
                "interaction_entropy": row.interaction_entropy,
            }
        return summary


#: The decomposition analysis as a run function (``run_fn = "deep.sweep.runfns:decomposition_run"``).
decomposition_run = DecompositionRun()
