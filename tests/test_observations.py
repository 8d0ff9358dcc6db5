"""``benchmarks/weights_moved.py``: its baseline is the very weights a run started from;
``benchmarks/comm_eps.py``: what it calls dead communication is dead;
``benchmarks/messages_zeroed.py``: the actors see m_agg = 0 while it is open, and only then;
``benchmarks/message_staleness.py``: a run's row is its checkpoint's and its diagnostics' at that step;
``benchmarks/score_spread.py``: it measures each checkpoint as trained, without an update."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT / "benchmarks"))

import comm_eps  # noqa: E402
import message_staleness  # noqa: E402
import messages_zeroed  # noqa: E402
import score_spread  # noqa: E402
import weights_moved  # noqa: E402

from sb3_ccfpg.cli import main as ccfpg  # noqa: E402

FAST = ["--env", "PredatorPrey-3", "--timesteps", "200", "--eval-every", "200", "--eval-episodes", "1"]
FAST += ["--checkpoint-every", "200", "--set", "batch_size=4", "--set", "learning_starts=100"]


def run(tmp_path: Path, *settings: str) -> Path:
    ccfpg(["train", *FAST, "--log-dir", str(tmp_path), *[x for s in settings for x in ("--set", s)]])
    return tmp_path / "PredatorPrey-3__ccfpg__seed0"


def test_a_run_that_cannot_learn_moved_nothing_and_one_that_can_moved(tmp_path):
    frozen = weights_moved.moved(run(tmp_path / "frozen", "actor_lr=0", "critic_lr=0", "comm_lr=0"))
    assert frozen["step"] == 200
    for name in ("trajectory", "actor", "encoder", "aggregator", "critic", "mixer"):
        assert frozen[name] == pytest.approx(0.0, abs=1e-7), name  # rebuilt from the seed: the same start
    learning = weights_moved.moved(run(tmp_path / "learning"))
    assert learning["actor"] > 1e-3 and learning["critic"] > 1e-3


def test_dead_attention_values_are_reported_as_no_message_at_all():
    import torch as th

    from sb3_ccfpg import CCFPG

    model = CCFPG("PredatorPrey-3", seed=0, batch_size=4, learning_starts=100)
    model.learn(150)
    alive = comm_eps.communication_stats(model)
    assert 0.0 < alive["values_alive"] < 1.0 and alive["m_agg_norm"] > 0.0
    assert alive["attention_entropy"] == pytest.approx(th.log(th.tensor(2.0)).item(), abs=0.1)  # 2 senders
    with th.no_grad():
        model.policy.aggregator.w_v.weight.zero_()  # ReLU(0) = 0: every value dead
    dead = comm_eps.communication_stats(model)
    assert dead["values_alive"] == 0.0 and dead["m_agg_norm"] == 0.0


def test_messages_zeroed_feeds_the_actors_zeros_while_open_and_only_then():
    import numpy as np
    import torch as th

    from sb3_ccfpg import CCFPG

    model = CCFPG("PredatorPrey-3", policy="CCFPGPolicy", seed=0)
    p, obs = model.policy, model.env.reset()
    o, _ = p.split(p.obs_to_tensor(obs)[0])
    with th.no_grad():
        m_agg = p.communicate(obs).aggregated
        as_sent, silent = p.act(o, m_agg).numpy(), p.act(o, th.zeros_like(m_agg)).numpy()
    assert float(m_agg.norm(dim=-1).mean()) > 0 and not np.allclose(as_sent, silent)
    with messages_zeroed.messages_zeroed(model) as norms:
        zeroed, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(zeroed.reshape(silent.shape), silent, atol=1e-6)
    assert norms == [pytest.approx(float(m_agg.norm(dim=-1).mean()), rel=1e-5)]  # the m_agg it replaced
    with messages_zeroed.messages_zeroed(model, zero=False):
        kept, _ = model.predict(obs, deterministic=True)
    after, _ = model.predict(obs, deterministic=True)  # the hook is gone
    for actions in (kept, after):
        np.testing.assert_allclose(actions.reshape(as_sent.shape), as_sent, atol=1e-6)


def test_message_staleness_reads_each_communicating_run_at_its_checkpoint(tmp_path):
    run(tmp_path / "runs", "recompute_messages=true")
    ccfpg(["train", *FAST, "--algo", "facmac", "--log-dir", str(tmp_path / "runs")])  # no messages: no row
    table = message_staleness.measure([tmp_path / "runs"], None, batches=2)
    assert list(table["run"]) == ["PredatorPrey-3__ccfpg__seed0"] and table["step"].item() == 200
    row = table.iloc[0]
    assert row["staleness"] > 0 and row["noise_floor"] > 0 and row["today_norm"] > 0
    assert row["greedy_return"] >= 0 and row["encoder_moved"] > 0  # diagnostics.csv's row at 200 steps
    md = message_staleness.markdown(table, "python benchmarks/message_staleness.py runs", 2)
    assert "| PredatorPrey-3__ccfpg__seed0 | 200 | today's |" in md  # a run that recomputes its messages


def test_score_spread_reads_every_checkpoint_without_updating_and_refuses_a_run_without_attention(
    tmp_path, monkeypatch
):
    attended = run(tmp_path / "dot", "attention_score=dot")
    updates = []
    original = score_spread._at_checkpoint

    def counting(model, episodes):
        before = model._n_updates
        measured = original(model, episodes)
        updates.append(model._n_updates - before)
        return measured

    monkeypatch.setattr(score_spread, "_at_checkpoint", counting)
    rows = score_spread.measure(attended, None, episodes=4)
    assert [r[1] for r in rows] == [200] and updates == [0]  # one checkpoint, measured without an update
    _, _, spread, entropy, actor_norm, spread_norm, weight = rows[0]
    assert spread > 0 and 0 < entropy <= math.log(2) + 1e-6  # PredatorPrey-3: two senders per receiver
    assert actor_norm > 0 and spread_norm > 0 and weight == pytest.approx(actor_norm / spread_norm)
    ccfpg(["train", *FAST, "--algo", "ccfpg-concat", "--log-dir", str(tmp_path / "concat")])
    with pytest.raises(SystemExit, match="ccfpg-concat has no attention"):
        score_spread.measure(tmp_path / "concat/PredatorPrey-3__ccfpg-concat__seed0", None, episodes=4)
