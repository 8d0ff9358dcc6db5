# The commands a newcomer needs; each sets up .venv itself (scripts/setup.sh, idempotent).
PY := .venv/bin/python

.PHONY: demo test lint bench setup notebook

setup:
	@scripts/setup.sh

demo: setup  ## train CCFPG briefly on PredatorPrey-6; learning curve and episode in runs/demo/
	$(PY) scripts/demo.py --out runs/demo --env PredatorPrey-6 --timesteps 10000

test: setup  ## lint, then the whole test suite (beside a throwaway PostgreSQL server, for the tuner)
	$(PY) -m ruff check ccfpg_envs sb3_ccfpg tuning tests benchmarks scripts notebooks
	$(PY) -m ruff format --check ccfpg_envs sb3_ccfpg tuning tests benchmarks scripts notebooks
	scripts/with_postgres.sh $(PY) -m pytest -n auto

bench: setup  ## the performance tables of the README
	$(PY) benchmarks/env_throughput.py
	$(PY) benchmarks/train_throughput.py
	$(PY) benchmarks/train_throughput.py --predator-prey

# The runs the notebook reads (`make notebook CCFPG_RUNS=path`, or CCFPG_RUNS=path in the environment): made
# absolute here, against the folder make runs in, since Jupyter starts the kernel in notebooks/.
# JUPYTER_ARGS go to JupyterLab: "--no-browser --port 8889", say.
CCFPG_RUNS ?= runs

notebook: setup  ## install the notebooks extra (JupyterLab), then open notebooks/evaluate.ipynb on $(CCFPG_RUNS)
	@$(PY) -c "import jupyterlab" 2>/dev/null || $(PY) -m pip install --disable-pip-version-check -q -e ".[notebooks]"
	CCFPG_RUNS="$(abspath $(CCFPG_RUNS))" $(PY) -m jupyterlab notebooks/evaluate.ipynb $(JUPYTER_ARGS)
