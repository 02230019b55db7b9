"""Sweep configurations: a grid of training runs read from TOML or YAML, expanded into run records.

A sweep file has up to four top-level tables (see ``docs/sweeps.md`` for the full format)::

    [sweep]                      # name (required), description, run_fn ("module:function"), max_retries
    [resources]                  # per-run Ray request: num_cpus (default 1), num_gpus (default 0), memory_gb
    [fixed]                      # parameters shared by every run (episodes, episode_length, eval_every, ...)
    [[grid]]                     # one or more grids; each is the Cartesian product of its lists
    env = ["simple_tag", "simple_push"]
    algo = ["are_ac", "maddpg"]
    noise = ["mid", "high"]
    seed = [111, 112, 113, 114, 115]
    # optional per grid: group = "name", [grid.fixed] and [grid.resources] (override the top-level ones)

The runs of a sweep are the union over its grids of their products; a run's parameters are its grid point plus
the fixed parameters (the grid's own ``fixed`` over the top-level ones). Its id is a readable slug of its grid
point, in the order the axes are written (``env=simple_tag__algo=are_ac__noise=mid__seed=111``), prefixed by the
grid's group when it has one; ids are stable (adding seeds or grids never renames a run) and checked unique.

Every run must name ``env``, ``algo`` and ``seed``; the values of the parameters the project knows (env, algo,
noise, seed, episodes, episode_length, eval_every, eval_episodes, rho_env, rho_int) are validated here, other
parameters pass through to the run function. Any problem raises ValueError naming the key.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from deep.envs import ENV_NAMES, NOISE_LEVELS

__all__ = [
    "ALGORITHMS",
    "ENVIRONMENTS",
    "NOISE_LEVELS",
    "REQUIRED_PARAMS",
    "Resources",
    "RunSpec",
    "SweepConfig",
    "load_config",
    "parse_config",
    "run_id_for",
]

#: The learners of ``deep.train`` (§4.1 baselines, §4.3 ablations).
ALGORITHMS: tuple[str, ...] = ("are_ac", "maddpg", "m3ddpg", "rmaddpg", "gum", "eom", "iom")
#: The environments of ``deep.train`` (Appendix B.1, :data:`deep.envs.ENV_NAMES`), besides ``tabular:NAME`` /
#: ``tabular:PATH`` (a built-in game of :mod:`are_ref.games` or a game file).
ENVIRONMENTS: tuple[str, ...] = ENV_NAMES
#: Parameters every run must have (the report groups by them).
REQUIRED_PARAMS: tuple[str, ...] = ("env", "algo", "seed")

_TOP_KEYS = ("sweep", "resources", "fixed", "grid")
_SWEEP_KEYS = ("name", "description", "run_fn", "max_retries")
_RESOURCE_KEYS = ("num_cpus", "num_gpus", "memory_gb")
_GRID_RESERVED = ("group", "fixed", "resources")
_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_SLUG_UNSAFE = re.compile(r"[^A-Za-z0-9._-]")
#: Longest run id kept verbatim; longer ones are cut and get a hash suffix (file names stop at 255 bytes).
MAX_RUN_ID = 150


@dataclass(frozen=True)
class Resources:
    """What one run asks Ray for: ``num_cpus`` (> 0), ``num_gpus`` (≥ 0, fractional allowed), ``memory_gb``."""

    num_cpus: float = 1.0
    num_gpus: float = 0.0
    memory_gb: float | None = None

    def ray_options(self) -> dict[str, Any]:
        """Keyword arguments for ``ray.remote(...).options``."""
        opts: dict[str, Any] = {"num_cpus": self.num_cpus, "num_gpus": self.num_gpus}
        if self.memory_gb is not None:
            opts["memory"] = int(self.memory_gb * 2**30)
        return opts


@dataclass(frozen=True)
class RunSpec:
    """One training run: its id, the parameters given to the run function, its grid's group and resources.

    ``axes`` are the names of the grid parameters (those in the id), in config order.
    """

    run_id: str
    params: Mapping[str, Any]
    axes: tuple[str, ...]
    group: str | None = None
    resources: Resources = field(default_factory=Resources)

    def to_json(self) -> dict[str, Any]:
        """The record written to ``params.json``."""
        return {
            "run_id": self.run_id,
            "group": self.group,
            "axes": list(self.axes),
            "params": dict(self.params),
            "resources": {
                "num_cpus": self.resources.num_cpus,
                "num_gpus": self.resources.num_gpus,
                "memory_gb": self.resources.memory_gb,
            },
        }


@dataclass(frozen=True)
class SweepConfig:
    """An expanded sweep: its name, the runs in config order, and where it came from.

    ``run_fn`` is a ``"module:function"`` path or None for the default (``deep.sweep.runfns:train_run``);
    ``max_retries`` is the default retry cap (the CLI's ``--max-retries`` overrides it); ``source`` the file read.
    """

    name: str
    runs: tuple[RunSpec, ...]
    description: str = ""
    run_fn: str | None = None
    max_retries: int = 2
    source: str | None = None

    def __len__(self) -> int:
        return len(self.runs)

    @property
    def run_ids(self) -> tuple[str, ...]:
        return tuple(r.run_id for r in self.runs)

    def fingerprint(self) -> str:
        """A hash of the runs (ids and parameters): equal for configs that define the same sweep."""
        blob = json.dumps([r.to_json() for r in self.runs], sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


# --------------------------------------------------------------------------------------------------------------
# run ids


def _slug_value(value: Any) -> str:
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, float):
        text = repr(value)
    else:
        text = str(value)
    return _SLUG_UNSAFE.sub("-", text) or "-"


def run_id_for(point: Mapping[str, Any], axes: tuple[str, ...], group: str | None = None) -> str:
    """The run id of a grid point: ``[group__]k1=v1__k2=v2...`` over ``axes`` in order.

    Characters outside ``[A-Za-z0-9._-]`` in values become ``-`` (``tabular:matching_pennies`` →
    ``tabular-matching_pennies``); ids longer than :data:`MAX_RUN_ID` are cut and end in a hash of the full id.
    """
    parts = [f"{k}={_slug_value(point[k])}" for k in axes]
    if group:
        parts.insert(0, _SLUG_UNSAFE.sub("-", group))
    rid = "__".join(parts) or "run"
    if len(rid) > MAX_RUN_ID:
        digest = hashlib.sha1(rid.encode()).hexdigest()[:10]
        rid = f"{rid[: MAX_RUN_ID - 12]}__{digest}"
    return rid


# --------------------------------------------------------------------------------------------------------------
# validation


def _is_scalar(v: Any) -> bool:
    return isinstance(v, (str, int, float, bool))


def _check_json_value(key: str, v: Any) -> None:
    if _is_scalar(v):
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{key}: {v!r} is not a finite number")
        return
    if isinstance(v, list):
        for item in v:
            _check_json_value(key, item)
        return
    if isinstance(v, dict):
        for k, item in v.items():
            _check_json_value(f"{key}.{k}", item)
        return
    raise ValueError(f"{key}: {v!r} ({type(v).__name__}) is not a string, number, boolean, list or table")


def _positive_int(key: str, v: Any) -> None:
    if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
        raise ValueError(f"{key} must be a positive integer, got {v!r}")


def _check_param(key: str, v: Any, where: str) -> None:
    """Validate the value of one parameter the project knows; others are only checked to be JSON data."""
    name = f"{where}.{key}"
    _check_json_value(name, v)
    if key == "env":
        if not isinstance(v, str) or not (v in ENVIRONMENTS or (v.startswith("tabular:") and len(v) > 8)):
            raise ValueError(
                f"{name}: unknown environment {v!r}; expected one of {', '.join(ENVIRONMENTS)} or tabular:NAME"
            )
    elif key == "algo":
        if v not in ALGORITHMS:
            raise ValueError(f"{name}: unknown algorithm {v!r}; expected one of {', '.join(ALGORITHMS)}")
    elif key == "noise":
        if v not in NOISE_LEVELS:
            raise ValueError(f"{name}: unknown noise level {v!r}; expected one of {', '.join(NOISE_LEVELS)}")
    elif key == "seed":
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"{name} must be a non-negative integer, got {v!r}")
    elif key in ("episodes", "episode_length", "eval_episodes"):
        _positive_int(name, v)
    elif key == "eval_every":
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"{name} must be an integer ≥ 0 (0: evaluate after the last episode only), got {v!r}")
    elif key in ("rho_env", "rho_int"):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ValueError(f"{name} must be a finite number ≥ 0, got {v!r}")


def _check_table(value: Any, where: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ValueError(f"{where} must be a table (mapping), got {type(value).__name__}")
    for key in value:
        if not isinstance(key, str) or not _NAME_RE.match(key):
            raise ValueError(f"{where}: parameter name {key!r} must be an identifier (letters, digits, _)")
    return value


def _parse_resources(raw: Any, where: str, base: Resources) -> Resources:
    table = _check_table(raw, where)
    for key in table:
        if key not in _RESOURCE_KEYS:
            raise ValueError(f"{where}.{key}: unknown resource; expected one of {', '.join(_RESOURCE_KEYS)}")
    values: dict[str, Any] = {
        "num_cpus": base.num_cpus,
        "num_gpus": base.num_gpus,
        "memory_gb": base.memory_gb,
    }
    for key, v in table.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{where}.{key} must be a number, got {v!r}")
        if key == "num_cpus" and v <= 0:
            raise ValueError(f"{where}.num_cpus must be > 0, got {v!r}")
        if v < 0:
            raise ValueError(f"{where}.{key} must be ≥ 0, got {v!r}")
        values[key] = float(v)
    return Resources(**values)


def _parse_fixed(raw: Any, where: str) -> dict[str, Any]:
    table = _check_table(raw, where)
    for key, v in table.items():
        _check_param(key, v, where)
    return dict(table)


def _expand_grid(raw: Any, where: str, fixed: dict[str, Any], resources: Resources) -> list[RunSpec]:
    table = _check_table(raw, where)
    group = table.get("group")
    if group is not None and (not isinstance(group, str) or not _NAME_RE.match(group)):
        raise ValueError(f"{where}.group must be an identifier (letters, digits, _), got {group!r}")
    own_fixed = _parse_fixed(table.get("fixed", {}), f"{where}.fixed")
    res = _parse_resources(table.get("resources", {}), f"{where}.resources", resources)
    axes = tuple(k for k in table if k not in _GRID_RESERVED)
    if not axes:
        raise ValueError(f"{where}: a grid needs at least one parameter list (e.g. seed = [111, 112])")
    merged_fixed = {**fixed, **own_fixed}
    for key in axes:
        values = table[key]
        if not isinstance(values, list) or not values:
            raise ValueError(f"{where}.{key} must be a non-empty list of values (write [{values!r}] for one value)")
        for v in values:
            if not _is_scalar(v):
                raise ValueError(f"{where}.{key}: grid values must be strings, numbers or booleans, got {v!r}")
            _check_param(key, v, where)
        if len(set(map(repr, values))) != len(values):
            raise ValueError(f"{where}.{key} lists a value twice: {values!r}")
        if key in merged_fixed:
            raise ValueError(f"{where}.{key} is both a grid axis and a fixed parameter")
    keys = set(axes) | set(merged_fixed)
    if "noise" in keys and keys & {"rho_env", "rho_int"}:
        both = ", ".join(sorted(keys & {"rho_env", "rho_int"}))
        raise ValueError(f"{where}: give either noise (a level for both sources) or {both}, not both")
    for key in REQUIRED_PARAMS:
        if key not in axes and key not in merged_fixed:
            raise ValueError(f"{where}: every run needs {key!r} (as a grid list or in [fixed])")
    runs = []
    for combo in itertools.product(*(table[k] for k in axes)):
        point = dict(zip(axes, combo, strict=True))
        params = {**point, **merged_fixed}
        rid = run_id_for(point, axes, group)
        runs.append(RunSpec(rid, MappingProxyType(params), axes, group, res))
    return runs


def parse_config(raw: Mapping[str, Any], source: str | None = None) -> SweepConfig:
    """Validate a sweep mapping (as read from TOML/YAML) and expand its grids; ValueError names the bad key."""
    if not isinstance(raw, Mapping):
        raise ValueError(f"a sweep config must be a table at the top level, got {type(raw).__name__}")
    for key in raw:
        if key not in _TOP_KEYS:
            raise ValueError(f"unknown top-level key {key!r}; expected {', '.join(_TOP_KEYS)}")
    sweep = _check_table(raw.get("sweep", {}), "sweep")
    for key in sweep:
        if key not in _SWEEP_KEYS:
            raise ValueError(f"sweep.{key}: unknown key; expected one of {', '.join(_SWEEP_KEYS)}")
    name = sweep.get("name")
    if not isinstance(name, str) or not _SLUG_UNSAFE.sub("", name) or _SLUG_UNSAFE.search(name):
        raise ValueError(f"sweep.name must be a non-empty name of letters, digits, '.', '_' or '-', got {name!r}")
    description = sweep.get("description", "")
    if not isinstance(description, str):
        raise ValueError(f"sweep.description must be a string, got {description!r}")
    run_fn = sweep.get("run_fn")
    if run_fn is not None and (not isinstance(run_fn, str) or run_fn.count(":") != 1):
        raise ValueError(f"sweep.run_fn must be 'module:function', got {run_fn!r}")
    max_retries = sweep.get("max_retries", 2)
    if isinstance(max_retries, bool) or not isinstance(max_retries, int) or max_retries < 0:
        raise ValueError(f"sweep.max_retries must be an integer ≥ 0, got {max_retries!r}")
    resources = _parse_resources(raw.get("resources", {}), "resources", Resources())
    fixed = _parse_fixed(raw.get("fixed", {}), "fixed")
    if "grid" not in raw:
        raise ValueError("grid: missing; a sweep needs a [grid] table or [[grid]] tables")
    grids = raw["grid"]
    grid_list = grids if isinstance(grids, list) else [grids]
    if not grid_list:
        raise ValueError("grid: an empty list of grids")
    runs: list[RunSpec] = []
    for i, g in enumerate(grid_list):
        runs += _expand_grid(g, f"grid[{i}]" if len(grid_list) > 1 else "grid", fixed, resources)
    seen: dict[str, RunSpec] = {}
    for r in runs:
        if r.run_id in seen:
            raise ValueError(
                f"grid: two runs get the id {r.run_id!r} (give the grids distinct 'group' names, or remove the"
                " duplicate point)"
            )
        seen[r.run_id] = r
    return SweepConfig(
        name=name,
        runs=tuple(runs),
        description=description,
        run_fn=run_fn,
        max_retries=max_retries,
        source=source,
    )


def load_config(path: str | Path) -> SweepConfig:
    """Read a sweep file (``.toml`` via :mod:`tomllib`; ``.yaml``/``.yml`` via PyYAML) and expand it."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: no such sweep config file")
    suffix = p.suffix.lower()
    try:
        if suffix == ".toml":
            with p.open("rb") as fh:
                raw: Any = tomllib.load(fh)
        elif suffix in (".yaml", ".yml"):
            import yaml

            with p.open(encoding="utf-8") as fh:
                raw = yaml.safe_load(fh)
        else:
            raise ValueError(f"{p}: a sweep config must end in .toml, .yaml or .yml")
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{p}: not valid TOML: {err}") from err
    except ImportError as err:
        raise ValueError(f"{p}: reading YAML needs PyYAML (pip install 'are-ref[sweep]')") from err
    except Exception as err:
        if type(err).__module__.startswith("yaml"):
            raise ValueError(f"{p}: not valid YAML: {err}") from err
        raise
    try:
        return parse_config(raw if raw is not None else {}, source=str(p))
    except ValueError as err:
        raise ValueError(f"{p}: {err}") from err
