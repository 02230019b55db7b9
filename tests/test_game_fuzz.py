"""Fuzzing the game file format: every hostile file gets a ``ValueError`` that starts with its path, or loads.

Never another exception (``OverflowError``, ``RecursionError``, ``UnicodeDecodeError``, ``MemoryError``,
numpy's pickle message), never an allocation of what a header merely declares, and never a silent acceptance of a
field given twice. The strategies build hostile inputs from a valid game file: byte-level mutations of its text,
arbitrary JSON values in its fields (huge integers, deep nesting), duplicate keys, other encodings, random bytes,
and ``.npz`` archives whose ``.npy`` headers declare arbitrary shapes and dtypes.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from are_ref import games
from are_ref.game import Game, load_game
from are_ref.game_format import MAX_ARRAY_BYTES, MAX_JSON_DEPTH

FUZZ = settings(derandomize=True, deadline=None, max_examples=150,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

VALID = games.make("two_state")


def _load_outcome(path: Path) -> Game | None:
    """Load ``path``; return the game, or None after checking the error is a ValueError naming the path."""
    try:
        return load_game(path)
    except ValueError as exc:
        assert str(exc).startswith(str(path)), f"the message does not start with the path: {exc}"
        return None


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(min_value=-(10**500), max_value=10**500)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=4), children, max_size=4),
    max_leaves=30,
)


@given(data=st.data())
@FUZZ
def test_byte_mutations_of_a_valid_file(tmp_path: Path, data: st.DataObject) -> None:
    """Property: any byte-level edit of a valid .json game file loads or is refused with a ValueError naming it."""
    path = tmp_path / "game.json"
    VALID.save(path)
    raw = bytearray(path.read_bytes())
    for _ in range(data.draw(st.integers(1, 6))):
        pos = data.draw(st.integers(0, len(raw)))
        op = data.draw(st.sampled_from(["insert", "delete", "replace"]))
        byte = data.draw(st.integers(0, 255))
        if op == "insert":
            raw.insert(pos, byte)
        elif pos < len(raw):
            if op == "delete":
                del raw[pos]
            else:
                raw[pos] = byte
    path.write_bytes(bytes(raw))
    _load_outcome(path)


@given(field=st.sampled_from(["gamma", "initial", "rewards", "transitions", "name", "agent_names",
                              "action_names", "state_names", "format", "version", "extra"]),
       value=json_values)
@FUZZ
def test_arbitrary_json_values_in_each_field(tmp_path: Path, field: str, value: object) -> None:
    """Property: any JSON value in any field (huge integers included) loads or gets a ValueError naming the path."""
    path = tmp_path / "game.json"
    VALID.save(path)
    doc = json.loads(path.read_text())
    doc[field] = value
    path.write_text(json.dumps(doc))
    _load_outcome(path)


@given(depth=st.integers(MAX_JSON_DEPTH + 1, 200_000), field=st.sampled_from(["rewards", "initial", "name"]))
@settings(derandomize=True, deadline=None, max_examples=20,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_deep_nesting_is_refused(tmp_path: Path, depth: int, field: str) -> None:
    """Property: nesting past MAX_JSON_DEPTH is refused by name, at every depth up to 200,000."""
    path = tmp_path / "game.json"
    VALID.save(path)
    doc = json.loads(path.read_text())
    doc[field] = "@@"
    path.write_text(json.dumps(doc).replace('"@@"', "[" * depth + "]" * depth))
    assert _load_outcome(path) is None


@given(field=st.sampled_from(["gamma", "name", "rewards", "format"]))
@FUZZ
def test_duplicate_keys_are_refused(tmp_path: Path, field: str) -> None:
    """Property: a field given twice is an error naming it, whichever value comes last."""
    path = tmp_path / "game.json"
    VALID.save(path)
    text = path.read_text()
    assert f'"{field}":' in text
    path.write_text(text.replace(f'"{field}":', f'"{field}": 0.5, "{field}":', 1))
    with pytest.raises(ValueError, match=f"key '{field}' twice"):
        load_game(path)


@given(encoding=st.sampled_from(["latin-1", "utf-16", "utf-32", "cp1252"]))
@FUZZ
def test_other_encodings_are_named(tmp_path: Path, encoding: str) -> None:
    """Property: a game file in another encoding than UTF-8 gets a message with the path (a non-ASCII name makes
    the encodings differ)."""
    path = tmp_path / "game.json"
    doc = json.loads(_json_of(VALID, tmp_path))
    doc["name"] = "jeu à deux états"
    path.write_bytes(json.dumps(doc, ensure_ascii=False).encode(encoding))
    with pytest.raises(ValueError, match="not UTF-8"):
        load_game(path)


def _json_of(game: Game, folder: Path) -> str:
    """The text of ``game`` saved as .json."""
    path = folder / "source.json"
    game.save(path)
    return path.read_text()


@given(blob=st.binary(max_size=2048), suffix=st.sampled_from([".json", ".npz"]))
@FUZZ
def test_random_bytes(tmp_path: Path, blob: bytes, suffix: str) -> None:
    """Property: random bytes under either suffix are refused with a ValueError naming the file."""
    path = tmp_path / f"game{suffix}"
    path.write_bytes(blob)
    _load_outcome(path)


@given(shape=st.lists(st.integers(0, 10**7), min_size=0, max_size=5).map(tuple),
       descr=st.sampled_from(["<f8", "<f4", "<i8", "|u1", "<c16", "|O", "<U10"]),
       member=st.sampled_from(["rewards", "transitions", "initial", "gamma", "meta"]))
@FUZZ
def test_npz_headers_declaring_any_shape(tmp_path: Path, shape: tuple[int, ...], descr: str, member: str) -> None:
    """Property: an .npz member whose header declares any shape and dtype is refused by name (over
    MAX_ARRAY_BYTES: before anything is allocated; object dtype: as pickled data) or read, never crashes."""
    path = tmp_path / "game.npz"
    VALID.save(path)
    with zipfile.ZipFile(path) as z:
        members = {name: z.read(name) for name in z.namelist()}
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": descr, "fortran_order": False, "shape": shape})
    members[f"{member}.npy"] = header.getvalue() + b"\0" * 64  # a header that declares, then too little data
    with zipfile.ZipFile(path, "w") as z:
        for name, payload in members.items():
            z.writestr(name, payload)
    declared = int(np.prod(shape, dtype=object)) * np.dtype(descr).itemsize
    outcome = _load_outcome(path)
    if declared > MAX_ARRAY_BYTES:
        assert outcome is None


def test_the_issues_cases(tmp_path: Path) -> None:
    """The cases of the hostile-input report, each with its message (issue 15)."""
    doc = json.loads(_json_of(VALID, tmp_path))
    doc["rewards"][0][0][0][0] = 10**400
    (tmp_path / "big_int.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="too large for float64"):
        load_game(tmp_path / "big_int.json")
    (tmp_path / "not_zip.npz").write_bytes(b"PK? not really")
    with pytest.raises(ValueError, match="not a zip archive"):
        load_game(tmp_path / "not_zip.npz")
    with pytest.raises(ValueError, match="29.1 TiB"):
        games.make("random", n_states=1_000_000)
