"""benchmarks/bench_deep.py's matmul accounting: the ceiling on a learner's ratio to MADDPG (issue 14)."""

from __future__ import annotations

import math

import pytest

from benchmarks.bench_deep import Measurement, matmul_peak, ratio_ceiling


def _measurement(algo: str, *, act_ms: float, update_ms: float, gflop: float, every: int = 50) -> Measurement:
    """A learner whose time per step is exactly its acting time plus its round's share (no other cost)."""
    per_step_s = (act_ms + update_ms / every) / 1000.0
    return Measurement("env", algo, True, 1.0 / per_step_s, 1.0 / per_step_s, update_ms, act_ms, gflop)


def test_ceiling_of_maddpg_against_itself_at_its_own_rate_is_one() -> None:
    """A learner identical to MADDPG, given MADDPG's own matmul rate as the peak, can reach exactly 1× MADDPG, and
    needs exactly that rate for a target of 1."""
    m = _measurement("maddpg", act_ms=0.8, update_ms=30.0, gflop=1.8)
    c = ratio_ceiling(m, m, peak_gflops=m.gflops, update_every=50, target=1.0)
    assert c.ceiling == pytest.approx(1.0, rel=1e-12)
    assert c.needed_gflops == pytest.approx(m.gflops, rel=1e-12)
    assert c.needed_gflops_maddpg_acting == pytest.approx(m.gflops, rel=1e-12)


def test_ceiling_by_hand() -> None:
    """The ceiling and the needed rates from the formula in ratio_ceiling's docstring, computed by hand: MADDPG
    2 ms a step (0.8 acting), the other 6 GFLOP a round, 50 steps a round, 1.6 ms acting, peak 150 GFLOP/s."""
    m = _measurement("maddpg", act_ms=0.8, update_ms=60.0, gflop=1.8)  # 0.8 + 1.2 = 2.0 ms a step
    o = _measurement("are_ac", act_ms=1.6, update_ms=110.0, gflop=6.0)
    c = ratio_ceiling(m, o, peak_gflops=150.0, update_every=50, target=0.65)
    assert c.ceiling == pytest.approx(2.0 / (0.8 + 6.0 / (150.0 * 50) * 1000.0))  # 2 / (0.8 + 0.8) = 1.25
    assert c.needed_gflops == pytest.approx(6.0 / (50 * (2.0e-3 / 0.65 - 1.6e-3)))
    assert c.needed_gflops_maddpg_acting == pytest.approx(6.0 / (50 * (2.0e-3 / 0.65 - 0.8e-3)))
    slow = _measurement("are_ac", act_ms=3.5, update_ms=110.0, gflop=6.0)  # acting alone over 2 / 0.65 ms
    assert math.isinf(ratio_ceiling(m, slow, peak_gflops=150.0, update_every=50).needed_gflops)


def test_ceiling_rejects_bad_arguments() -> None:
    m = _measurement("maddpg", act_ms=0.8, update_ms=30.0, gflop=1.8)
    for kwargs in ({"peak_gflops": 0.0, "update_every": 50}, {"peak_gflops": 100.0, "update_every": 0},
                   {"peak_gflops": 100.0, "update_every": 50, "target": -1.0}):
        with pytest.raises(ValueError, match="peak_gflops"):
            ratio_ceiling(m, m, **kwargs)  # type: ignore[arg-type]


def test_matmul_peak_is_a_positive_rate() -> None:
    """The peak is a measured rate: finite and positive."""
    small = matmul_peak(batch=16, widths=(64, 32), members=2, repeats=5)
    assert math.isfinite(small) and small > 0
