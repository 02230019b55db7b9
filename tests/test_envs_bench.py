"""benchmarks/bench_envs.py runs and reports what it says (no speed is asserted here: targets live in benchmarks/).

One environment per simulator family, a couple of short blocks: every stepper runs (the raw simulator, with its
state, the MaMuJoCo core, the wrapper), the figures are positive, the core column appears on MaMuJoCo only, and
the table has one row per environment with the overheads derived from the same figures.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from benchmarks import bench_envs

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::UserWarning")


@pytest.fixture(scope="module", autouse=True)
def _tmp_cwd(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Run from a temporary directory, where MuJoCo's MUJOCO_LOG.TXT lands."""
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp_path_factory.mktemp("bench_envs"))
        yield


def test_bench_envs_measures_every_stepper_and_tabulates_them() -> None:
    envs = ["simple_push", "multiwalker", "swimmer_2x1"]
    table, results = bench_envs.run(envs, quick=True, rounds=1, block=60)
    assert [m.env for m in results] == envs
    for m in results:
        assert min(m.raw_steps_per_s, m.raw_state_steps_per_s, m.wrapper_steps_per_s) > 0
        assert (m.core_steps_per_s is not None) == (m.env == "swimmer_2x1")
        assert m.overhead == pytest.approx(m.raw_steps_per_s / m.wrapper_steps_per_s - 1)
        row = next(line for line in table.splitlines() if line.startswith(f"| {m.env} |"))
        assert f"{100 * m.overhead:+.1f} %" in row
    mamujoco = results[-1]
    assert mamujoco.core_steps_per_s is not None
    assert mamujoco.overhead_vs_core == pytest.approx(mamujoco.core_steps_per_s / mamujoco.wrapper_steps_per_s - 1)
    assert results[0].overhead_vs_core is None
