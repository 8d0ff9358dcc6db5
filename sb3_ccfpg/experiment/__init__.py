"""Run tooling, apart from the algorithms: run folders (config, checkpoints, resume), the paper's
evaluation, Optuna storages, and the analysis that turns runs into tables and figures. The CLI,
the tuner, the reproduction grid and the notebooks call these."""
