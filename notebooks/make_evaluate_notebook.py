"""Writes ``evaluate.ipynb`` (kept as code so that its diff stays readable): python make_evaluate_notebook.py"""

from pathlib import Path

import nbformat as nbf

#: the cells that draw: tests/test_notebooks.py checks that each shows its figure inline
FIGURE = {"tags": ["figure"]}

cells = [
    nbf.v4.new_markdown_cell(
        "# Evaluating CCFPG runs\n\n"
        "Point `RUNS` at a folder of runs made by `ccfpg train` (or set the `CCFPG_RUNS` environment "
        "variable; a relative path there counts from the folder Jupyter was started in, as in the shell). "
        "Everything below uses the functions of `sb3_ccfpg.experiment.analysis`, the same ones as `ccfpg compare`."
    ),
    nbf.v4.new_code_cell(
        "import os\n"
        "from pathlib import Path\n\n"
        "import matplotlib.pyplot as plt\n"
        "from IPython.display import Image, display\n\n"
        "from sb3_ccfpg import CCFPG, FACMAC\nfrom sb3_ccfpg.experiment import analysis\n\n"
        "# Jupyter runs this kernel in the notebook's folder, but a relative path in the environment was\n"
        "# meant from the folder Jupyter was started in, which the shell left in $PWD.\n"
        'LAUNCHED_IN = Path(os.environ.get("PWD", "."))\n\n\n'
        "def from_env(name: str, default: str) -> Path:\n"
        "    value = os.environ.get(name)\n"
        "    return LAUNCHED_IN / value if value else Path(default)  # the default: from this notebook's folder\n\n\n"
        'RUNS = from_env("CCFPG_RUNS", "../runs")\n'
        'OUT = from_env("CCFPG_REPORT", "../report")\n'
        "skipped = []  # runs still before their first evaluation\n"
        "runs = analysis.find_runs([RUNS], skipped)\n"
        "for note in skipped:\n"
        "    print('skipped', note.split(';')[0])\n"
        'print(f"{len(runs)} runs in {RUNS.resolve()}:", sorted({(r.env, r.algo) for r in runs}))'
    ),
    nbf.v4.new_markdown_cell("## Learning curves (mean over seeds, min-max band; the paper's Figure 2)"),
    nbf.v4.new_code_cell(
        "OUT.mkdir(parents=True, exist_ok=True)\n"
        "curves = analysis.learning_curves(runs)\n"
        "for path in analysis.plot_learning_curves(curves, OUT):\n"
        "    display(Image(filename=str(path)))",
        metadata=FIGURE,
    ),
    nbf.v4.new_markdown_cell("## Final returns (Tables 2/3) and bootstrap means with 95% bounds (Table 4)"),
    nbf.v4.new_code_cell("analysis.final_returns(runs)"),
    nbf.v4.new_code_cell("analysis.bootstrap(runs)"),
    nbf.v4.new_markdown_cell("## Message dimension (section 5.3, Figures 7/8), when runs with several D exist"),
    nbf.v4.new_code_cell(
        "dims = analysis.message_dim_table(runs)\n"
        "if dims['message_dim'].nunique() > 1:\n"
        "    analysis.plot_message_dims(dims)\n"
        "    plt.show()\n"
        "dims",
        metadata=FIGURE,
    ),
    nbf.v4.new_markdown_cell(
        "## Who listens to whom: attention weights of a trained predator-prey model over one episode"
    ),
    nbf.v4.new_code_cell(
        "attentive = [r for r in runs if r.env.startswith('PredatorPrey') and r.algo == 'ccfpg'\n"
        "             and (r.path / 'model.zip').exists()]  # finished runs only\n"
        "if attentive:\n"
        "    run = attentive[0]\n"
        "    model = CCFPG.load(run.path / 'model.zip')\n"
        "    frames, alpha, episode_return = analysis.episode_with_attention(model, run.env, seed=0)\n"
        "    print(f'{run.path.name}: greedy episode return {episode_return}')\n"
        "    analysis.plot_attention(alpha, [0, len(alpha) // 2, len(alpha) - 1]); plt.show()\n"
        "else:\n"
        "    print('no CCFPG predator-prey run with attention here')",
        metadata=FIGURE,
    ),
    nbf.v4.new_markdown_cell("## Frames of that episode"),
    nbf.v4.new_code_cell(
        "if attentive:\n"
        "    plt.figure(figsize=(15, 3))\n"
        "    plt.imshow(analysis.frame_strip(frames))\n"
        "    plt.axis('off')\n"
        "    plt.show()",
        metadata=FIGURE,
    ),
    nbf.v4.new_markdown_cell(
        "## The cheetah running: one greedy episode of the best run of each method on Multi-Agent HalfCheetah\n\n"
        "MuJoCo renders without a display through EGL (or OSMesa), which `ccfpg_envs` chooses when "
        "neither a display nor `MUJOCO_GL` is set."
    ),
    nbf.v4.new_code_cell(
        "best = analysis.best_runs([r for r in runs if r.env.startswith('MultiAgentHalfCheetah')])\n"
        "for (env, label), run in sorted(best.items()):\n"
        "    frames, episode_return = analysis.episode_frames(analysis.load_model(run), env, seed=0)\n"
        "    plt.figure(figsize=(15, 3))\n"
        "    plt.imshow(analysis.frame_strip(frames, count=len(frames)))\n"
        "    plt.title(f'{env} {label} ({run.path.name}): greedy episode return {episode_return:.0f}')\n"
        "    plt.axis('off')\n"
        "    plt.show()\n"
        "if not best:\n"
        "    print('no HalfCheetah run with a model here')",
        metadata=FIGURE,
    ),
]
for number, cell in enumerate(cells):  # fixed ids: regenerating changes only what the script changed
    cell.id = f"cell-{number:02d}"
notebook = nbf.v4.new_notebook(cells=cells, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3"}})
nbf.write(notebook, Path(__file__).with_name("evaluate.ipynb"))
