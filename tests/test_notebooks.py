"""The notebooks run top to bottom on small runs the tests make themselves, show their figures inline, and
read a relative ``CCFPG_RUNS`` as the shell that launched them meant it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import nbformat
import pytest
import yaml
from nbclient import NotebookClient

from sb3_ccfpg.cli import main

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
EVALUATE = NOTEBOOKS / "evaluate.ipynb"


def test_drawing_the_curves_leaves_the_backend_to_the_caller(tmp_path):
    # A notebook's inline backend must survive the curves cell, or no later figure shows.
    code = textwrap.dedent("""
        import sys

        import matplotlib
        import pandas as pd

        from sb3_ccfpg.experiment import analysis

        curves = pd.DataFrame({"env": "E", "algo": "a", "timesteps": [1, 2], "mean": [0.0, 1.0], "min": [0.0, 0.5],
                               "max": [0.0, 1.5], "seeds": 2})
        analysis.plot_learning_curves(curves, sys.argv[1])
        print(matplotlib.get_backend())
    """)
    env = {**os.environ, "MPLBACKEND": "svg"}
    done = subprocess.run([sys.executable, "-c", code, str(tmp_path)], env=env, capture_output=True, text=True,
                          timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.split()[-1].lower() == "svg"
    assert (tmp_path / "curves_E.png").read_bytes().startswith(b"\x89PNG")


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    """CCFPG with two message dimensions and FACMAC, briefly: every figure of the notebook has something to draw."""
    runs = tmp_path_factory.mktemp("notebook") / "runs"
    fast = ["--timesteps", "400", "--eval-every", "200", "--eval-episodes", "2", "--log-dir", str(runs)]
    for algo, seed, extra in (("ccfpg", 0, []), ("ccfpg", 1, ["--set", "message_dim=1"]), ("facmac", 0, [])):
        main(["train", "--env", "PredatorPrey-3", "--algo", algo, "--seed", str(seed), *fast,
              "--set", "learning_starts=100", *extra])  # fmt: skip
    # and a HalfCheetah run, for the cheetah's frames (one evaluation episode: 1000 steps)
    main(["train", "--env", "MultiAgentHalfCheetah-2x3", "--timesteps", "200", "--eval-every", "200",
          "--eval-episodes", "1", "--log-dir", str(runs), "--set", "learning_starts=100",
          "--set", "warmup_steps=100", "--set", "batch_size=16"])  # fmt: skip
    # runs still training beside these: one evaluated but without its model.zip yet, sorted before
    # the finished CCFPG run, and one before its first evaluation
    unfinished = runs / "PredatorPrey-3__ccfpg__in_progress"
    shutil.copytree(runs / "PredatorPrey-3__ccfpg__seed0", unfinished, ignore=shutil.ignore_patterns("model.zip"))
    config = yaml.safe_load((unfinished / "config.yaml").read_text())
    (unfinished / "config.yaml").write_text(yaml.safe_dump({**config, "seed": 7}))
    (runs / "PredatorPrey-3__facmac__starting").mkdir()
    (runs / "PredatorPrey-3__facmac__starting" / "config.yaml").write_text(yaml.safe_dump({**config, "seed": 5}))
    return runs


def text_outputs(notebook: nbformat.NotebookNode) -> str:
    return "".join(o.get("text", "") for cell in notebook.cells for o in cell.get("outputs", []))


def figure_cells(notebook: nbformat.NotebookNode) -> list[nbformat.NotebookNode]:
    return [cell for cell in notebook.cells if "figure" in cell.get("metadata", {}).get("tags", [])]


@pytest.mark.slow
def test_evaluate_notebook_runs_on_fresh_runs_and_shows_every_figure(runs, tmp_path, monkeypatch):
    monkeypatch.setenv("CCFPG_RUNS", str(runs))
    monkeypatch.setenv("CCFPG_REPORT", str(tmp_path / "report"))
    notebook = nbformat.read(EVALUATE, as_version=4)
    NotebookClient(
        notebook, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOKS)}}
    ).execute()
    outputs = text_outputs(notebook)
    assert f"5 runs in {runs.resolve()}:" in outputs and "greedy episode return" in outputs
    assert "skipped " + str(runs / "PredatorPrey-3__facmac__starting") + " has no evaluations yet" in outputs
    assert (tmp_path / "report" / "curves_PredatorPrey-3.png").exists()
    # curves, message dimensions, attention, frames, the cheetah's frames: a figure drawn to a
    # non-inline backend leaves only text
    cells = figure_cells(notebook)
    assert len(cells) == 5
    for cell in cells:
        kinds = [kind for o in cell.outputs for kind in o.get("data", {})]
        assert "image/png" in kinds, f"no figure shown by:\n{cell.source}\n(outputs: {cell.outputs})"


@pytest.mark.slow
def test_a_relative_ccfpg_runs_means_what_it_means_in_the_launching_shell(runs, tmp_path):
    # Jupyter runs the kernel in the notebook's folder; the shell that launches it is elsewhere.
    shell = runs.parent
    assert shell != NOTEBOOKS and not (NOTEBOOKS / "runs").exists()
    execute = Path(sys.executable).with_name("jupyter-execute")
    command = 'cd "$1" && CCFPG_RUNS=runs CCFPG_REPORT=report "$2" "$3" --output "$4"'
    output = tmp_path / "executed.ipynb"
    done = subprocess.run(["bash", "-c", command, "bash", shell, execute, EVALUATE, output],
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert (shell / "report" / "curves_PredatorPrey-3.png").exists()
    assert f"5 runs in {runs.resolve()}:" in text_outputs(nbformat.read(output, as_version=4))
