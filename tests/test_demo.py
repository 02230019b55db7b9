"""The demo's tables are computed, not written down: check them against the solvers' defining properties."""

from __future__ import annotations

import sys
import types
from importlib.metadata import EntryPoint
from pathlib import Path

import pytest

import are_ref.demo as demo
from are_ref.demo import SECTION_GROUP, demo_sections, inner_table, run_demo, stage_table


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


def _fake_sections(monkeypatch: pytest.MonkeyPatch, eps: list[EntryPoint]) -> None:
    module = types.ModuleType("fake_demo_sections")
    module.section = lambda quick=False: f"## 3. A registered section (quick={quick})"  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "fake_demo_sections", module)

    def fake_entry_points(*, group: str) -> list[EntryPoint]:
        return [ep for ep in eps if ep.group == group]

    monkeypatch.setattr(demo, "entry_points", fake_entry_points)


def test_the_demo_runs_the_registered_sections_only(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The demo's third part comes from the entry-point group, not from an import of tabular: a registered section
    is run with ``quick``, one whose package is absent is left out, another group is not read."""
    _fake_sections(monkeypatch, [
        EntryPoint("fake", "fake_demo_sections:section", SECTION_GROUP),
        EntryPoint("absent", "no_such_package_of_are_ref:section", SECTION_GROUP),
        EntryPoint("other", "fake_demo_sections:section", "some.other.group"),
    ])
    assert [name for name, _ in demo_sections()] == ["fake"]
    text = run_demo(tmp_path, quick=True).read_text(encoding="utf-8")
    assert "## 3. A registered section (quick=True)" in text
    assert text.index("robust stage game") < text.index("## 3.")


def test_the_demo_without_registered_sections(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _fake_sections(monkeypatch, [])
    text = run_demo(tmp_path, quick=True).read_text(encoding="utf-8")
    assert "Nature's worst case" in text and "## 3." not in text
