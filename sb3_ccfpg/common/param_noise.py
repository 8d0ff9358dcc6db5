"""Parameter-space noise for the actors while collecting (Plappert et al., ICLR 2018), a departure.

Action noise is drawn afresh at every step and apart from the state, so around a policy that does
not yet head for a goal, the data hold one-step nudges whose effect on the return later steps do
not follow up. Noise on the actor's parameters, drawn once per episode, perturbs the policy
instead: a deviation that depends on the observation and is kept for the whole episode (on
predator-prey, a heading relative to the prey that is random from episode to episode,
``benchmarks/critic_fit.py --noise linear``).

Each env's episode has its own draw ``z ~ N(0, I)`` over the actor's parameters; the exploring
actor is ``theta + sigma z``. ``sigma`` is adapted at every step so that the RMS distance between
the perturbed and the unperturbed actions stays near the target ``distance`` (the paper's adaptive
scheme, with its factor 1.01). Only the actor is perturbed: the encoders and the aggregator send
the messages they would send, and the critics never see the perturbation.
"""

from __future__ import annotations

import numpy as np
import torch as th
from torch import nn
from torch.func import functional_call, vmap

#: sigma's factor per step (Plappert et al.'s adoption coefficient)
ADAPTATION = 1.01


class ParameterNoise:
    """Per-env perturbations of ``actor``'s parameters, and their adapted scale.

    :param actor: the module perturbed (its parameters are read, never written)
    :param distance: the target RMS distance between perturbed and unperturbed actions
    :param scale: sigma to start from (default: ``distance``)
    :param seed: seed of the generator the perturbations are drawn from (its own: the rest of
        training draws the same numbers with the noise on or off)
    """

    def __init__(self, actor: nn.Module, distance: float, scale: float | None = None, seed: int | None = None):
        if distance <= 0:
            raise ValueError(f"distance must be > 0, got {distance}")
        self.actor, self.distance = actor, distance
        self.scale = distance if scale is None else scale
        device = next(actor.parameters()).device
        self.generator = th.Generator(device=device)
        self.generator.manual_seed(int(np.random.SeedSequence(seed).generate_state(1)[0]))
        self.z: dict[str, th.Tensor] | None = None  # name -> (n_envs, *shape)

    def redraw(self, n_envs: int, episode_start: np.ndarray | None) -> None:
        """A fresh ``z`` for every env whose episode begins (all of them the first time)."""
        params = dict(self.actor.named_parameters())
        if self.z is None or next(iter(self.z.values())).shape[0] != n_envs:
            self.z = {name: self._normal((n_envs, *p.shape), p) for name, p in params.items()}
            return
        if episode_start is None:
            return
        restart = th.as_tensor(np.asarray(episode_start, dtype=bool).reshape(n_envs), device=self._device)
        if restart.any():
            for name, p in params.items():
                z = self.z[name]
                z[restart] = self._normal((int(restart.sum()), *p.shape), p)

    def act(self, inputs: th.Tensor) -> th.Tensor:
        """The perturbed actors' actions for ``inputs`` ``(n_envs, N, in)``, env ``e`` with
        ``theta + scale * z[e]``; then ``scale`` adapts to their distance from the unperturbed."""
        assert self.z is not None, "redraw() first"
        params = {name: p.detach() for name, p in self.actor.named_parameters()}
        perturbed = {name: p + self.scale * self.z[name] for name, p in params.items()}
        buffers = dict(self.actor.named_buffers())

        def one_env(theta: dict[str, th.Tensor], x: th.Tensor) -> th.Tensor:
            return functional_call(self.actor, (theta, buffers), (x[None],))[0]

        with th.no_grad():
            actions = vmap(one_env)(perturbed, inputs)
            clean = self.actor(inputs)
        self.adapt(float(th.sqrt(((actions - clean) ** 2).mean())))
        return actions

    def adapt(self, measured: float) -> None:
        """Scale up while the perturbed actions stay nearer than ``distance``, down otherwise."""
        self.scale = self.scale * ADAPTATION if measured < self.distance else self.scale / ADAPTATION
        self.last_distance = measured

    @property
    def _device(self) -> th.device:
        return next(self.actor.parameters()).device

    def _normal(self, shape: tuple[int, ...], like: th.Tensor) -> th.Tensor:
        return th.randn(shape, generator=self.generator, device=like.device, dtype=like.dtype)
