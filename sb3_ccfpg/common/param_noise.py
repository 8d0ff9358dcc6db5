"""Parameter-space noise for the actors while collecting (Plappert et al., ICLR 2018), a departure.

Action noise is drawn afresh at every step and apart from the state, so around a policy that does
not yet head for a goal, the data hold one-step nudges whose effect on the return later steps do
not follow up. Noise on the actor's parameters, drawn once per episode, perturbs the policy
instead: a deviation that depends on the observation and is kept for the whole episode. On
predator-prey, data of such deviations teach a critic the prey's direction where step-wise ones
do not (``benchmarks/critic_fit.py``, behaviours ``obs_linear`` and ``linear_step``).

Each env's episode has its own draw ``z ~ N(0, I)`` over the actor's parameters (every module
that computes the action: the MLP actor; or the GRU and the head after it); the exploring actor
is ``theta + sigma z``. ``sigma`` is adapted at every step so that the RMS distance between the
perturbed and the unperturbed actions stays near the target ``distance`` (Plappert et al.'s
adaptive scheme, with their factor 1.01). The messages stay unperturbed (the encoders read the unperturbed
GRU), and the critics never see the perturbation.
"""

from __future__ import annotations

import numpy as np
import torch as th
from torch import nn
from torch.func import functional_call

#: sigma's factor per step (Plappert et al.'s adoption coefficient)
ADAPTATION = 1.01


class ParameterNoise:
    """Per-env perturbations of the parameters of ``modules``, and their adapted scale.

    :param modules: name -> module perturbed (their parameters are read, never written)
    :param distance: the target RMS distance between perturbed and unperturbed actions
    :param scale: sigma to start from (default: ``distance``)
    :param seed: seed of the generator the perturbations are drawn from (its own: the rest of
        training draws the same numbers with the noise on or off)
    """

    def __init__(
        self, modules: dict[str, nn.Module], distance: float, scale: float | None = None, seed: int | None = None
    ):
        if distance <= 0:
            raise ValueError(f"distance must be > 0, got {distance}")
        self.modules, self.distance = modules, distance
        self.scale = distance if scale is None else scale
        self.generator = th.Generator(device=self._device)
        self.generator.manual_seed(int(np.random.SeedSequence(seed).generate_state(1)[0]))
        #: module -> parameter -> draws ``(n_envs, *shape)``
        self.z: dict[str, dict[str, th.Tensor]] | None = None
        #: the perturbed GRU's hidden state ``(n_envs, N, H)``, where one is perturbed
        self.hidden: th.Tensor | None = None
        self.last_distance = float("nan")

    def redraw(self, n_envs: int, episode_start: np.ndarray | None) -> None:
        """A fresh ``z`` (and hidden state) for every env whose episode begins (all, the first time)."""
        if self.z is None or self.n_envs != n_envs:
            self.z = {m: {p: self._normal(n_envs, q) for p, q in self._params(m).items()} for m in self.modules}
            self.hidden = None
            return
        if episode_start is None:
            return
        restart = np.flatnonzero(np.asarray(episode_start, dtype=bool).reshape(n_envs))
        for m in self.modules:
            for p, q in self._params(m).items():
                self.z[m][p][restart] = self._normal(len(restart), q)
        if self.hidden is not None:
            self.hidden[restart] = 0.0

    @property
    def n_envs(self) -> int:
        return next(iter(next(iter(self.z.values())).values())).shape[0]

    def call(self, name: str, env: int, *args: th.Tensor):
        """Module ``name`` with env ``env``'s perturbed parameters, on ``args``."""
        theta = {p: q.detach() + self.scale * self.z[name][p][env] for p, q in self._params(name).items()}
        with th.no_grad():
            return functional_call(self.modules[name], theta, args)

    def trajectory(self, name: str, inputs: th.Tensor) -> th.Tensor:
        """One step ``inputs`` ``(n_envs, 1, N, in)`` of the perturbed GRU ``name`` from its own
        hidden state (zeros at an episode's start), which it then advances: ``h`` ``(n_envs, N, H)``."""
        steps = [self.call(name, e, inputs[e : e + 1], None if self.hidden is None else self.hidden[e : e + 1])
                 for e in range(inputs.shape[0])]  # fmt: skip
        self.hidden = th.cat([h_last for _, h_last in steps])
        return th.cat([h[:, 0] for h, _ in steps])

    def act(self, inputs: th.Tensor, unperturbed: th.Tensor) -> th.Tensor:
        """The perturbed actor's actions for ``inputs`` ``(n_envs, N, in)``, env by env; ``scale``
        then adapts to their distance from ``unperturbed``, the actions without the noise."""
        actions = th.cat([self.call("actor", e, inputs[e : e + 1]) for e in range(inputs.shape[0])])
        self.adapt(float(th.sqrt(((actions - unperturbed.detach()) ** 2).mean())))
        return actions

    def adapt(self, measured: float) -> None:
        """Scale up while the perturbed actions stay nearer than ``distance``, down otherwise."""
        self.scale = self.scale * ADAPTATION if measured < self.distance else self.scale / ADAPTATION
        self.last_distance = measured

    def _params(self, name: str) -> dict[str, nn.Parameter]:
        return dict(self.modules[name].named_parameters())

    @property
    def _device(self) -> th.device:
        return next(next(iter(self.modules.values())).parameters()).device

    def _normal(self, n: int, like: th.Tensor) -> th.Tensor:
        return th.randn((n, *like.shape), generator=self.generator, device=like.device, dtype=like.dtype)
