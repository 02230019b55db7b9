"""The game file format (``docs/game-format.md``): a :class:`~are_ref.game.Game`'s fields to a ``.json`` or ``.npz``
file and back.

This module knows the files, not the model: :func:`write_game_file` takes the fields of a game (``name``,
``agent_names``, ``action_names``, ``state_names``, ``gamma``, ``initial``, ``rewards``, ``transitions``) and
:func:`read_game_file` returns them, checked as a file (the header, the field names and types, the nested-list
shapes); :class:`~are_ref.game.Game` validates them as a game. :meth:`Game.save <are_ref.game.Game.save>` and
:func:`are_ref.game.load_game` are the two entry points. Files are written atomically
(:func:`are_ref.io.write_atomic`).

- ``.json``: human-writable; floats are written with ``repr``, which round-trips every finite float64 exactly.
- ``.npz``: compressed arrays for large games, the other fields as a JSON header in the 0-d string array ``meta``.

Hostile files are refused with a ``ValueError`` that starts with the path, before anything large is allocated:
an array over :data:`MAX_ARRAY_BYTES` (the size an ``.npz`` member declares in its header is checked before the
member is read), a ``.json`` file over :data:`MAX_JSON_BYTES`, a number too large for float64, nesting deeper than
:data:`MAX_JSON_DEPTH`, a duplicate key, text that is not UTF-8, and an ``.npz`` that is not a zip archive.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from are_ref.io import write_atomic

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "MAX_ARRAY_BYTES",
    "MAX_JSON_BYTES",
    "MAX_JSON_DEPTH",
    "SUFFIXES",
    "check_array_bytes",
    "game_json",
    "read_game_file",
    "write_game_file",
]

FORMAT_NAME = "are-ref-game"
"""Value of the ``"format"`` field of a saved game (``docs/game-format.md``)."""

FORMAT_VERSION = 1
"""Value of the ``"version"`` field of a saved game written by this module."""

SUFFIXES = (".json", ".npz")
"""The file suffixes a game file may have (case-insensitive)."""

MAX_ARRAY_BYTES = 4 * 2**30
"""The largest array a game may hold, in bytes (4 GiB: a float64 kernel of about 23,000 states × 1 joint action ×
23,000 next states). Checked against the declared shape before allocating, when a file is read and when a
generator such as ``games.make("random", ...)`` is asked for a game."""

MAX_JSON_BYTES = 512 * 2**20
"""The largest ``.json`` game file read, in bytes (512 MiB; Python's parsed lists take several times the text):
larger games belong in ``.npz``."""

MAX_JSON_DEPTH = 64
"""The deepest list/object nesting accepted in a ``.json`` game file (a game needs at most N + 3 levels)."""


def check_array_bytes(shape: tuple[int, ...], field: str, itemsize: int = 8) -> None:
    """Raise ``ValueError`` naming ``field`` when an array of ``shape`` would exceed :data:`MAX_ARRAY_BYTES`.

    Computed in Python integers, so a declared shape whose size overflows int64 is reported, not wrapped.
    """
    count = math.prod(int(d) for d in shape)
    nbytes = count * int(itemsize)
    if nbytes > MAX_ARRAY_BYTES:
        raise ValueError(
            f"{field}: an array of shape {tuple(int(d) for d in shape)} would take {_human_bytes(nbytes)}, over the "
            f"limit of {_human_bytes(MAX_ARRAY_BYTES)} (are_ref.game_format.MAX_ARRAY_BYTES)"
        )


def _human_bytes(n: int) -> str:
    value = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if value < 1024 or unit == "PiB":
            return f"{value:.1f} {unit}" if unit != "B" else f"{n} B"
        value /= 1024
    raise AssertionError("unreachable")


#: The fields of a game other than its arrays, in the order a ``.json`` file lists them.
_NAME_FIELDS = ("name", "agent_names", "action_names", "state_names")


def _suffix(path: str | os.PathLike[str]) -> str:
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(f"{path}: unknown game file suffix {p.suffix!r}; use '.json' or '.npz'")
    return suffix


def _header(fields: Mapping[str, Any]) -> dict[str, Any]:
    """The format and version, then the names (lists, or None), as both formats store them."""
    out: dict[str, Any] = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "name": fields["name"]}
    out["agent_names"] = None if fields["agent_names"] is None else list(fields["agent_names"])
    out["action_names"] = None if fields["action_names"] is None else [list(a) for a in fields["action_names"]]
    out["state_names"] = None if fields["state_names"] is None else list(fields["state_names"])
    return out


def game_json(fields: Mapping[str, Any]) -> str:
    """The ``.json`` text of a game's fields: one top-level key per line, arrays as nested lists."""
    # json writes floats with repr, which round-trips every finite float64 exactly.
    out = _header(fields)
    out["gamma"] = float(fields["gamma"])
    for key in ("initial", "rewards", "transitions"):
        out[key] = np.asarray(fields[key]).tolist()
    body = ",\n".join(f"  {json.dumps(key)}: {json.dumps(value)}" for key, value in out.items())
    return "{\n" + body + "\n}\n"


def write_game_file(path: str | os.PathLike[str], fields: Mapping[str, Any]) -> None:
    """Write a game's fields to ``path``: ``.json`` (:func:`game_json`) or ``.npz`` (compressed arrays).

    Raises:
        ValueError: if the suffix is neither ``.json`` nor ``.npz`` (nothing is written).
    """
    if _suffix(path) == ".json":
        write_atomic(path, game_json(fields))
        return
    buf = io.BytesIO()
    np.savez_compressed(
        buf,
        meta=np.array(json.dumps(_header(fields))),
        gamma=np.array(fields["gamma"], dtype=np.float64),
        rewards=fields["rewards"],
        transitions=fields["transitions"],
        initial=fields["initial"],
    )
    write_atomic(path, buf.getvalue())


def read_game_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The fields of the game file ``path`` (``.json`` or ``.npz``), as keyword arguments of
    :class:`~are_ref.game.Game`.

    Raises:
        ValueError: for an unknown suffix, an unreadable file, a missing or unknown field, a field of the wrong
            type or nested-list shape, or an unknown format version; the message starts with the path and names
            the field.
    """
    p = Path(path)
    return _read_json(p) if _suffix(p) == ".json" else _read_npz(p)


_REQUIRED = ("format", "version", "gamma", "initial", "rewards", "transitions")
_OPTIONAL = _NAME_FIELDS


def _check_header(data: dict[str, Any], path: Path) -> None:
    for key in _REQUIRED:
        if key not in data:
            raise ValueError(f"{path}: missing field {key!r} (required: {', '.join(_REQUIRED)})")
    unknown = sorted(set(data) - set(_REQUIRED) - set(_OPTIONAL))
    if unknown:
        raise ValueError(
            f"{path}: unknown field(s) {', '.join(repr(k) for k in unknown)} "
            f"(allowed: {', '.join(_REQUIRED + _OPTIONAL)})"
        )
    if data["format"] != FORMAT_NAME:
        raise ValueError(f"{path}: field 'format' must be {FORMAT_NAME!r}, got {data['format']!r}")
    version = data["version"]
    if isinstance(version, bool) or not isinstance(version, int):
        raise ValueError(f"{path}: field 'version' must be an integer, got {version!r}")
    if version != FORMAT_VERSION:
        raise ValueError(
            f"{path}: unknown format version {version} in field 'version' "
            f"(this reader knows {FORMAT_VERSION})"
        )


def _string_list(value: Any, field: str, path: Path) -> tuple[str, ...] | None:
    if value is None:
        return None
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ValueError(f"{path}: field {field!r} must be null or a list of strings, got {value!r}")
    return tuple(value)


def _names_fields(data: dict[str, Any], path: Path) -> dict[str, Any]:
    out: dict[str, Any] = {}
    name = data.get("name", "")
    if not isinstance(name, str):
        raise ValueError(f"{path}: field 'name' must be a string, got {name!r}")
    out["name"] = name
    out["agent_names"] = _string_list(data.get("agent_names"), "agent_names", path)
    out["state_names"] = _string_list(data.get("state_names"), "state_names", path)
    actions = data.get("action_names")
    if actions is None:
        out["action_names"] = None
    else:
        if not isinstance(actions, list):
            raise ValueError(f"{path}: field 'action_names' must be null or a list of lists of strings, "
                             f"got {actions!r}")
        per_agent = []
        for i, a in enumerate(actions):
            if not isinstance(a, list):
                raise ValueError(f"{path}: field 'action_names[{i}]' must be a list of strings, got {a!r}")
            per_agent.append(_string_list(a, f"action_names[{i}]", path))
        out["action_names"] = tuple(per_agent)
    return out


def _nested(value: Any, field: str, path: Path) -> np.ndarray:
    """A float64 array from a rectangular nested list of JSON numbers; errors name the field and position."""
    if not isinstance(value, list):
        raise ValueError(
            f"{path}: field {field!r} must be a nested list of numbers, got {type(value).__name__}"
        )
    shape: list[int] = []
    node: Any = value
    while isinstance(node, list):
        shape.append(len(node))
        if not node:
            break
        node = node[0]

    def check(item: Any, depth: int, where: str) -> None:
        if depth < len(shape):
            if not isinstance(item, list) or len(item) != shape[depth]:
                got = f"a list of length {len(item)}" if isinstance(item, list) else repr(item)
                raise ValueError(
                    f"{path}: field {field!r} has a bad nested list shape: {field}{where} should be a list "
                    f"of length {shape[depth]} (like {field}{'[0]' * (depth)}), got {got}"
                )
            for k, sub in enumerate(item):
                check(sub, depth + 1, f"{where}[{k}]")
        elif isinstance(item, bool) or not isinstance(item, int | float):
            raise ValueError(f"{path}: field {field!r} must hold numbers, but {field}{where} = {_short(item)}")
        elif isinstance(item, int) and abs(item) > _FLOAT_MAX_INT:
            raise ValueError(f"{path}: field {field!r} holds a number too large for float64 at {field}{where} "
                             f"({_short(item)})")

    check_array_bytes(tuple(shape), f"{path}: field {field!r}")
    check(value, 0, "")
    return np.array(value, dtype=np.float64).reshape(shape)


#: The largest integer that converts to a finite float64.
_FLOAT_MAX_INT = int(np.finfo(np.float64).max)


def _short(item: Any, limit: int = 60) -> str:
    """repr of a JSON value, cut to ``limit`` characters (a 400-digit integer or a huge list stays readable)."""
    if isinstance(item, int) and not isinstance(item, bool) and abs(item) > 10**limit:
        return f"an integer of about 10^{len(str(abs(item))) - 1}"
    text = repr(item)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _reject_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """json object_pairs_hook: a key given twice is an error (the format allows each field once)."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKey(key)
        out[key] = value
    return out


class _DuplicateKey(ValueError):
    def __init__(self, key: str) -> None:
        super().__init__(key)
        self.key = key


def _json_depth_ok(text: str) -> bool:
    """Whether the nesting of ``[``/``{`` outside strings stays within :data:`MAX_JSON_DEPTH` (vectorised: the
    strings are blanked by one regular expression, then the depth is a cumulative sum over the brackets)."""
    stripped = _JSON_STRING.sub('""', text).encode("utf-8")
    codes = np.frombuffer(stripped, dtype=np.uint8)
    step = (codes == ord("[")).astype(np.int64) + (codes == ord("{")) - (codes == ord("]")) - (codes == ord("}"))
    return codes.size == 0 or int(np.cumsum(step).max()) <= MAX_JSON_DEPTH


_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')


def _loads(text: str, path: Path, what: str) -> Any:
    """json.loads with the format's rules: no duplicate keys, bounded depth; errors start with the path."""
    if not _json_depth_ok(text):
        raise ValueError(f"{path}: {what} is nested more than {MAX_JSON_DEPTH} levels deep (a game needs at most "
                         f"N + 3)")
    try:
        return json.loads(text, object_pairs_hook=_reject_duplicates)
    except _DuplicateKey as exc:
        raise ValueError(f"{path}: {what} gives the key {exc.key!r} twice (each field may appear once)") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: unreadable JSON in {what} ({exc})") from exc
    except RecursionError:
        raise ValueError(f"{path}: {what} is nested too deeply to read") from None


def _read_json(path: Path) -> dict[str, Any]:
    try:
        size = path.stat().st_size
        if size > MAX_JSON_BYTES:
            raise ValueError(f"{path}: the file has {_human_bytes(size)}, over the {_human_bytes(MAX_JSON_BYTES)} "
                             f"a .json game may have (are_ref.game_format.MAX_JSON_BYTES): save large games as .npz")
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the file ({exc})") from exc
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: the file is not UTF-8 text (byte {exc.start}: {exc.reason}); game files are "
                         f"UTF-8 JSON") from None
    data = _loads(text, path, "the file")
    if not isinstance(data, dict):
        raise ValueError(f"{path}: the top level must be a JSON object with the game's fields, "
                         f"got {type(data).__name__}")
    _check_header(data, path)
    fields = _names_fields(data, path)
    gamma = data["gamma"]
    if isinstance(gamma, bool) or not isinstance(gamma, int | float):
        raise ValueError(f"{path}: field 'gamma' must be a number, got {gamma!r}")
    fields["gamma"] = float(gamma)
    fields["rewards"] = _nested(data["rewards"], "rewards", path)
    fields["transitions"] = _nested(data["transitions"], "transitions", path)
    initial = data["initial"]
    if initial == "uniform":
        if fields["rewards"].ndim < 2 or fields["rewards"].shape[1] == 0:
            raise ValueError(f"{path}: field 'initial' is \"uniform\" but 'rewards' gives no state count")
        n_states = fields["rewards"].shape[1]
        fields["initial"] = np.full(n_states, 1.0 / n_states)
    elif isinstance(initial, str):
        raise ValueError(f"{path}: field 'initial' must be a list of numbers or \"uniform\", got {initial!r}")
    else:
        fields["initial"] = _nested(initial, "initial", path)
    return fields


def _read_npz(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:  # an absent or unreadable file is an OSError, reported below
            is_zip = zipfile.is_zipfile(fh)
        if not is_zip:
            raise ValueError(f"{path}: unreadable npz file: not a zip archive (an .npz game is a zip archive of "
                             f".npy arrays)")
        _check_npz_sizes(path)
        with np.load(path, allow_pickle=False) as npz:
            arrays = {key: npz[key] for key in npz.files}
    except (OSError, zipfile.BadZipFile, EOFError) as exc:
        raise ValueError(f"{path}: unreadable npz file ({exc})") from exc
    except ValueError as exc:
        if str(exc).startswith(str(path)):
            raise
        raise ValueError(f"{path}: unreadable npz file ({exc})") from exc
    if "meta" not in arrays:
        raise ValueError(f"{path}: missing field 'meta' (the JSON header of an .npz game)")
    meta_arr = arrays.pop("meta")
    if meta_arr.shape != () or meta_arr.dtype.kind != "U":
        raise ValueError(f"{path}: field 'meta' must be a 0-d string array holding JSON")
    meta = _loads(str(meta_arr), path, "field 'meta'")
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: field 'meta' must hold a JSON object")
    data: dict[str, Any] = dict(meta)
    for key in ("gamma", "initial", "rewards", "transitions"):
        if key in data:
            raise ValueError(f"{path}: field {key!r} must be an array of the npz file, not part of 'meta'")
        if key in arrays:
            data[key] = arrays.pop(key)
    if arrays:
        data.update(arrays)  # reported as unknown fields by _check_header
    _check_header(data, path)
    fields = _names_fields(data, path)
    for key in ("gamma", "initial", "rewards", "transitions"):
        arr = data[key]
        if arr.dtype.kind not in "iuf":
            raise ValueError(f"{path}: field {key!r} must be a numeric array, got dtype {arr.dtype}")
    gamma = data["gamma"]
    if gamma.shape != ():
        raise ValueError(f"{path}: field 'gamma' must be a 0-d array, got shape {gamma.shape}")
    fields["gamma"] = float(gamma)
    for key in ("initial", "rewards", "transitions"):
        fields[key] = data[key]
    return fields



def _check_npz_sizes(path: Path) -> None:
    """Read the header of every ``.npy`` member and check its declared size before any array is allocated."""
    with zipfile.ZipFile(path) as archive:
        for member in archive.infolist():
            if not member.filename.endswith(".npy"):
                continue
            field = member.filename[:-4]
            with archive.open(member) as f:
                try:
                    version = np.lib.format.read_magic(f)
                    if version == (1, 0):
                        shape, _, dtype = np.lib.format.read_array_header_1_0(f)
                    else:
                        shape, _, dtype = np.lib.format.read_array_header_2_0(f)
                except ValueError as exc:
                    raise ValueError(
                        f"{path}: member {member.filename!r} has an unreadable .npy header ({exc})"
                    ) from exc
            if dtype.hasobject:
                raise ValueError(f"{path}: field {field!r} holds Python objects (pickled data), which a game file may "
                                 f"not contain")
            check_array_bytes(tuple(shape), f"{path}: field {field!r}", max(dtype.itemsize, 1))
