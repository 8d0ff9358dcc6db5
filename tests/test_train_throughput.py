"""The README's MuJoCo throughput command runs to its table: every asked algorithm and SB3's TD3."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "train_throughput.py"


def test_mujoco_table_has_a_row_per_algorithm_and_td3s_and_its_own_command():
    # TD3 is no registered algorithm: the warm-up once asked the registry whether it was off-policy
    # and crashed after timing every other row. FCMNet (on-policy) has no bare twin.
    args = ["--steps", "2", "--threads", "1", "--rounds", "1", "--envs", "MultiAgentHalfCheetah-2x3"]
    args += ["--algos", "facmac", "fcmnet"]
    done = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    rows = {tuple(cell.strip() for cell in line.split("|")[1:3]) for line in done.stdout.splitlines()}
    assert ("MultiAgentHalfCheetah-2x3", "FACMAC") in rows
    assert ("MultiAgentHalfCheetah-2x3", "FCMNet") in rows
    assert ("HalfCheetah-v5", "SB3 TD3 (400, 400)") in rows
    fcmnet_row = next(line for line in done.stdout.splitlines() if "| FCMNet |" in line)
    assert fcmnet_row.split("|")[4].strip() == "—"  # no bare update for an on-policy algorithm
    assert f"`python benchmarks/train_throughput.py {' '.join(args)}`" in done.stdout
