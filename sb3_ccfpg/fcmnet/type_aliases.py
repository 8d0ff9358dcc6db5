"""The named tuples FCMNet passes around (as sb3-contrib's ``common/recurrent/type_aliases.py``)."""

from __future__ import annotations

from typing import NamedTuple

import torch as th
from stable_baselines3.common.type_aliases import TensorDict


class RNNStates(NamedTuple):
    """The memory cells' ``(h, c)`` of the actor (``pi``) and the critic (``vf``), each ``(B, N, H)``."""

    pi: tuple[th.Tensor, th.Tensor]
    vf: tuple[th.Tensor, th.Tensor]


class FCMNetRolloutSamples(NamedTuple):
    """One minibatch of whole sequences, time-major: ``L`` steps of ``n_seq`` sequences.

    ``observations`` ``{"obs": (L, n_seq, N * d), "state": (L, n_seq, S)}``, ``actions``
    ``(L, n_seq, N, a_max)``; ``old_values``, ``old_log_prob``, ``advantages`` and ``returns`` are
    per agent, ``(L, n_seq, N)``; ``memory`` holds the cells' states at each sequence's first step
    ``(n_seq, N, H)``; ``episode_starts`` and ``mask`` (1 on real steps, 0 on padding) ``(L, n_seq)``.
    """

    observations: TensorDict
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    memory: RNNStates
    episode_starts: th.Tensor
    mask: th.Tensor
