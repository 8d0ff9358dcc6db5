# The commands a newcomer needs; each sets up .venv itself (scripts/setup.sh, idempotent).
PY := .venv/bin/python

.PHONY: demo test lint bench setup notebook

setup:
	@scripts/setup.sh

demo: setup  ## train CCFPG briefly on PredatorPrey-6; learning curve and episode in runs/demo/
	$(PY) scripts/demo.py --out runs/demo --env PredatorPrey-6 --timesteps 10000

LINTED := ccfpg_envs sb3_ccfpg tuning tests benchmarks scripts notebooks

lint: setup  ## ruff's lint and format checks, as the test target runs them first
	$(PY) -m ruff check $(LINTED)
	$(PY) -m ruff format --check $(LINTED)

test: lint  ## lint, then the whole test suite (beside a throwaway PostgreSQL server, for the tuner)
	scripts/with_postgres.sh $(PY) -m pytest -n auto

# The README's commands, each above its table; the environments' reference column needs FACMAC's
# particle env and its venv (the README's Throughput section), without which it stays empty.
bench: setup  ## the performance tables of the README, with the README's commands
	$(PY) benchmarks/env_throughput.py
	$(PY) benchmarks/train_throughput.py --steps 100 --threads 1 --rounds 2
	$(PY) benchmarks/train_throughput.py --steps 100 --threads 2 --rounds 2 --algos ccfpg ccfpg-concat facmac
	$(PY) benchmarks/train_throughput.py --predator-prey --episodes 40 --threads 2 --rounds 3 --n-envs 1 8 --algos ccfpg facmac
	$(PY) benchmarks/train_throughput.py --predator-prey --episodes 40 --threads 1 --rounds 3 --n-envs 1 8 --algos ccfpg facmac
	$(PY) benchmarks/train_throughput.py --predator-prey --episodes 40 --threads 1 --rounds 2 --n-envs 1 \
		--algos facmac g2anet fcmnet

# The runs the notebook reads (`make notebook CCFPG_RUNS=path`, or CCFPG_RUNS=path in the environment): made
# absolute here, against the folder make runs in, since Jupyter starts the kernel in notebooks/.
# JUPYTER_ARGS go to JupyterLab: "--no-browser --port 8889", say.
CCFPG_RUNS ?= runs

notebook: setup  ## install the notebooks extra (JupyterLab), then open notebooks/evaluate.ipynb on $(CCFPG_RUNS)
	@$(PY) -c "import jupyterlab" 2>/dev/null || $(PY) -m pip install --disable-pip-version-check -q -e ".[notebooks]"
	CCFPG_RUNS="$(abspath $(CCFPG_RUNS))" $(PY) -m jupyterlab notebooks/evaluate.ipynb $(JUPYTER_ARGS)
