"""The residual policy of PMTG / EETG (paper Sec. III-B) as a flat-vector MLP.

The policy reads the normalised observation and outputs 12 foot-position residuals
plus 4 per-leg frequency offsets, in [-1, 1] (the env scales them). ARS perturbs the
flat parameter vector, so ``init`` and ``apply`` work on it directly. The last layer
is zero-initialised: the initial policy outputs exactly zero, i.e. the plain TG.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree


class MLP(nn.Module):
    """tanh MLP with a zero-initialised, tanh-squashed output layer."""

    hidden: Sequence[int]
    action_size: int

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        x = obs
        for width in self.hidden:
            x = nn.tanh(nn.Dense(width)(x))
        out = nn.Dense(self.action_size, kernel_init=nn.initializers.zeros, name="output")(x)
        return nn.tanh(out)


@dataclasses.dataclass(frozen=True)
class PolicyNetwork:
    """A policy on flat parameters.

    Attributes:
      init: key -> flat params [P].
      apply: (flat params [P], normalised obs [..., obs_size]) -> action
        [..., action_size] in [-1, 1].
      num_params: P.
    """

    init: Callable[[jax.Array], jax.Array]
    apply: Callable[[jax.Array, jax.Array], jax.Array]
    num_params: int


def make_policy_network(
    obs_size: int, action_size: int = 16, hidden: Sequence[int] = (64, 64)
) -> PolicyNetwork:
    """Builds the residual policy MLP on flat parameter vectors."""
    module = MLP(hidden=tuple(hidden), action_size=action_size)
    dummy_obs = jnp.zeros((obs_size,), jnp.float32)
    template, unravel = ravel_pytree(module.init(jax.random.key(0), dummy_obs))

    def init(key: jax.Array) -> jax.Array:
        return ravel_pytree(module.init(key, dummy_obs))[0]

    def apply(flat_params: jax.Array, normalized_obs: jax.Array) -> jax.Array:
        # flax types apply's result for the mutable= case too; without it, it is the output.
        return module.apply(unravel(flat_params), normalized_obs)  # pyright: ignore[reportReturnType]

    return PolicyNetwork(init=init, apply=apply, num_params=int(template.size))
