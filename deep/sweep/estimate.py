"""What a sweep costs: environment steps over throughput, in CPU-hours.

For each run, with E = ``episodes``, T = ``episode_length`` and deep.train's evaluation of M = ``eval_episodes``
episodes every K = ``eval_every`` training episodes and once after the last (K = 0: only then),

    steps = T · (E + M · (⌊E / K⌋ + 1))                          (evaluation steps counted at the training rate)
    hours = steps / throughput(env, algo) / 3600                 (wall-clock of one run)
    CPU-hours = Σ_runs hours · num_cpus,   GPU-hours = Σ_runs hours · num_gpus

A run function may count its steps itself (``env_steps(params)``: the decomposition analysis does); parameters a
run does not set take the run function's defaults (``deep.train.TrainConfig``'s for the default one), and
``episode_length`` the environments' default (:data:`DEFAULT_EPISODE_LENGTH`, Table 2's 50).

Throughput is in environment steps per second of one run (one worker, ``torch.set_num_threads(1)``): a single
number given with ``--steps-per-second``, or a JSON file, by default the one ``benchmarks/bench_deep.py --json``
writes (:data:`THROUGHPUT_FILE`, :func:`write_throughput`), read by :func:`load_throughput`. No figure is ever
assumed: without either, the estimate refuses (:class:`ThroughputMissing`, exit code 2) and says how to get one.
The estimate names where its figure comes from. The benchmark measures one environment copy per run
(``num_envs`` = 1); runs with ``num_envs`` > 1 (vectorised rollouts) are estimated at that rate, an upper bound on
their cost, and the estimate says how many runs it applied to.
"""

from __future__ import annotations

import json
import math
import platform
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from deep.envs import DEFAULT_EPISODE_LENGTH as ENV_DEFAULT_EPISODE_LENGTH
from deep.sweep.config import RunSpec, SweepConfig
from deep.sweep.runfns import resolve_run_fn, training_steps

__all__ = [
    "CostEstimate",
    "CostRow",
    "DEFAULT_EPISODE_LENGTH",
    "THROUGHPUT_FILE",
    "Throughput",
    "ThroughputMissing",
    "default_throughput_file",
    "estimate_cost",
    "load_throughput",
    "write_throughput",
    "run_steps",
    "training_steps",
]

#: Episode length of a run without an ``episode_length`` parameter: Table 2's 50 steps, the default of every
#: environment of :func:`deep.envs.make_env`.
DEFAULT_EPISODE_LENGTH: int = ENV_DEFAULT_EPISODE_LENGTH
_WRAPPERS = ("steps_per_second", "steps_per_s", "throughput")

THROUGHPUT_FILE = Path("benchmarks") / "bench_deep.json"
"""Where ``python -m benchmarks.bench_deep --json`` writes the measured throughput and where ``--estimate`` looks
for it, relative to the current folder, then to the project's checkout."""


class ThroughputMissing(ValueError):
    """``--estimate`` has no throughput: neither ``--steps-per-second`` nor a measured file (a ValueError: the
    command line's exit code 2)."""


def default_throughput_file() -> Path | None:
    """The measured throughput file (:data:`THROUGHPUT_FILE`) in the current folder, else in the checkout this
    module belongs to; None when neither exists."""
    for root in (Path.cwd(), Path(__file__).resolve().parents[2]):
        if (root / THROUGHPUT_FILE).is_file():
            return root / THROUGHPUT_FILE
    return None


def write_throughput(path: str | Path, table: Mapping[str, Mapping[str, float]], *, how: str) -> Path:
    """Write ``table`` (env → algo → steps per second of one run) as :func:`load_throughput` reads it, with when,
    where and how it was measured (``how``: the command and clock). Returns the path."""
    rows = {str(e): {str(a): _number(v, f"{e}.{a}") for a, v in row.items()} for e, row in table.items()}
    meta = {"measured": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "machine": platform.node(),
            "processor": platform.processor() or platform.machine(), "how": how}
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"steps_per_second": rows, "measurement": meta}, indent=2) + "\n", encoding="utf-8")
    return out


@dataclass(frozen=True)
class Throughput:
    """Steps per second by (env, algo): ``table[env][algo]``, with ``"*"`` as a wildcard at either level."""

    table: Mapping[str, Mapping[str, float]]
    source: str

    def lookup(self, env: str, algo: str) -> float:
        """The throughput of ``algo`` on ``env``; ValueError naming the pair when the source has none."""
        for e in (env, env.split(":")[0] if ":" in env else env, "*"):
            row = self.table.get(e)
            if row is None:
                continue
            for a in (algo, "*"):
                if a in row:
                    return row[a]
        raise ValueError(f"throughput {self.source} has no entry for env {env!r}, algo {algo!r} (nor a '*' entry)")


def _number(value: Any, where: str) -> float:
    if isinstance(value, Mapping):
        for key in _WRAPPERS:
            if key in value:
                return _number(value[key], where)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{where}: throughput must be a positive number of steps per second, got {value!r}")
    return float(value)


def load_throughput(spec: str | float | None, default_file: str | Path | None = None) -> Throughput:
    """Throughput from a number, a number as text, a JSON file, or — ``spec`` None — the measured file
    (``default_file``, else :func:`default_throughput_file`). Raises :class:`ThroughputMissing` when there is
    none, naming the two ways to give one; nothing is assumed.

    The JSON may be ``{env: {algo: steps_per_s}}``, ``{env: steps_per_s}``, either wrapped in a top-level
    ``"steps_per_second"`` / ``"throughput"`` key (beside which ``"measurement"`` may say when and how), and each
    leaf may be ``{"steps_per_second": x}``.
    """
    if spec is None:
        found = Path(default_file) if default_file is not None else default_throughput_file()
        if found is None or not found.is_file():
            raise ThroughputMissing(
                f"--estimate needs a throughput and assumes none: no measured file {found or THROUGHPUT_FILE} "
                f"(write it with `python -m benchmarks.bench_deep --json {THROUGHPUT_FILE}`, which measures every "
                "learner on this machine) and no --steps-per-second (a number of environment steps per second of "
                "one run, or such a JSON file)"
            )
        loaded = load_throughput(str(found))
        return Throughput(loaded.table, f"the throughput measured by benchmarks/bench_deep.py in {loaded.source}")
    if isinstance(spec, (int, float)) and not isinstance(spec, bool):
        value = _number(spec, "--steps-per-second")
        return Throughput({"*": {"*": value}}, f"{value:g} steps/s (given: --steps-per-second)")
    text = str(spec)
    try:
        value = float(text)
    except ValueError:
        pass
    else:
        value = _number(value, "--steps-per-second")
        return Throughput({"*": {"*": value}}, f"{value:g} steps/s (given: --steps-per-second)")
    path = Path(text)
    if not path.is_file():
        raise ValueError(f"--steps-per-second {text!r} is neither a number nor a JSON file")
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except ValueError as err:
        raise ValueError(f"{path}: not valid JSON: {err}") from err
    source = str(path)
    if isinstance(raw, Mapping) and isinstance(raw.get("measurement"), Mapping):
        m = raw["measurement"]
        source = f"{path} (measured {m.get('measured', '?')} on {m.get('machine', '?')})"
        raw = {k: v for k, v in raw.items() if k != "measurement"}
    if isinstance(raw, Mapping):
        for key in _WRAPPERS:
            if set(raw) == {key} or (key in raw and isinstance(raw[key], Mapping)):
                raw = raw[key]
                break
    if not isinstance(raw, Mapping):
        return Throughput({"*": {"*": _number(raw, str(path))}}, source)
    table: dict[str, dict[str, float]] = {}
    for env, row in raw.items():
        where = f"{path}: {env}"
        if isinstance(row, Mapping) and not any(k in row for k in _WRAPPERS):
            table[str(env)] = {str(a): _number(v, f"{where}.{a}") for a, v in row.items()}
        else:
            table[str(env)] = {"*": _number(row, where)}
    return Throughput(table, source)


@dataclass(frozen=True)
class CostRow:
    """Cost of the runs of one (env, algo): how many, their steps, CPU- and GPU-hours, the throughput used."""

    env: str
    algo: str
    runs: int
    steps: int
    steps_per_second: float
    cpu_hours: float
    gpu_hours: float


@dataclass(frozen=True)
class CostEstimate:
    """Cost of a sweep (see the module docstring); ``rows`` by (env, algo) in config order."""

    sweep: str
    rows: tuple[CostRow, ...]
    throughput_source: str
    vectorised_runs: int = 0
    """Runs with ``num_envs`` > 1, estimated at the one-copy throughput (an upper bound on their cost)."""

    @property
    def runs(self) -> int:
        return sum(r.runs for r in self.rows)

    @property
    def steps(self) -> int:
        return sum(r.steps for r in self.rows)

    @property
    def cpu_hours(self) -> float:
        return sum(r.cpu_hours for r in self.rows)

    @property
    def gpu_hours(self) -> float:
        return sum(r.gpu_hours for r in self.rows)

    def wall_hours(self, cores: int) -> float:
        """Wall-clock on ``cores`` CPU cores fully used (a lower bound: the longest run bounds it from below too)."""
        if cores <= 0:
            raise ValueError(f"cores must be positive, got {cores}")
        return self.cpu_hours / cores

    def describe(self, cores: int | None = None) -> str:
        lines = [
            f"sweep {self.sweep}: {self.runs} runs, {self.steps:,} env steps, {self.cpu_hours:,.1f} CPU-hours"
            + (f", {self.gpu_hours:,.1f} GPU-hours" if self.gpu_hours else "")
            + f" at {self.throughput_source}"
        ]
        if cores:
            lines.append(f"  ≈ {self.wall_hours(cores):,.1f} h wall-clock on {cores} cores")
        if self.vectorised_runs:
            lines.append(f"  {self.vectorised_runs} run(s) set num_envs > 1 (vectorised rollouts): estimated at the "
                         "one-copy throughput, an upper bound on their cost (benchmarks/bench_vector.py measures "
                         "what K copies buy)")
        lines.append(f"  {'env':<18} {'algo':<8} {'runs':>5} {'steps':>15} {'steps/s':>9} {'CPU-h':>9}")
        for r in self.rows:
            lines.append(
                f"  {r.env:<18} {r.algo:<8} {r.runs:>5} {r.steps:>15,} {r.steps_per_second:>9,.0f} {r.cpu_hours:>9,.1f}"
            )
        return "\n".join(lines)


def run_steps(spec: RunSpec, run_fn: Any = None) -> int:
    """Environment steps of one run: the run function's ``env_steps(params)`` when it has one, else
    :func:`training_steps` of its parameters."""
    steps_of = getattr(run_fn, "env_steps", None)
    try:
        return int(steps_of(spec.params)) if callable(steps_of) else training_steps(spec.params)
    except (KeyError, ValueError) as err:
        raise ValueError(f"run {spec.run_id}: {err}") from err


def estimate_cost(config: SweepConfig, throughput: Throughput, run_fn: Any = None) -> CostEstimate:
    """The cost of every run of ``config`` at ``throughput``; steps counted by ``run_fn`` (a run function, its
    ``"module:function"`` path, or None: the config's, else the default) when it knows how."""
    fn = resolve_run_fn(run_fn if run_fn is not None else config.run_fn)
    acc: dict[tuple[str, str], list[float]] = {}
    vectorised = 0
    for spec in config.runs:
        if int(spec.params.get("num_envs") or 1) > 1:
            vectorised += 1
        env, algo = str(spec.params["env"]), str(spec.params["algo"])
        sps = throughput.lookup(env, algo)
        steps = run_steps(spec, fn)
        hours = steps / sps / 3600.0
        row = acc.setdefault((env, algo), [0, 0, sps, 0.0, 0.0])
        row[0] += 1
        row[1] += steps
        row[3] += hours * spec.resources.num_cpus
        row[4] += hours * spec.resources.num_gpus
    rows = tuple(
        CostRow(env, algo, int(v[0]), int(v[1]), float(v[2]), float(v[3]), float(v[4]))
        for (env, algo), v in acc.items()
    )
    return CostEstimate(config.name, rows, throughput.source, vectorised)
