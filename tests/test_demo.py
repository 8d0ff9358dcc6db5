"""``make demo``'s script (scripts/demo.py): the episode it draws is the trained policy's."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from sb3_ccfpg import CCFPG

REPO_ROOT = Path(__file__).resolve().parents[1]


def _demo_module():
    spec = importlib.util.spec_from_file_location("demo", REPO_ROOT / "scripts" / "demo.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_drawn_episode_carries_the_recurrent_actors_state(tmp_path):
    model = CCFPG("PredatorPrey-3", seed=0)  # the preset's GRU actor
    calls = []
    predict = model.predict

    def recording(obs, state=None, episode_start=None, deterministic=False):
        calls.append((state, None if episode_start is None else episode_start.copy()))
        return predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)

    model.predict = recording
    _demo_module().render_episode(model, "PredatorPrey-3", seed=0, out=tmp_path)
    assert len(calls) == 25 and calls[0][0] is None and calls[0][1].all()  # an episode's start
    assert all(state is not None and not start.any() for state, start in calls[1:])  # not restarted each step
    assert (tmp_path / "predator_prey.gif").exists() and (tmp_path / "predator_prey.png").exists()
