"""The grid: its tasks, budgets, seeds and cells (the comparison, the sweep, a recipe's, the ablation's)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sb3_ccfpg import registry

REPO_ROOT = Path(__file__).resolve().parents[2]  # benchmarks/reproduction/grid.py


ALGOS = registry.own_names()  # the paper's comparison: another package's algorithm is not in it


ENVS = ("PredatorPrey-6", "MultiAgentHalfCheetah-2x3", "MultiAgentHalfCheetah-6x1")


#: message-dimension sweep (section 5.3): D values per env, for CCFPG
SWEEP = {"PredatorPrey-6": (1, 2, 3, 6), "MultiAgentHalfCheetah-2x3": (1, 2, 3, 6)}


BUDGETS = {  # env steps per family, seeds, and the sweep's algorithms (the paper sweeps both with messages)
    "smoke": ({"PredatorPrey": 2_000, "MultiAgentHalfCheetah": 8_000}, (0,), ("ccfpg",)),
    "machine": ({"PredatorPrey": 300_000, "MultiAgentHalfCheetah": 100_000}, (0, 1, 2), ("ccfpg",)),
    "paper": (
        {"PredatorPrey": 3_000_000, "MultiAgentHalfCheetah": 1_500_000},
        tuple(range(9)),
        ("ccfpg", "ccfpg-concat"),
    ),
}


LAST = 10  # evaluations that make a run's final return, as ``ccfpg compare``


#: the ablation: CCFPG with each ingredient of the ``trainable`` recipe (``sb3_ccfpg/ccfpg/presets.yml``)
#: alone over the paper's settings, and the recipe whole; each arm's ``--set`` overrides
ABLATION = {  # in the order workers take them: the paper and the whole recipe first
    "paper": {},
    "trainable": {"recipe": "trainable"},
    "pre_tanh": {"pre_tanh_l2": 0.01, "action_l2": 0.0},
    "comm_eps": {"comm_adam_eps": 1e-08},
    "state_norm": {"mixer_state_norm": True},
    "td3": {"n_critics": 2, "policy_delay": 2, "target_noise": 0.2},
    "layer_norm": {"critic_layer_norm": True},
    "adam_eps": {"adam_eps": 1e-08},
    # not an ingredient of the recipe: the critics' view of the state, which made the relay game's
    # messages carry the needed bit (results/relay_game), alone and added to the recipe
    "critic_state": {"critic_state": True},
    "trainable_critic_state": {"recipe": "trainable", "critic_state": True},
    # not an ingredient either: actors that start deaf to m_agg, which every method of the trainable
    # recipe returned more without (results/ablation: HalfCheetah-2x3, PredatorPrey-6; the relay game)
    "zero_init": {"zero_init_messages": True},
    "trainable_zero_init": {"recipe": "trainable", "zero_init_messages": True},
    # nor: the critic loss sees today's messages instead of the stored ones
    "recompute": {"recompute_messages": True},
    "trainable_recompute": {"recipe": "trainable", "recompute_messages": True},
    # nor: Adam's eps 1e-8 for the critics and mixers alone (the relay game's critics learn the game
    # only with it; on every component it let the pre-tanh penalty stop predator-prey's actors)
    "trainable_recompute_critic_eps": {"recipe": "trainable", "recompute_messages": True, "critic_adam_eps": 1e-08},
    "trainable_recompute_critic_state_critic_eps": {
        "recipe": "trainable",
        "recompute_messages": True,
        "critic_state": True,
        "critic_adam_eps": 1e-08,
    },
    # nor: the recipe state_critics with a tenth of predator-prey's critic learning rate (on
    # HalfCheetah, whose rate is 0.001 already, it is the arm above): with 0.01 and eps 1e-8 the
    # critics stopped predator-prey's actors (the two arms above)
    "state_critics_critic_lr": {"recipe": "state_critics", "critic_lr": 0.001},
    # nor: one dot-product weight per pair of agents instead of the paper's element-wise score, the
    # attention that picks each receiver's sender on the relay game (results/README.md), alone and
    # over predator-prey's best recipe at 300,000 steps
    "dot": {"attention_score": "dot"},
    "trainable_recompute_dot": {"recipe": "trainable_recompute", "attention_score": "dot"},
    # nor: noise on the actors' parameters, drawn per episode (Plappert et al., 2018), the part that
    # predator-prey's best recipes at 300,000 steps share, alone and with the pre-tanh penalty in
    # place of the tanh-side one (results/recipe_param_noise_pre_tanh*)
    "param_noise": {"recipe": "param_noise"},
    "param_noise_pre_tanh": {"recipe": "param_noise_pre_tanh"},
    # nor: predator-prey's best recipe at 300,000 steps with Adam's eps 1e-8 for the encoders and
    # the aggregator, which alone moved them and sharpened the attention but saturated the actors
    # (comm_eps above), here held by the pre-tanh penalty: its messages and attention came closest
    # to their targets without reaching them (results/README.md, the fifteenth session)
    "param_noise_pre_tanh_dot_comm_eps": {"recipe": "param_noise_pre_tanh_dot", "comm_adam_eps": 1e-08},
    # nor: that recipe with a penalty on the attention scores' spread over senders, at four weights:
    # at 300,000 steps its seeds' spreads grew to 600-3e7 (from 0.005-480 at 10,000), softmaxes so
    # saturated that a receiver cannot leave the sender it settled on, and two of three settled on
    # one that carries next to nothing. With weight 1e-3 (and 3e-3) the spread stayed below 0.07 and
    # the attention near uniform (results/observations/score_spread.md): 1e-4 and 1e-5 for a spread
    # that lets a receiver prefer a sender and still move to another
    **{
        f"param_noise_pre_tanh_dot_comm_eps_score_l2_{weight}": {
            "recipe": "param_noise_pre_tanh_dot_comm_eps",
            "attention_score_l2": float(weight),
        }
        for weight in ("1e-3", "3e-3", "1e-4", "1e-5")
    },
}

#: what only the attention's score reads: on a task of two agents each receiver has one sender, so
#: alpha = 1 whatever the score and its spread over senders is 0, and an arm that names one of them
#: would train an arm without it again
SCORE_SETTINGS = ("attention_score", "attention_score_l2")

#: tasks of two agents
TWO_AGENT_ENVS = ("MultiAgentHalfCheetah-2x3",)


ABLATION_ENVS = ("PredatorPrey-6", "MultiAgentHalfCheetah-2x3")


ABLATION_BUDGETS = {  # long enough to see the saturation and the messages, 2 seeds
    "smoke": ({"PredatorPrey": 2_000, "MultiAgentHalfCheetah": 8_000}, (0,)),
    # 52,000: a multiple of the 4,000-step evaluation interval, so a run's last evaluation is at its end
    "machine": ({"PredatorPrey": 100_000, "MultiAgentHalfCheetah": 52_000}, (0, 1)),
    "paper": ({"PredatorPrey": 1_000_000, "MultiAgentHalfCheetah": 500_000}, (0, 1, 2)),
}


@dataclass(frozen=True)
class Cell:
    """One run of the grid. ``message_dim`` is set for the sweep's runs only; ``part`` names the
    grid a run belongs to (``main``: the comparison with the paper's settings; ``recipe_<name>``:
    the comparison with a recipe; ``ablation_<arm>``) and ``settings`` are its ``--set`` overrides."""

    env: str
    algo: str
    seed: int
    timesteps: int
    message_dim: int | None = None
    part: str = "main"
    settings: tuple[tuple[str, object], ...] = ()

    @property
    def key(self) -> str:
        d = f"/D{self.message_dim}" if self.message_dim is not None else ""
        part = f"/{self.part}" if self.part != "main" else ""
        return f"{self.env}/{self.algo}{d}{part}/seed{self.seed}"

    @property
    def group(self) -> str:
        """Runs folder of its part of the grid: the comparison, one D of the sweep, a recipe or an arm."""
        return self.part if self.message_dim is None else f"message_dim_{self.message_dim}"

    def run_dir(self, runs: Path) -> Path:
        from sb3_ccfpg.experiment.runs import run_name

        return runs / self.group / run_name(self.env, self.algo, self.seed)


def grid(budget: str, envs=ENVS, algos=ALGOS, seeds=None, sweep: bool = True) -> list[Cell]:
    """Every cell, in the order workers take them: the comparison task by task, then the sweep."""
    steps, default_seeds, sweep_algos = BUDGETS[budget]
    seeds = default_seeds if seeds is None else seeds
    family = {e: steps[e.split("-")[0]] for e in envs}
    cells = [Cell(e, a, s, family[e], settings=paper_settings(a)) for e in envs for s in seeds for a in algos]
    if sweep:
        from sb3_ccfpg import preset_for

        for env, dims in SWEEP.items():
            default = preset_for(env)["message_dim"]  # that run is the comparison's own
            for algo in (a for a in sweep_algos if a in algos and env in envs):
                cells += [
                    Cell(env, algo, s, steps[env.split("-")[0]], d, settings=paper_settings(algo))
                    for d in dims
                    if d != default
                    for s in seeds
                ]
    return cells


def paper_settings(algo: str) -> tuple[tuple[str, object], ...]:
    """``recipe=paper`` for an algorithm that takes recipes: the comparison with the paper's settings
    and the ablation's arms over them keep those settings on a task whose default recipe is another
    (``sb3_ccfpg/ccfpg/presets.yml``); FCMNet has its authors' settings and no recipe."""
    return (("recipe", "paper"),) if "recipe" in registry.get(algo).arguments else ()


def recipe_home(recipe: str, algo: str) -> str:
    """The recipe whose runs of ``algo`` serve ``recipe`` too: the first recipe after ``paper``, up
    to ``recipe``, that sets the same of ``algo``'s arguments (``recipe`` itself where none before
    it does). FACMAC sends no messages, so ``trainable_recompute`` trains it exactly as
    ``trainable`` does: its runs there are ``trainable``'s, trained once.

    What an algorithm lacks (its registry entry's ``absent``) is taken to change nothing of its
    training: true of the communication settings for FACMAC and G2ANet, which send no messages
    (``tests/test_recipes.py`` trains FACMAC under both recipes and compares the weights).
    """
    from sb3_ccfpg.ccfpg import presets

    arguments = registry.get(algo).arguments

    def sets(name: str) -> dict[str, object]:
        return {key: value for key, value in presets.recipe(name).items() if key in arguments}

    names = presets.recipe_names()
    earlier = names[1 : names.index(recipe)] if recipe in names else []
    return next((other for other in earlier if sets(other) == sets(recipe)), recipe)


def recipe_grid(budget: str, recipe: str, envs=ENVS, algos=ALGOS, seeds=None) -> list[Cell]:
    """The comparison with a named recipe instead of the paper's settings, every algorithm alike
    that takes recipes (FCMNet, trained with its authors' PPO settings, has none: the report sets
    its runs of the comparison beside them), but those whose runs with an earlier recipe serve this
    one too (:func:`recipe_home`): that recipe's grid trains them, and the report takes them from
    its folder."""
    takes = [a for a in algos if "recipe" in registry.get(a).arguments and recipe_home(recipe, a) == recipe]
    return [
        Cell(c.env, c.algo, c.seed, c.timesteps, part=f"recipe_{recipe}", settings=(("recipe", recipe),))
        for c in grid(budget, envs, takes, seeds, sweep=False)
    ]


def ablation_grid(budget: str, envs=ABLATION_ENVS, seeds=None) -> list[Cell]:
    """CCFPG with each arm of :data:`ABLATION`: seed by seed, every task's arms before the next seed's,
    so that a grid stopped early has compared every arm on every task once."""
    steps, default_seeds = ABLATION_BUDGETS[budget]
    seeds = default_seeds if seeds is None else seeds
    ordered = sorted(envs, key=lambda e: not e.startswith("MultiAgentHalfCheetah"))
    return [
        Cell(env, "ccfpg", seed, steps[env.split("-")[0]], part=f"ablation_{arm}", settings=_over_paper(overrides))
        for seed in seeds
        for env in ordered
        for arm, overrides in ABLATION.items()
        if not (env in TWO_AGENT_ENVS and any(name in overrides for name in SCORE_SETTINGS))
    ]


def _over_paper(overrides: dict[str, object]) -> tuple[tuple[str, object], ...]:
    """An arm's ``--set`` overrides, over the paper's settings where it names no recipe."""
    return tuple({"recipe": "paper", **overrides}.items())
