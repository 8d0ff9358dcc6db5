"""``benchmarks/weights_moved.py``: its baseline is the very weights a run started from."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT / "benchmarks"))

import weights_moved  # noqa: E402

from sb3_ccfpg.cli import main as ccfpg  # noqa: E402

FAST = ["--env", "PredatorPrey-3", "--timesteps", "200", "--eval-every", "200", "--eval-episodes", "1"]
FAST += ["--checkpoint-every", "200", "--set", "batch_size=4", "--set", "learning_starts=100"]


def run(tmp_path: Path, *settings: str) -> Path:
    ccfpg(["train", *FAST, "--log-dir", str(tmp_path), *[x for s in settings for x in ("--set", s)]])
    return tmp_path / "PredatorPrey-3__ccfpg__seed0"


def test_a_run_that_cannot_learn_moved_nothing_and_one_that_can_moved(tmp_path):
    frozen = weights_moved.moved(run(tmp_path / "frozen", "actor_lr=0", "critic_lr=0", "comm_lr=0"))
    assert frozen["step"] == 200
    for name in ("trajectory", "actor", "encoder", "aggregator", "critic", "mixer"):
        assert frozen[name] == pytest.approx(0.0, abs=1e-7), name  # rebuilt from the seed: the same start
    learning = weights_moved.moved(run(tmp_path / "learning"))
    assert learning["actor"] > 1e-3 and learning["critic"] > 1e-3
