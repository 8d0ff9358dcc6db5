"""The hyperparameter search of ``tuning/search.py``: its space, storage and report."""
