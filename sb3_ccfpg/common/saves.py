"""What an SB3 zip save says of the algorithm that made it."""

from __future__ import annotations

import json
import pathlib
import zipfile
from typing import Any


def saved_algorithm(path: Any) -> str | None:
    """The algorithm name stored in an SB3 zip save, or None when there is none."""
    candidates = [path]
    if isinstance(path, (str, pathlib.Path)) and not str(path).endswith(".zip"):
        candidates.append(f"{path}.zip")
    for candidate in candidates:
        try:
            with zipfile.ZipFile(candidate) as archive:
                data = json.loads(archive.read("data"))
        except FileNotFoundError:
            continue
        except (KeyError, zipfile.BadZipFile, json.JSONDecodeError) as error:
            raise ValueError(f"{path} is not a Stable-Baselines3 save ({error})") from None
        finally:
            if hasattr(candidate, "seek"):
                candidate.seek(0)
        if "algorithm" in data:
            return data["algorithm"]
        module = (
            data.get("policy_class", {}).get("__module__", "") if isinstance(data.get("policy_class"), dict) else ""
        )
        return module.split(".")[1].upper() if module.startswith("stable_baselines3.") else None
    raise ValueError(f"no saved model at {path}")


def check_saved_by(cls: type, path: Any) -> None:
    """Raise ``ValueError`` unless ``path`` is a save of ``cls`` (the algorithm name it records),
    saying which class's ``load`` takes it otherwise."""
    saved = saved_algorithm(path)
    if saved != cls.__name__:
        hint = f"load it with {saved}.load" if saved else "it was not saved by sb3_ccfpg"
        raise ValueError(f"{path} is not a {cls.__name__} save ({hint})")
