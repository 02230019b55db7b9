"""Tests of the audit's plumbing: verdict records, the JSON output, counterexample files, the CLI parser, the
crash-safe run (``proofs_check.verdict``, ``proofs_check.report``, ``proofs_check.cli``)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

import proofs_check
from are_ref import games
from are_ref.game import Game, load_game
from are_ref.spec import UncertaintySpec
from proofs_check import CLAIMS, VERDICTS, Verdict, run_audit
from proofs_check.cli import add_check_parser, parse_claims, run_check
from proofs_check.common import save_counterexample
from proofs_check.verdict import read_records, write_records

EXPECTED_CLAIMS = (
    "thm3.2",
    "lemma3.3",
    "thm3.4",
    "thm3.6",
    "eq7",
    "eq8-9",
    "eq17",
    "eq18",
    "eq19",
    "eq23",
    "eq27",
)
JSON_KEYS = {"claim", "reading", "verdict", "evidence", "counterexample"}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="are-ref")
    sub = parser.add_subparsers(dest="command")
    add_check_parser(sub)
    return parser


def test_registry_has_every_claim_in_order() -> None:
    assert tuple(CLAIMS) == EXPECTED_CLAIMS
    for claim, fn in CLAIMS.items():
        assert callable(fn), claim
    assert VERDICTS == ("holds", "equality", "fails", "inconclusive")


def test_verdict_validates_and_round_trips(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="verdict must be one of"):
        Verdict("eq7", "x", "maybe", 0.0, "")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="NaN"):
        Verdict("eq7", "x", "holds", float("nan"), "")
    vs = [Verdict("eq7", "r", "fails", 1.5, "d", "a/b.json"), Verdict("eq23", "s", "holds", math.inf, "e")]
    write_records(tmp_path / "r.json", vs)
    data = json.loads((tmp_path / "r.json").read_text())
    assert data[1]["evidence"] == "inf"  # JSON has no infinity
    assert read_records(tmp_path / "r.json") == vs


def test_counterexample_file_reloads_as_a_game(tmp_path: Path) -> None:
    g = games.make("random", n_states=2, n_actions=2, seed=3)
    pol = [np.full((2, 2), 0.5), np.array([[0.2, 0.8], [0.6, 0.4]])]
    spec = UncertaintySpec(family="entropy", rho_int=0.1, rho_env=None)
    path = save_counterexample(tmp_path, "thm3.2/seq kl", g, {"V1": np.zeros(2)}, policy=pol, spec=spec)
    assert path is not None and Path(path).name == "thm3.2-seq-kl.json"
    assert load_game(path) == g
    wit = json.loads(Path(path).with_suffix(".witness.json").read_text())
    assert wit["game"] == "thm3.2-seq-kl.json"
    assert wit["spec"]["family"] == "entropy" and wit["spec"]["rho_env"] is None
    assert np.allclose(wit["policy"][1], pol[1])
    assert save_counterexample(None, "x", g, {}) is None


def test_parse_claims() -> None:
    assert parse_claims(None) is None
    assert parse_claims("all") is None
    assert parse_claims("eq7, thm3.2,eq7") == ["eq7", "thm3.2"]
    with pytest.raises(ValueError, match="unknown claim"):
        parse_claims("eq7,thm9.9")
    with pytest.raises(ValueError, match="empty"):
        parse_claims(" , ")


def test_cli_quick_on_two_claims_writes_report_json_and_counterexamples(tmp_path: Path, capsys) -> None:
    out = tmp_path / "audit"
    js = tmp_path / "report.json"
    args = _parser().parse_args(
        [
            "check",
            "--quick",
            "--claims",
            "eq7,eq8-9",
            "--json",
            str(js),
            "--out",
            str(out),
            "--seed",
            "1",
            "--no-progress",
        ]
    )
    assert args.func is run_check
    assert run_check(args) == 0
    printed = capsys.readouterr().out
    assert "claim" in printed and "random-kernel" in printed and "fails" in printed
    records = json.loads(js.read_text())
    assert isinstance(records, list) and records
    for r in records:
        assert set(r) == JSON_KEYS
        assert r["claim"] in ("eq7", "eq8-9")
        assert r["verdict"] in VERDICTS
        assert isinstance(r["evidence"], float)
        assert r["counterexample"] is None or isinstance(r["counterexample"], str)
    readings = {(r["claim"], r["reading"]): r for r in records}
    ce = readings[("eq7", "random-kernel")]
    assert ce["verdict"] == "fails"
    assert isinstance(load_game(ce["counterexample"]), Game)
    assert readings[("eq7", "action-identifying-kernel")]["verdict"] == "holds"
    assert readings[("eq8-9", "kl/interaction")]["verdict"] == "holds"
    assert readings[("eq8-9", "entropy/interaction")]["verdict"] == "fails"
    assert isinstance(load_game(readings[("eq8-9", "entropy/interaction")]["counterexample"]), Game)
    md = (out / "audit.md").read_text()
    assert "| eq7 | random-kernel | **fails** |" in md
    assert (out / "records" / "eq7.json").exists() and (out / "report.json").exists()


def test_cli_bad_input_exits_2(tmp_path: Path, capsys) -> None:
    args = _parser().parse_args(["check", "--claims", "nope", "--out", str(tmp_path)])
    assert run_check(args) == 2
    assert "unknown claim" in capsys.readouterr().err


def test_run_audit_is_seeded_and_reproducible(tmp_path: Path) -> None:
    a = run_audit(["eq27", "eq7"], quick=True, seed=4, out_dir=tmp_path / "a", progress=False)
    b = run_audit(["eq27", "eq7"], quick=True, seed=4, out_dir=tmp_path / "b", progress=False)
    assert [v.evidence for v in a.verdicts] == [v.evidence for v in b.verdicts]
    assert a.claims == ("eq27", "eq7")
    assert Path(a.markdown_path).exists()


def test_a_crashing_check_is_recorded_and_loses_nothing(tmp_path: Path, monkeypatch) -> None:
    def boom(**_: object) -> list[Verdict]:
        raise RuntimeError("solver exploded")

    monkeypatch.setitem(proofs_check.CLAIMS, "eq23", boom)
    rep = run_audit(["eq7", "eq23"], quick=True, seed=0, out_dir=tmp_path, progress=False)
    assert "eq23" in rep.errors and "solver exploded" in rep.errors["eq23"]
    bad = rep.by_claim("eq23")
    assert len(bad) == 1 and bad[0].verdict == "inconclusive"
    # the claim before the crash was written as soon as it finished
    assert read_records(tmp_path / "records" / "eq7.json") == rep.by_claim("eq7")
    assert (tmp_path / "records" / "eq23.error.txt").read_text().count("solver exploded") >= 1
    with pytest.raises(ValueError, match="unknown claim"):
        run_audit(["nope"], out_dir=tmp_path, progress=False)
