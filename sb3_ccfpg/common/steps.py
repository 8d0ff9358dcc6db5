"""A sampled batch as (episodes E, steps T): the one shape the update's losses take.

Whole episodes (:class:`~sb3_ccfpg.common.buffers.EpisodeBatch`) keep theirs, with the padding
mask; transitions are episodes of one step with no padding. One loss over (E, T) then serves MLP
and recurrent actors alike.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import torch as th

from sb3_ccfpg.common.buffers import EpisodeBatch


class Steps(NamedTuple):
    """``o``, ``o_next`` ``(E, T, N, d)``; ``s``, ``s_next`` ``(E, T, S)``; ``a`` ``(E, T, N, a_max)``;
    ``m_agg`` the aggregated messages stored at collection ``(E, T, N, M)``; ``rewards`` and
    ``terminated`` ``(E, T)``; ``mask`` ``(E, T)``, 1 on real steps, ``None`` where all are.
    ``history``: for recurrent actors, every observation ``(E, T + 1, N, d)`` and the action before
    each ``a_{t-1}`` ``(E, T + 1, N, a_max)``, from which they unroll ``tau_t``; ``None`` otherwise.
    """

    o: th.Tensor
    o_next: th.Tensor
    s: th.Tensor
    s_next: th.Tensor
    a: th.Tensor
    m_agg: th.Tensor
    rewards: th.Tensor
    terminated: th.Tensor
    mask: th.Tensor | None
    history: tuple[th.Tensor, th.Tensor] | None


def steps_of(batch: Any, n_agents: int, obs_dim: int, state_dim: int, action_width: int) -> Steps:
    """The batch a replay buffer sampled, as :class:`Steps`.

    :param batch: an :class:`EpisodeBatch`, or SB3's (dict) replay samples of joint-view transitions
        (with ``aggregated_messages`` where the buffer records them)
    """
    if isinstance(batch, EpisodeBatch):
        return _episodes(batch, n_agents, obs_dim, state_dim, action_width)
    n = batch.actions.shape[0]

    def agents(x: th.Tensor, width: int) -> th.Tensor:
        return x.float().view(n, 1, n_agents, width)

    m_agg = getattr(batch, "aggregated_messages", None)
    return Steps(
        o=agents(batch.observations["obs"], obs_dim),
        o_next=agents(batch.next_observations["obs"], obs_dim),
        s=batch.observations["state"].float().view(n, 1, state_dim),
        s_next=batch.next_observations["state"].float().view(n, 1, state_dim),
        a=agents(batch.actions, action_width),
        m_agg=batch.actions.new_zeros(n, 1, n_agents, 0) if m_agg is None else m_agg.view(n, 1, n_agents, -1),
        rewards=batch.rewards.view(n, 1),
        terminated=batch.dones.view(n, 1),
        mask=None,
        history=None,
    )


def _episodes(batch: EpisodeBatch, n_agents: int, obs_dim: int, state_dim: int, action_width: int) -> Steps:
    n_eps, steps = batch.rewards.shape
    o_all = batch.observations["obs"].view(n_eps, steps + 1, n_agents, obs_dim)
    s_all = batch.observations["state"].view(n_eps, steps + 1, state_dim)
    a = batch.actions.view(n_eps, steps, n_agents, action_width)
    prev = th.cat([a.new_zeros(n_eps, 1, n_agents, action_width), a], dim=1)  # a_{t-1}: what tau_i holds at t
    return Steps(
        o=o_all[:, :-1],
        o_next=o_all[:, 1:],
        s=s_all[:, :-1],
        s_next=s_all[:, 1:],
        a=a,
        m_agg=batch.aggregated_messages.view(n_eps, steps, n_agents, -1),
        rewards=batch.rewards,
        terminated=batch.terminated,
        mask=batch.mask,
        history=(o_all, prev),
    )


def mean_over_steps(x: th.Tensor, mask: th.Tensor | None) -> th.Tensor:
    """The mean of ``x`` ``(E, T)`` over the real steps (all of them where ``mask`` is ``None``)."""
    return x.mean() if mask is None else (x * mask).sum() / mask.sum()
