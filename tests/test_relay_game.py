"""``benchmarks/relay_game.py``: its table, its resumption, and the game's bad input."""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd
import pytest

from ccfpg_envs import RelayGame

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import relay_game


def test_the_relay_game_needs_a_sender_for_every_receiver():
    with pytest.raises(ValueError, match="2 agents or more"):
        RelayGame(1)


def test_the_benchmark_measures_each_setting_once_and_resumes(tmp_path, monkeypatch):
    trained = []
    real_run = relay_game.run
    monkeypatch.setattr(relay_game, "run", lambda *a: trained.append(a) or real_run(*a))
    argv = ["--settings", "ccfpg,facmac", "--seeds", "0", "--steps", "1010", "--out", str(tmp_path)]
    assert relay_game.main(argv) == 0
    table = pd.read_csv(tmp_path / "relay_game.csv")
    assert list(table.setting) == ["ccfpg", "facmac"] and len(trained) == 2
    ccfpg, facmac = table.iloc[0], table.iloc[1]
    assert 0.0 < ccfpg.attention_on_needed < 1.0 and ccfpg.attention_entropy > 0.0
    assert 0.0 < ccfpg.listening_on_needed < 1.0
    by_receiver = [float(x) for x in ccfpg.listening_by_receiver.split("/")]  # receivers 0 to 3, one each
    assert len(by_receiver) == 4 and abs(sum(by_receiver) / 4 - ccfpg.listening_on_needed) < 0.01
    assert pd.isna(facmac.attention_on_needed) and pd.isna(facmac.listening_on_needed)  # FACMAC sends nothing
    assert facmac.greedy_return == facmac.return_m_agg_zero
    relay_game.main(argv)
    assert len(trained) == 2  # both were there: nothing trained again
    assert "| ccfpg | 1,010 | 1 |" in (tmp_path / "relay_game.md").read_text()


def test_a_fresh_table_averages_its_seeds_and_shows_the_first_seeds_receivers(tmp_path, monkeypatch):
    def fake_run(setting, seed, steps, private, agents):
        key = dict(zip(relay_game.COLUMNS[:5], (private, agents, setting, seed, steps)))
        value = 0.2 + 0.6 * seed  # seeds 0 and 1: 0.2 and 0.8, mean 0.5
        return {**key, **dict.fromkeys(relay_game.COLUMNS[5:-1], value), "listening_by_receiver": f"{value:.2f}/x"}

    monkeypatch.setattr(relay_game, "run", fake_run)
    assert relay_game.main(["--settings", "ccfpg", "--seeds", "0,1", "--steps", "1010", "--out", str(tmp_path)]) == 0
    report = (tmp_path / "relay_game.md").read_text()
    assert "| ccfpg | 1,010 | 2 | 0.500 (0.200 / 0.800) | 0.500 |" in report and report.endswith("| 0.20/x |\n")


def test_rows_from_before_the_real_valued_game_are_kept_as_bit_games(tmp_path, monkeypatch):
    old = "setting,seed,steps,greedy_return,return_m_agg_zero,attention_on_needed,attention_entropy\n"
    (tmp_path / "relay_game.csv").write_text(old + "ccfpg,0,1010,0.7,0.7,0.33,1.09\n")
    monkeypatch.setattr(relay_game, "run", lambda *a: pytest.fail(f"ran {a} again"))
    assert relay_game.main(["--settings", "ccfpg", "--seeds", "0", "--steps", "1010", "--out", str(tmp_path)]) == 0
    table = pd.read_csv(tmp_path / "relay_game.csv")
    assert list(table.private) == ["bit"] and list(table.agents) == [4] and pd.isna(table.listening_on_needed[0])
    report = (tmp_path / "relay_game.md").read_text()
    assert (
        "## `--private bit --agents 4`: no-communication optimum 0.750" in report
        and "| ccfpg | 1,010 | 1 | 0.700 (0.700)" in report
    )


def test_an_unknown_setting_is_refused_with_the_known_ones(capsys):
    with pytest.raises(SystemExit):
        relay_game.main(["--settings", "ccfpg,telepathy"])
    assert "unknown settings ['telepathy']; known: ccfpg," in capsys.readouterr().err


def test_the_regression_check_trains_the_same_policy_on_the_answer_and_resumes(tmp_path, monkeypatch):
    import relay_supervised

    trained = []
    real_run = relay_supervised.run
    monkeypatch.setattr(relay_supervised, "run", lambda *a: trained.append(a) or real_run(*a))
    argv = ["--private", "uniform", "--settings", "comm_eps", "--seeds", "0", "--updates", "300"]
    assert relay_supervised.main([*argv, "--out", str(tmp_path)]) == 0
    row = pd.read_csv(tmp_path / "relay_supervised.csv").iloc[0]
    # told the answer, the networks relay within a few hundred batches: far above the optimum without messages
    assert row.greedy_return > RelayGame(4, "uniform").no_communication_optimum + 0.03
    assert 0.0 < row.listening_on_needed <= 1.0 and row.attention_entropy > 0.0
    relay_supervised.main([*argv, "--out", str(tmp_path)])
    assert len(trained) == 1
    assert "| comm_eps | 300 | 1 |" in (tmp_path / "relay_supervised.md").read_text()


def test_a_game_of_six_agents_is_a_game_of_its_own(tmp_path, monkeypatch):
    """``--agents 6`` trains on RelayGame(6) and keeps its rows apart from the 4-agent game's; a
    receiver that weighs its five senders alike has 1/5 of the listening share."""
    trained = []
    monkeypatch.setattr(relay_game, "run", lambda *a: trained.append(a) or {
        **dict(zip(relay_game.COLUMNS[:5], ("uniform", a[4], a[0], a[1], a[2]))),
        "greedy_return": 0.8, "return_m_agg_zero": 0.8, "attention_on_needed": 0.2,
        "attention_entropy": 1.6, "listening_on_needed": 0.2, "critic_fit": 0.95,
        "listening_by_receiver": "0.20/0.20/0.20/0.20/0.20/0.20"})  # fmt: skip
    argv = ["--private", "uniform", "--settings", "ccfpg", "--seeds", "0", "--steps", "1010", "--out", str(tmp_path)]
    for agents in ("4", "6", "6"):
        relay_game.main([*argv, "--agents", agents])
    assert [a[4] for a in trained] == [4, 6]
    report = (tmp_path / "relay_game.md").read_text()
    assert "`--private uniform --agents 6`" in report and "`--private uniform --agents 4`" in report
    assert "| critic fit |" in report and report.count("| 0.950 | 0.20/0.20/0.20/0.20/0.20/0.20 |") == 2
    with pytest.raises(SystemExit):
        relay_game.main([*argv, "--agents", "1"])


def test_the_benchmarks_evaluation_plays_the_game_of_the_model(tmp_path):
    """A model trained on six agents is evaluated on six: the needed sender is i + 1 of six."""
    from ccfpg_envs import JointView
    from sb3_ccfpg import CCFPG

    model = CCFPG(JointView(RelayGame(6, "uniform")), seed=0, policy_kwargs=relay_game.SMALL)
    row = relay_game.evaluate(model, "uniform", episodes=5)
    assert 0.0 < row["listening_on_needed"] < 1.0 and row["attention_entropy"] <= 1.61


def test_every_setting_is_over_the_papers_settings_and_state_critics_dot_names_the_library_defaults():
    """The published rows were made over the paper's settings; an unregistered env's default recipe
    is state_critics_dot now, state_critics with the dot-product attention, and state_critics is
    what three of the rows measured under longer names."""
    from ccfpg_envs import JointView
    from sb3_ccfpg import CCFPG

    def hyperparameters(setting):
        return relay_game.make_model(setting, JointView(RelayGame(4)), 0).hyperparameters

    assert hyperparameters("ccfpg")["recipe"] == "paper" and hyperparameters("facmac")["recipe"] == "paper"
    defaults = CCFPG(JointView(RelayGame(4)), seed=0, policy_kwargs=relay_game.SMALL).hyperparameters
    assert hyperparameters("ccfpg-state_critics_dot") == defaults
    before = hyperparameters("ccfpg-state_critics")
    assert {k for k in defaults if defaults[k] != before[k]} == {"recipe", "attention_score"}
    # FACMAC sends no messages: recompute_messages does nothing there (tests/test_recipes.py)
    spelled_out = {
        "ccfpg": ("-trainable-critic_state-recompute-critic_eps", {"recipe"}),
        "ccfpg-concat": ("-trainable-critic_state-recompute-critic_eps", {"recipe"}),
        "facmac": ("-trainable-critic_state-critic_eps", {"recipe", "recompute_messages"}),
    }
    for algo, (suffix, ignored) in spelled_out.items():
        named, longer = (
            {k: v for k, v in hyperparameters(algo + s).items() if k not in ignored} for s in ("-state_critics", suffix)
        )
        assert named == longer
