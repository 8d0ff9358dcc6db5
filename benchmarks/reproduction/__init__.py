"""The reproduction grid of ``benchmarks/reproduce.py``, by responsibility: ``cells`` (the grid),
``queue`` (the shared queue), ``training`` (one cell's run), ``paper`` (the claims and the paper's
numbers), ``publishing`` (results/)."""
