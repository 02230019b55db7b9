"""The demo's tables are computed, not written down: check them against the solvers' defining properties."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from are_ref.demo import inner_table, markdown_table, stage_table, write_atomic


def test_inner_table_is_monotone_and_certified() -> None:
    """The worst-case value falls as ρ grows, never exceeds the nominal value, and every gap is ~0."""
    header, rows = inner_table()
    assert header[3] == "worst-case value"
    for family in ("kl", "entropy"):
        fam = [r for r in rows if r[0] == family]
        values = [r[3] for r in fam]
        assert all(b <= a + 1e-12 for a, b in zip(values, values[1:], strict=False))
        assert all(r[3] <= r[2] + 1e-12 for r in fam)
        assert all(abs(r[6]) < 1e-9 for r in fam)


def test_stage_table_mixing_beats_pure() -> None:
    """Property of the robust stage game: the mixed value is at least the best pure action's guarantee."""
    _, rows = stage_table()
    for r in rows:
        assert r[3] >= r[4] - 1e-9
        assert -1e-12 <= r[5] < 1e-8
    # for ρ > 0 mixing is strictly better than every pure action in this game
    assert any(r[3] > r[4] + 1e-3 for r in rows if r[1] > 0)


def test_write_atomic_replaces_whole_file(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "r.md"
    write_atomic(target, "one")
    write_atomic(target, "two")
    assert target.read_text() == "two"
    assert [p.name for p in target.parent.iterdir()] == ["r.md"]


def test_markdown_table_shape() -> None:
    text = markdown_table(["a", "b"], [[1, 0.5], ["x", np.float64(2.0)]])
    lines = text.splitlines()
    assert len(lines) == 4 and lines[1] == "|---|---|"
