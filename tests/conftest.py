"""Test-suite wide setup.

mujoco writes ``MUJOCO_LOG.TXT`` into the working directory whenever its model compiler warns
(HalfCheetah's XML always does): every test runs from a temporary directory so that the file
never lands in the repository.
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
