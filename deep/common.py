r"""Shared plumbing of the deep learners: seeding and RNG state, devices, atomic files, divergence checks,
exploration schedules, target-network updates and the run's provenance.

Nothing here is specific to one algorithm; each function is small and documented with what it guarantees.

- :func:`seed_everything` / :func:`rng_state` / :func:`set_rng_state`: the global Python, numpy and torch
  generators (saved in checkpoints so that a resumed run continues exactly).
- :func:`resolve_device`: "cpu" | "cuda" | "auto" to a :class:`torch.device`, with a clear error.
- :func:`atomic_torch_save`: ``torch.save`` through the project's one atomic writer
  (:func:`are_ref.io.write_atomic`, which text files use directly) — a crash leaves the previous file intact.
- :func:`save_checkpoint` / :func:`load_checkpoint`: checkpoints that need no pickle. What is not a tensor (numpy
  arrays and scalars: the replay buffer, numpy's generator states) is stored as tensors and plain data
  (:func:`to_plain`), so that loading uses ``torch.load(weights_only=True)`` and a file that carries any other
  Python object — pickled code — is refused (:class:`CheckpointError`), never run. The previous checkpoint is kept
  beside the new one (``checkpoint.prev.pt``), and a damaged file (empty, truncated, random bytes) is named as such.
- :class:`DivergenceError` and :func:`check_finite_losses` / :func:`check_finite_parameters`: a NaN or inf stops
  the run with the network's name and the step.
- :func:`exploration_scale`: ε(t) = ε_end + (ε_start − ε_end) e^{−t/τ} with τ the "epsilon decay" of Table 2.
- :func:`soft_update`: θ' ← τ θ + (1 − τ) θ' (Table 2: τ = 0.001).
- :func:`versions`: python, torch, numpy and package versions and the git commit, for ``config.json``.
- :func:`mujoco_log_in`: MuJoCo's log (``MUJOCO_LOG.TXT``, written on a simulator warning) in the run folder
  instead of the current folder.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import math
import os
import pickle
import platform
import random
import re
import secrets
import subprocess
import zipfile
from collections.abc import Iterable, Iterator, Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import torch

from are_ref.io import write_atomic

__all__ = [
    "CHECKPOINT_FORMAT",
    "CheckpointError",
    "DivergenceError",
    "atomic_torch_save",
    "from_plain",
    "load_checkpoint",
    "mujoco_log_in",
    "previous_checkpoint",
    "save_checkpoint",
    "to_plain",
    "check_finite_losses",
    "check_finite_parameters",
    "exploration_scale",
    "resolve_device",
    "rng_state",
    "seed_everything",
    "set_rng_state",
    "soft_update",
    "versions",
]


class DivergenceError(RuntimeError):
    """A loss or a parameter became NaN or infinite.

    Attributes
    ----------
    network : the network (or loss) that diverged, e.g. ``"critic"`` or ``"losses/critic_0"``.
    step : the environment step at which it was detected.
    """

    def __init__(self, network: str, step: int, detail: str) -> None:
        super().__init__(f"divergence in {network} at step {step}: {detail}")
        self.network = network
        self.step = step


def seed_everything(seed: int, *, deterministic: bool = True) -> None:
    """Seed Python's, numpy's and torch's global generators; ask torch for deterministic kernels.

    ``torch.use_deterministic_algorithms(True, warn_only=True)``: on CPU every kernel the learners use is
    deterministic; on CUDA the cuBLAS workspace is pinned (``CUBLAS_WORKSPACE_CONFIG``) and any kernel without a
    deterministic version warns instead of failing.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    random.seed(int(seed))
    np.random.seed(int(seed) % 2**32)  # noqa: NPY002 — the global generator is what third-party code may use
    torch.manual_seed(int(seed))
    if deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True, warn_only=True)


def rng_state() -> dict[str, Any]:
    """The global generators' states (python, numpy, torch CPU and CUDA if initialised)."""
    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": np.random.get_state(),  # noqa: NPY002 — saved so that a resume restores it
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["torch_cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Restore what :func:`rng_state` returned."""
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])  # noqa: NPY002 — restores what rng_state saved
    torch.set_rng_state(torch.as_tensor(state["torch"]).cpu())  # a map_location may have moved it
    if "torch_cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([torch.as_tensor(s).cpu() for s in state["torch_cuda"]])


def resolve_device(device: str | torch.device) -> torch.device:
    """``"cpu"``, ``"cuda"``, ``"cuda:N"`` or ``"auto"`` (cuda when available) as a device; ValueError otherwise."""
    if isinstance(device, torch.device):
        return device
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cpu":
        return torch.device("cpu")
    if isinstance(device, str) and device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ValueError(f"device {device!r} requested but CUDA is not available (torch {torch.__version__})")
        return torch.device(device)
    raise ValueError(f"unknown device {device!r}: expected 'cpu', 'cuda', 'cuda:N' or 'auto'")


def atomic_torch_save(obj: Any, path: str | os.PathLike[str]) -> None:
    """``torch.save(to_plain(obj), path)`` that never leaves a half-written file: serialised in memory, then written
    by :func:`are_ref.io.write_atomic` (temporary file, fsync, ``os.replace``). What it writes loads with
    ``torch.load(weights_only=True)``; ``obj`` must be made of what :func:`to_plain` accepts."""
    buf = io.BytesIO()
    torch.save(to_plain(obj), buf)
    write_atomic(path, buf.getvalue())


# ----------------------------------------------------------------------------------------------------------------
# checkpoints without pickle

#: The ``format`` entry of every checkpoint :func:`save_checkpoint` writes (2: tensors and plain data only).
CHECKPOINT_FORMAT = "are-ref-checkpoint/2"
#: The tag of a numpy array stored as its bytes (a uint8 tensor), its dtype and its shape.
_NDARRAY = "__ndarray__"


class CheckpointError(ValueError):
    """A checkpoint file that is not used.

    Attributes
    ----------
    path : the file.
    problem : what is wrong with it (the message without the path).
    damaged : True when the file is damaged (empty, truncated, not a checkpoint); False when it was refused
        because it holds Python objects other than tensors and plain data (it could run code when unpickled).
    """

    def __init__(self, path: Path, problem: str, *, damaged: bool) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = path
        self.problem = problem
        self.damaged = damaged


def to_plain(obj: Any, where: str = "checkpoint") -> Any:
    """``obj`` in the types ``torch.load(weights_only=True)`` reads: tensors, None, bool, int, float, str, and
    lists, tuples and dicts (str or int keys) of them. A numpy array becomes ``{"__ndarray__": its bytes as a uint8
    tensor, "dtype": …, "shape": …}`` (exact, any byte order), a numpy scalar its Python value.

    Raises TypeError naming the place (``where``) of anything else: such an object would need pickle to store.
    """
    if obj is None or isinstance(obj, bool | str | torch.Tensor):
        return obj
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in "biufc" or obj.dtype.fields is not None:
            raise TypeError(f"{where}: a numpy array of dtype {obj.dtype} cannot be stored without pickle")
        raw = np.ascontiguousarray(obj).reshape(-1).view(np.uint8)
        return {_NDARRAY: torch.from_numpy(raw.copy()), "dtype": obj.dtype.str, "shape": list(obj.shape)}
    if isinstance(obj, np.generic):  # before int/float: np.float64 is a float, and would pickle as numpy's
        return to_plain(obj.item(), where)
    if isinstance(obj, int | float):
        return int(obj) if isinstance(obj, int) else float(obj)
    if isinstance(obj, list | tuple):
        items = [to_plain(v, f"{where}[{k}]") for k, v in enumerate(obj)]
        return tuple(items) if isinstance(obj, tuple) else items
    if isinstance(obj, dict):
        if _NDARRAY in obj:
            raise TypeError(f"{where}: the key {_NDARRAY!r} is reserved for numpy arrays")
        out: dict[Any, Any] = {}
        for k, v in obj.items():
            if isinstance(k, bool) or not isinstance(k, str | int):
                raise TypeError(f"{where}: a dict key of type {type(k).__name__} cannot be stored without pickle")
            out[k] = to_plain(v, f"{where}.{k}")
        return out
    raise TypeError(f"{where}: {type(obj).__name__} cannot be stored without pickle")


def from_plain(obj: Any) -> Any:
    """The inverse of :func:`to_plain`: tagged numpy arrays back to arrays (with their dtype, shape and bytes)."""
    if isinstance(obj, dict):
        if _NDARRAY in obj:
            raw, dtype, shape = obj[_NDARRAY], np.dtype(obj["dtype"]), tuple(int(n) for n in obj["shape"])
            if not isinstance(raw, torch.Tensor) or raw.dtype != torch.uint8:
                raise ValueError("a stored numpy array is not a uint8 tensor")
            if dtype.kind not in "biufc" or dtype.fields is not None:  # never objects, whatever the file says
                raise ValueError(f"a stored numpy array has dtype {dtype}, not a number type")
            return raw.cpu().numpy().view(dtype).reshape(shape)
        return {k: from_plain(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [from_plain(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(from_plain(v) for v in obj)
    return obj


def previous_checkpoint(path: str | os.PathLike[str]) -> Path:
    """Where :func:`save_checkpoint` keeps the checkpoint it replaces: ``checkpoint.pt`` → ``checkpoint.prev.pt``."""
    p = Path(path)
    return p.with_name(f"{p.stem}.prev{p.suffix}")


def _keep_previous(path: Path) -> None:
    """Make ``path``'s current content the previous checkpoint, atomically: a hard link renamed over it (no copy),
    or a copy through :func:`write_atomic` where the file system has no hard links."""
    prev = previous_checkpoint(path)
    tmp = path.with_name(f".{prev.name}.{secrets.token_hex(6)}.tmp")
    try:
        os.link(path, tmp)
    except OSError:
        write_atomic(prev, path.read_bytes())
        return
    try:
        os.replace(tmp, prev)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def save_checkpoint(obj: Mapping[str, Any], path: str | os.PathLike[str], *, keep_previous: bool = True) -> Path:
    """Write the checkpoint ``obj`` (a mapping of what :func:`to_plain` accepts) to ``path`` atomically; return it.

    With ``keep_previous``, the file it replaces becomes ``previous_checkpoint(path)``: at every moment both files
    are whole (the new one or the old one), so a checkpoint damaged later still leaves one to fall back on.
    Raises TypeError (nothing written) for an object that would need pickle, OSError when the folder cannot be
    written.
    """
    payload = {"format": CHECKPOINT_FORMAT, **to_plain(dict(obj))}
    buf = io.BytesIO()
    torch.save(payload, buf)
    target = Path(path)
    if keep_previous and target.is_file():
        _keep_previous(target)
    return write_atomic(target, buf.getvalue())


def _damaged(path: Path, problem: str) -> CheckpointError:
    return CheckpointError(path, f"the checkpoint is damaged ({problem})", damaged=True)


def load_checkpoint(path: str | os.PathLike[str], *, map_location: Any = "cpu") -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint` with ``torch.load(weights_only=True)``.

    Raises FileNotFoundError when ``path`` does not exist, and :class:`CheckpointError` (a ValueError) naming the
    file when it is empty, truncated or not a checkpoint (``damaged``), or when it holds Python objects other than
    tensors and plain data (refused, not loaded: unpickling them could run code).
    """
    p = Path(path)
    size = p.stat().st_size
    if size == 0:
        raise _damaged(p, "empty file")
    if not zipfile.is_zipfile(p):
        raise _damaged(p, f"{size} bytes that are not a torch checkpoint archive: truncated or overwritten")
    try:
        with zipfile.ZipFile(p) as zf:
            if any(info.compress_type != zipfile.ZIP_STORED for info in zf.infolist()):
                raise _damaged(p, "compressed archive members, which torch.save never writes")  # no zip bombs
            bad = zf.testzip()
    except (zipfile.BadZipFile, OSError, EOFError) as err:
        raise _damaged(p, f"unreadable archive: {err}") from None
    if bad is not None:
        raise _damaged(p, f"member {bad} fails its checksum")
    try:
        raw = torch.load(p, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        found = re.search(r"Unsupported global: GLOBAL (\S+)", str(err))
        what = f" ({found.group(1)})" if found else ""
        raise CheckpointError(
            p, f"refused: it holds Python objects other than tensors and plain data{what}, which could run code "
            "when loaded; a checkpoint of this version of are-ref never does (an older one, with pickled numpy "
            "objects, cannot be loaded safely either). It was not loaded", damaged=False) from None
    except (RuntimeError, EOFError, ValueError, KeyError, IndexError) as err:
        raise _damaged(p, f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}") from None
    if not isinstance(raw, dict) or raw.get("format") != CHECKPOINT_FORMAT:
        found_format = raw.get("format") if isinstance(raw, dict) else type(raw).__name__
        raise _damaged(p, f"not an are-ref checkpoint of format {CHECKPOINT_FORMAT!r} (found {found_format!r})")
    try:
        out = from_plain(raw)
    except (ValueError, TypeError, KeyError) as err:
        raise _damaged(p, f"a stored array is malformed: {err}") from None
    del out["format"]
    return dict(out)


def check_finite_losses(losses: Mapping[str, float], step: int) -> None:
    """Raise :class:`DivergenceError` naming the first non-finite loss."""
    for key, value in losses.items():
        if not math.isfinite(value):
            raise DivergenceError(key, step, f"{key} = {value!r}")


def check_finite_parameters(networks: Mapping[str, torch.nn.Module], step: int) -> None:
    """Raise :class:`DivergenceError` naming the first network with a NaN or inf parameter.

    Fast path: one sum per parameter tensor (a NaN or inf entry makes the sum non-finite); only when a sum is not
    finite are the entries themselves inspected, so that a finite tensor whose sum overflows is not reported.
    """
    for name, net in networks.items():
        params = list(net.named_parameters())
        if not params:
            continue
        sums = torch.stack([p.detach().sum() for _, p in params])
        if bool(torch.isfinite(sums).all()):
            continue
        for pname, p in params:
            if not bool(torch.isfinite(p).all()):
                raise DivergenceError(name, step, f"parameter {pname} has non-finite entries")


def exploration_scale(step: int, start: float, end: float, decay: float) -> float:
    r"""ε(t) = end + (start − end) · exp(−t / decay): Table 2's "epsilon decay" read as the e-folding time in steps."""
    if decay <= 0:
        raise ValueError(f"epsilon decay must be > 0 steps, got {decay!r}")
    return float(end + (start - end) * math.exp(-step / decay))


@torch.no_grad()
def soft_update(target: torch.nn.Module, online: torch.nn.Module, tau: float) -> None:
    r"""Polyak averaging θ' ← τ θ + (1 − τ) θ' over matching parameters (Table 2: τ = 0.001)."""
    targets: list[torch.Tensor] = list(target.parameters())
    onlines: list[torch.Tensor] = list(online.parameters())
    if len(targets) != len(onlines):
        raise ValueError(f"soft_update: {len(targets)} target parameters but {len(onlines)} online ones")
    torch._foreach_lerp_(targets, onlines, tau)


def _package_versions(names: Iterable[str]) -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def versions() -> dict[str, Any]:
    """Provenance of a run: interpreter, platform, key package versions and the git commit (None outside git)."""
    commit: str | None
    try:
        root = Path(__file__).resolve().parent.parent
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip() or None
        dirty = subprocess.run(
            ["git", "status", "--porcelain"], cwd=root, capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit, dirty = None, ""
    import are_ref

    return {
        "are_ref": are_ref.__version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "packages": _package_versions(
            ["are-ref", "pettingzoo", "mpe2", "mujoco", "gymnasium", "gymnasium-robotics", "tensorboard", "tqdm"]
        ),
        "git_commit": commit,
        "git_dirty": bool(dirty),
    }


@contextlib.contextmanager
def mujoco_log_in(folder: str | os.PathLike[str]) -> Iterator[Path | None]:
    """Within the block, MuJoCo writes its log (``MUJOCO_LOG.TXT``: each simulator warning, with a date) to
    ``folder/MUJOCO_LOG.TXT`` rather than to the current folder; the previous log file is restored afterwards.

    Uses ``mujoco.MjLogConfig`` (MuJoCo ≥ 3.4; its ``logfile`` is where ``mju_warning`` appends). Yields the log's
    path, or None — doing nothing — where MuJoCo is not installed or has no ``MjLogConfig``. ``folder`` must exist.
    """
    if importlib.util.find_spec("mujoco") is None:
        yield None
        return
    import mujoco

    config_class = getattr(mujoco, "MjLogConfig", None)
    if config_class is None:
        yield None
        return
    log = Path(folder).resolve() / "MUJOCO_LOG.TXT"
    config = config_class.get()
    previous = config.logfile
    config.logfile = str(log)
    config.set()
    try:
        yield log
    finally:
        config = config_class.get()
        config.logfile = previous
        config.set()
