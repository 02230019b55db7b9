"""Every registered environment trains two episodes with every algorithm, through the ``are-ref`` command line.

A renamed or removed upstream module (mpe2's ``simple_spread_v3`` became ``simple_spread_v4`` in mpe2 1.2) must fail
here, not in a user's run. The environments are the ones ``are-ref train --help`` offers (``deep.envs.ENV_NAMES``,
plus a tabular game); the algorithms are every ``--algo`` choice. The budget is tiny (two episodes of ten steps,
updates from step 8) so that the update path of each learner runs too, not only the rollout.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("torch")

import torch  # noqa: E402

from are_ref.cli import main  # noqa: E402
from deep.algorithms import ALGORITHMS  # noqa: E402
from deep.envs import ENV_NAMES  # noqa: E402

ENVIRONMENTS = (*ENV_NAMES, "tabular:two_state")


def test_help_lists_every_registered_environment(capsys: pytest.CaptureFixture[str]) -> None:
    """The environments tested below are exactly the ones ``are-ref train --help`` names."""
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--help"])
    assert exit_info.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for name in ENV_NAMES:
        assert name in text, f"{name} is registered but not offered by `are-ref train --help`"


@pytest.mark.parametrize("algo", sorted(ALGORITHMS))
@pytest.mark.parametrize("env", ENVIRONMENTS)
def test_two_episodes_from_the_cli(env: str, algo: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    torch.set_num_threads(1)
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT into the working folder on a warning
    out = tmp_path / "run"
    argv = ["train", "--env", env, "--algo", algo, "--noise", "mid", "--seed", "5", "--episodes", "2",
            "--preset", "tiny", "--episode-length", "10", "--eval-every", "2", "--eval-episodes", "1",
            "--config", "learning_starts=8", "--config", "batch_size=8", "--out", str(out), "--no-progress",
            "--no-tensorboard", "--threads", "1"]
    assert main(argv) == 0
    result = json.loads((out / "result.json").read_text())
    assert result["episodes"] == 2
    rows = (out / "metrics.csv").read_text().splitlines()
    assert len(rows) >= 3, f"metrics.csv of {env}/{algo} has no episode rows"
