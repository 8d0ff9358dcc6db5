"""Where the tuner's studies live: the storage code is the library's (:mod:`sb3_ccfpg.experiment.studies`),
which ``benchmarks/reproduce.py`` shares; this module keeps its names importable from here."""

from sb3_ccfpg.experiment.studies import (
    DRIVERS,
    StorageError,
    check_url,
    open_storage,
    open_study,
    shown,
    storage_url,
)

__all__ = ["DRIVERS", "StorageError", "check_url", "open_storage", "open_study", "shown", "storage_url"]
