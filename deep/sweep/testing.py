"""Cheap run functions for testing sweeps without the deep learners (importable by Ray workers).

:func:`fake_run` writes the files ``deep.train`` writes (``metrics.csv`` with its namespaced columns,
``config.json``) with deterministic synthetic values, and can be told to misbehave through its parameters:

- ``fail = "always" | "once"``: raise RuntimeError (every attempt, or the first one only);
- ``crash = "always" | "once"``: kill its own process with SIGKILL (a worker dying mid-run);
- ``sleep = seconds``: wait before finishing;
- ``hang = "once"``: wait 120 s on the first attempt only (to interrupt a sweep mid-run, then resume it);
- ``entropy = true``: also log ``entropy/interaction`` and ``entropy/environment`` (decomposition runs).

"once" is remembered by a marker file in the folder ``marker_dir`` (a parameter, required with "once"), named
after a hash of the parameters, so the retry of the same run behaves.

    are-ref sweep configs/smoke.toml --run-fn deep.sweep.testing:fake_run --out /tmp/smoke

:data:`resumable_fake_run` is the same as a resumable run function (see :mod:`deep.sweep.runner`), and
:data:`checkpointed_fake_run` a resumable run that takes time: ``steps`` steps of ``step_s`` seconds, a
``checkpoint.json`` after each, continued from it by a retry (for killing nodes and drivers mid-run).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import signal
import time
from pathlib import Path
from typing import Any

from deep.envs import NOISE_LEVELS

__all__ = [
    "METRIC_COLUMNS",
    "CheckpointedFakeRun",
    "ResumableFakeRun",
    "checkpointed_fake_run",
    "fake_run",
    "resumable_fake_run",
    "synthetic_return",
]

METRIC_COLUMNS = ("episode", "charts/episodic_return", "eval/return", "eval/table1", "losses/critic_0")
_ALGO_BASE = {"are_ac": 2.0, "rmaddpg": 1.5, "m3ddpg": 1.2, "maddpg": 1.0, "gum": 1.4, "eom": 1.1, "iom": 1.3}


def _rho(params: dict[str, Any], which: str) -> float:
    """ρ of one source: its own parameter, else the noise level's, else 0 (off)."""
    if which in params:
        return float(params[which])
    return float(NOISE_LEVELS.get(str(params.get("noise", "none"))) or 0.0)


def synthetic_return(params: dict[str, Any], episode: int, episodes: int) -> float:
    """A made-up learning curve: rises to a level set by the algorithm, lowered by noise, offset by the seed."""
    base = _ALGO_BASE.get(str(params.get("algo")), 0.5)
    noise = _rho(params, "rho_env") + _rho(params, "rho_int")
    seed_offset = (int(params.get("seed", 0)) % 7 - 3) * 0.05
    progress = 1.0 - math.exp(-3.0 * episode / max(episodes, 1))
    return base * progress - 0.3 * noise + seed_offset


def _once(params: dict[str, Any], what: str) -> bool:
    """True the first time this run (by its parameters) asks; remembered in ``params["marker_dir"]``."""
    marker_dir = params.get("marker_dir")
    if not marker_dir:
        raise ValueError(f"{what} = 'once' needs a 'marker_dir' parameter (a folder for the marker files)")
    key = hashlib.sha1(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()[:16]
    marker = Path(marker_dir) / f"{what}-{key}"
    if marker.exists():
        return False
    marker.parent.mkdir(parents=True, exist_ok=True)
    marker.write_text("1")
    return True


def fake_run(params: dict[str, Any], run_dir: Path) -> dict[str, Any]:
    """Write synthetic ``metrics.csv`` and ``config.json`` into ``run_dir``; see the module docstring."""
    episodes = int(params.get("episodes", 4))
    eval_every = int(params.get("eval_every", 2))
    (run_dir / "config.json").write_text(json.dumps(params, indent=2, sort_keys=True))
    columns = list(METRIC_COLUMNS)
    if params.get("entropy"):
        columns += ["entropy/interaction", "entropy/environment"]
    rows = []
    for ep in range(1, episodes + 1):
        ret = synthetic_return(params, ep, episodes)
        row: dict[str, Any] = {"episode": ep, "charts/episodic_return": ret, "losses/critic_0": 1.0 / ep}
        if params.get("entropy"):
            row["entropy/interaction"] = 1.0 + _rho(params, "rho_int")
            row["entropy/environment"] = 0.5 + 2.0 * _rho(params, "rho_env")
        rows.append(row)
        if ep % eval_every == 0 or ep == episodes:
            rows.append({"episode": ep, "eval/return": ret + 0.1, "eval/table1": ret + 0.1})
    # print before misbehaving, so the tests can see stdout lands in the attempt's log.txt
    print(f"fake_run: {params.get('env')} {params.get('algo')} seed {params.get('seed')}")
    crash = params.get("crash")
    if crash == "always" or (crash == "once" and _once(params, "crash")):
        os.kill(os.getpid(), signal.SIGKILL)
    fail = params.get("fail")
    if fail == "always" or (fail == "once" and _once(params, "fail")):
        raise RuntimeError(f"fake_run told to fail ({fail})")
    time.sleep(float(params.get("sleep", 0.0)))
    if params.get("hang") == "once" and _once(params, "hang"):
        time.sleep(120.0)
    with (run_dir / "metrics.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    final = next(r["eval/return"] for r in reversed(rows) if "eval/return" in r)
    return {"final_eval_return": final, "episodes": episodes}


class ResumableFakeRun:
    """:func:`fake_run` as a resumable run function: it writes ``progress.json`` before running, and a retry that
    finds it in its folder (left by an attempt that died) reports ``resumed = True`` in its summary."""

    resumable = True

    def __call__(self, params: dict[str, Any], run_dir: Path) -> dict[str, Any]:
        progress = run_dir / "progress.json"
        resumed = progress.exists()
        if not resumed:
            progress.write_text(json.dumps({"episode": 0}))
        return {**fake_run(params, run_dir), "resumed": resumed}


#: The instance Ray workers import (``deep.sweep.testing:resumable_fake_run``).
resumable_fake_run = ResumableFakeRun()


class CheckpointedFakeRun:
    """A resumable run with checkpoints: ``steps`` steps (default 10) of ``step_s`` seconds (default 0.2), each
    recorded in ``checkpoint.json`` (the step reached) and appended to ``steps.log`` (step, pid); a retry that finds
    the checkpoint continues after it. Then :func:`fake_run`'s files. The summary has ``resumed_from`` (the step
    the attempt started after, 0 for a fresh start) and ``steps``."""

    resumable = True

    def __call__(self, params: dict[str, Any], run_dir: Path) -> dict[str, Any]:
        steps = int(params.get("steps", 10))
        step_s = float(params.get("step_s", 0.2))
        checkpoint = run_dir / "checkpoint.json"
        start = int(json.loads(checkpoint.read_text())["step"]) if checkpoint.exists() else 0
        for step in range(start + 1, steps + 1):
            time.sleep(step_s)
            with (run_dir / "steps.log").open("a") as fh:
                fh.write(f"{step} {os.getpid()}\n")
            tmp = run_dir / ".checkpoint.json.tmp"
            tmp.write_text(json.dumps({"step": step}))
            os.replace(tmp, checkpoint)
        return {**fake_run(params, run_dir), "resumed_from": start, "steps": steps}


#: The instance Ray workers import (``deep.sweep.testing:checkpointed_fake_run``).
checkpointed_fake_run = CheckpointedFakeRun()
