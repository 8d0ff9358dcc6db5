"""Every algorithm sb3_ccfpg offers, by name: the one place that says what exists.

``ccfpg train --algo``, the tuner (``tuning/search.py --algo`` and its search space), the
reproduction grid, the analysis, loading a saved model and the benchmarks all read this list, so
an algorithm added here is offered by every one of them, and one missing here by none. Another
package adds its own through the entry-point group ``sb3_ccfpg.algorithms`` (:data:`ENTRY_POINTS`),
loaded by every process that reads the list and offered by all of these but the reproduction
grid, which stays the paper's comparison (:func:`own_names`); :func:`register` from a script adds
one for that process only::

    from sb3_ccfpg import registry

    registry.names()                                    # ('ccfpg', 'ccfpg-concat', 'facmac', 'g2anet', 'fcmnet')
    spec = registry.get("ccfpg-concat")                 # CCFPG with aggregator="concat"
    model = spec.make("PredatorPrey-6", seed=0)         # CCFPG("PredatorPrey-6", aggregator="concat", seed=0)
    registry.name_of(model)                             # 'ccfpg-concat'
    model = registry.load("model.zip")                  # with the class that saved it

An entry is a class and the arguments it fixes, not a subclass per variant: a variant that
differs only in settings (CCFPG w/o attention is CCFPG with ``aggregator="concat"``) is saved by
its class, as every ``ccfpg-concat`` model and run folder so far was (``"algorithm": "CCFPG"`` in
the zip), so ``CCFPG.load`` loads them all and :func:`name_of` tells the variant from its
arguments. An algorithm whose maths differs is a class of its own (``FACMAC(CCFPG)``,
``G2ANet(FACMAC)``, the on-policy ``FCMNet``), registered with :func:`register`.
"""

from __future__ import annotations

import inspect
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from importlib.metadata import entry_points
from types import MappingProxyType
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from sb3_ccfpg.ccfpg.ccfpg import CCFPG
from sb3_ccfpg.ccfpg.facmac import COMMUNICATION_ARGS, FACMAC
from sb3_ccfpg.common.saves import saved_algorithm
from sb3_ccfpg.fcmnet import FCMNet
from sb3_ccfpg.g2anet import G2ANet

#: constructor parameters that are not hyperparameters: the env is given apart, SB3 sets the last
_NOT_SETTINGS = frozenset({"self", "env", "_init_setup_model"})
#: constructor arguments that belong to a run, not to its settings: ``make`` takes them, but
#: ``ccfpg train`` and the tuner set them themselves (``--seed``; logs in the run folder)
_RUN_ARGUMENTS = frozenset({"seed", "verbose", "tensorboard_log"})


@dataclass(frozen=True, eq=False)
class Algorithm:
    """One registered algorithm.

    :param name: what commands take (``--algo``) and run folders are named by (``ccfpg-concat``)
    :param label: how tables and figures name it (``CCFPG w/o attention``)
    :param cls: the class that trains it, saves it and loads it
    :param fixed: the constructor arguments that make it this algorithm (not settable by a user)
    :param absent: hyperparameters of ``cls`` this algorithm does not have (FACMAC sends no
        messages: no ``message_dim``; CCFPG w/o attention has no ``attention_dim``): refused by
        :meth:`kwargs` (so by ``ccfpg train --set`` and the tuner's ``--set``/``--tune``), never
        searched by the tuner
    """

    name: str
    label: str
    cls: type[BaseAlgorithm]
    fixed: Mapping[str, Any] = field(default_factory=dict)
    absent: frozenset[str] = frozenset()

    def __post_init__(self) -> None:
        object.__setattr__(self, "fixed", MappingProxyType(dict(self.fixed)))
        object.__setattr__(self, "absent", frozenset(self.absent))
        unknown = sorted((set(self.fixed) | self.absent) - set(_parameters(self.cls)))
        if unknown:
            raise ValueError(f"{self.name}: {self.cls.__name__} takes no {unknown}")

    @property
    def off_policy(self) -> bool:
        """Whether it learns from a replay buffer (CCFPG's family) rather than from rollouts (FCMNet)."""
        return issubclass(self.cls, OffPolicyAlgorithm)

    @cached_property
    def arguments(self) -> frozenset[str]:
        """The hyperparameters a user may set: the constructor's arguments but the fixed and absent ones."""
        refused = set(getattr(self.cls, "refused_arguments", {}))
        excluded = _NOT_SETTINGS | _RUN_ARGUMENTS | refused | set(self.fixed) | self.absent
        return frozenset(set(_parameters(self.cls)) - excluded)

    def kwargs(self, settings: Mapping[str, Any]) -> dict[str, Any]:
        """``settings`` with the fixed arguments: the constructor's keyword arguments.

        :raises ValueError: for a name the algorithm does not have or does not take (a fixed one included)
        """
        refused = getattr(self.cls, "refused_arguments", {})
        for name in sorted(set(settings) & set(refused)):
            raise ValueError(f"{self.name} ({self.label}) {refused[name]}")
        own = sorted(set(settings) & _RUN_ARGUMENTS)
        if own:
            raise ValueError(
                f"{own} belong to the run, not to {self.name}'s settings: ccfpg train and the tuner set them "
                "themselves (--seed or --seeds; logs in the run folder)"
            )
        absent = sorted(set(settings) & self.absent)
        if absent:
            raise ValueError(f"{self.name} ({self.label}) has no {absent}")
        unknown = sorted(set(settings) - self.arguments)
        if unknown:
            raise ValueError(f"unknown hyperparameters {unknown}; {self.name} takes {sorted(self.arguments)}")
        return {**self.fixed, **settings}

    def make(self, env: Any, **settings: Any) -> BaseAlgorithm:
        """A new model of this algorithm on ``env`` (an id, a joint-view env or VecEnv, a PettingZoo env)."""
        run = {name: settings.pop(name) for name in _RUN_ARGUMENTS & set(settings)}
        return self.cls(env, **self.kwargs(settings), **run)

    def constructor(self, params: str = "**params") -> str:
        """How to build it in Python, as text: ``CCFPG(env, aggregator="concat", **params)``.
        Fixed arguments equal to the class's defaults are left out."""
        parameters = _parameters(self.cls)
        given = [f"{k}={v!r}".replace("'", '"') for k, v in self.fixed.items() if parameters[k].default != v]
        return f"{self.cls.__name__}({', '.join(['env', *given, params])})"

    def describes(self, model: Any) -> bool:
        """Whether ``model`` is of this algorithm: its very class and every fixed argument."""
        return type(model) is self.cls and all(getattr(model, k, _MISSING) == v for k, v in self.fixed.items())


_MISSING = object()
_REGISTRY: dict[str, Algorithm] = {}
#: the entry-point group of other packages' algorithms, each entry an :class:`Algorithm`; in
#: their ``pyproject.toml``: ``[project.entry-points."sb3_ccfpg.algorithms"]`` then
#: ``ccfpg-vdn = "my_package.algorithms:CCFPG_VDN"``
ENTRY_POINTS = "sb3_ccfpg.algorithms"
#: the names every process knows (this module's and the entry points'), not one script's own
_EVERYWHERE: set[str] = set()
_entry_points_loaded = False


def register(algorithm: Algorithm) -> Algorithm:
    """Add ``algorithm`` (after those registered before it) for this process; a name is
    registered once. Commands that start processes of their own (``ccfpg train --seeds``, the
    tuner's and the grid's workers) know it only through :data:`ENTRY_POINTS`."""
    if _REGISTRY.get(algorithm.name) is algorithm:  # a script's and its package's entry point: the same one
        return algorithm
    if algorithm.name in _REGISTRY:
        raise ValueError(f"an algorithm named {algorithm.name!r} is registered already")
    _REGISTRY[algorithm.name] = algorithm
    return algorithm


def known_everywhere(name: str) -> bool:
    """Whether a new process knows ``name`` too (it is this module's or an entry point's)."""
    _registry()
    return name in _EVERYWHERE


def _registry() -> dict[str, Algorithm]:
    """The registry, with the entry points' algorithms loaded at the first look (not at import:
    their modules import this one). A broken entry point is warned of and left out."""
    global _entry_points_loaded
    if not _entry_points_loaded:
        _entry_points_loaded = True
        for point in entry_points(group=ENTRY_POINTS):
            try:
                algorithm = point.load()
                if not isinstance(algorithm, Algorithm):
                    raise TypeError(f"it is of type {type(algorithm).__name__}, not a sb3_ccfpg.registry.Algorithm")
                register(algorithm)
                _EVERYWHERE.add(algorithm.name)
            except Exception as error:  # another package's bug must not stop every command of this one
                warnings.warn(
                    f"{ENTRY_POINTS} entry point {point.name} = {point.value!r} is left out: {error}", stacklevel=2
                )
    return _REGISTRY


def names() -> tuple[str, ...]:
    """Every registered name, in the order of registration (the order tables list them in)."""
    return tuple(_registry())


def algorithms() -> tuple[Algorithm, ...]:
    return tuple(_registry().values())


def get(name: str) -> Algorithm:
    """The algorithm registered as ``name``.

    :raises ValueError: for a name that is not registered, listing those that are
    """
    try:
        return _registry()[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown algorithm {name!r}; expected one of {list(_registry())}") from None


def label(name: str) -> str:
    """The human name of a registered algorithm; an unknown name is its own label."""
    return _registry()[name].label if name in _registry() else name


def classes() -> dict[str, type[BaseAlgorithm]]:
    """The registered classes by class name (the name a save records as its ``algorithm``)."""
    return {spec.cls.__name__: spec.cls for spec in _registry().values()}


def name_of(model: Any) -> str:
    """The registered name of a model: the entry of its class whose fixed arguments it has.

    :raises ValueError: for a model of no registered algorithm
    """
    for spec in _registry().values():
        if spec.describes(model):
            return spec.name
    raise ValueError(f"a {type(model).__name__} model is of no registered algorithm ({list(_registry())})")


def saved_class(path: Any) -> type[BaseAlgorithm]:
    """The registered class that saved ``path`` (an SB3 zip, ``.zip`` optional).

    :raises ValueError: for no save there, a file that is no SB3 save, or another algorithm's save
    """
    saved = saved_algorithm(path)
    known = classes()
    if saved not in known:
        expected = " or ".join(known)
        raise ValueError(f"{path} is a {saved or 'non-sb3_ccfpg'} save; expected a {expected} model")
    return known[saved]


def load(path: Any, env: Any = None, **kwargs: Any) -> BaseAlgorithm:
    """A saved model of any registered algorithm, loaded by the class that saved it
    (``kwargs``: those of SB3's ``load``, e.g. ``device``)."""
    return saved_class(path).load(path, env=env, **kwargs)


def _parameters(cls: type) -> dict[str, inspect.Parameter]:
    """The named parameters of ``cls``'s constructor, through every ``**kwargs`` it passes on to
    the classes above it (a subclass's own default wins)."""
    found: dict[str, inspect.Parameter] = {}
    for klass in cls.__mro__:
        if "__init__" not in vars(klass):
            continue
        parameters = inspect.signature(klass.__init__).parameters.values()
        for p in parameters:
            if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                found.setdefault(p.name, p)
        if not any(p.kind == p.VAR_KEYWORD for p in parameters):
            break
    return found


register(Algorithm("ccfpg", "CCFPG", CCFPG, {"aggregator": "attention"}))
register(
    Algorithm(
        "ccfpg-concat", "CCFPG w/o attention", CCFPG, {"aggregator": "concat"},
        absent={"attention_dim", "attention_init_gain", "attention_score", "attention_score_l2"},
    )
)  # fmt: skip
register(Algorithm("facmac", "FACMAC", FACMAC, absent=COMMUNICATION_ARGS))
register(Algorithm("g2anet", "G2ANet", G2ANet, absent=COMMUNICATION_ARGS))
register(Algorithm("fcmnet", "FCMNet", FCMNet))
_EVERYWHERE.update(_REGISTRY)  # the built-ins; the entry points' algorithms join them at the first look
_OWN = tuple(_REGISTRY)


def own_names() -> tuple[str, ...]:
    """This package's algorithms, the paper's comparison (without other packages' or a script's)."""
    return _OWN
