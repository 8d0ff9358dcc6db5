"""Test-suite wide setup.

Every test runs from a temporary directory, so that nothing a test writes to a relative path (a
run folder, a GIF) lands in the repository. (mujoco's own ``MUJOCO_LOG.TXT`` goes to ccfpg_envs'
cache folder, not the working directory: ``tests/test_mamujoco.py`` checks that.)
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True, scope="session")
def _run_outside_the_repo(tmp_path_factory: pytest.TempPathFactory):
    previous = Path.cwd()
    os.chdir(tmp_path_factory.mktemp("cwd"))
    yield
    os.chdir(previous)
