"""Test-suite wide setup.

Every test runs from a temporary directory, so that nothing a test writes to a relative path (a
run folder, a GIF) lands in the repository. (mujoco's own ``MUJOCO_LOG.TXT`` goes to ccfpg_envs'
cache folder, not the working directory: ``tests/test_mamujoco.py`` checks that.)

Under pytest-xdist (``make test`` runs ``pytest -n auto``) each worker gets an equal share of the
cores for PyTorch's and the kernels' threads, so that the workers do not oversubscribe the machine;
the commands that tests start as subprocesses inherit that share.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]

if "PYTEST_XDIST_WORKER_COUNT" in os.environ and "OMP_NUM_THREADS" not in os.environ:
    # before anything imports torch, which reads it once
    _share = (os.cpu_count() or 1) // int(os.environ["PYTEST_XDIST_WORKER_COUNT"])
    os.environ["OMP_NUM_THREADS"] = str(max(1, _share))


@pytest.fixture(autouse=True, scope="session")
def _run_outside_the_repo(tmp_path_factory: pytest.TempPathFactory):
    previous = Path.cwd()
    os.chdir(tmp_path_factory.mktemp("cwd"))
    yield
    os.chdir(previous)
