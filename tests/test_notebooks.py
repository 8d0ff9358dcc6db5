"""The notebooks run top to bottom on a small run the test makes itself."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

from sb3_ccfpg.cli import main

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


@pytest.mark.slow
def test_evaluate_notebook_runs_on_a_fresh_run(tmp_path, monkeypatch):
    runs = tmp_path / "runs"
    fast = ["--timesteps", "400", "--eval-every", "200", "--eval-episodes", "2", "--log-dir", str(runs)]
    for algo in ("ccfpg", "facmac"):
        main(["train", "--env", "PredatorPrey-3", "--algo", algo, *fast, "--set", "learning_starts=100"])
    monkeypatch.setenv("CCFPG_RUNS", str(runs))
    monkeypatch.setenv("CCFPG_REPORT", str(tmp_path / "report"))
    notebook = nbformat.read(NOTEBOOKS / "evaluate.ipynb", as_version=4)
    NotebookClient(
        notebook, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    ).execute()
    outputs = "".join(o.get("text", "") for cell in notebook.cells for o in cell.get("outputs", []))
    assert "2 runs:" in outputs and "greedy episode return" in outputs
    assert (tmp_path / "report" / "curves_PredatorPrey-3.png").exists()
