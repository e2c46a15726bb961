"""Batched, jitted episodes: one ``vmap`` over worlds, one ``lax.scan`` over time.

Every world has its own cell, terrain noise, TG genotype and (optionally) its own policy
parameters, so a whole MAP-Elites batch or ARS population is a single call.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from eetg_jax import rollout_c  # the MuJoCo C backend (CPU threads)
from eetg_jax.envs.a1 import terrain
from eetg_jax.envs.a1.env import A1Env

# Re-exported: rollout.RolloutResult etc. are the public names (episode.py is below both
# backends, so neither imports the other's module).
from eetg_jax.episode import (  # noqa: F401
    ObserveFn,
    PolicyFn,
    RolloutResult,
    resolve_backend,
    summarize,
)


def _episode(
    env: A1Env,
    num_steps: int,
    policy_fn: PolicyFn | None,
    keep_obs: bool,
    observe: ObserveFn | None,
    genotype: jax.Array,
    task: terrain.EnvTask,
    key: jax.Array,
    cell: jax.Array,
    policy_params: Any,
):
    state = env.reset(genotype, task, key, cell)
    x0 = state.data.qpos[0]

    def body(carry, _):
        s, ret = carry
        action = (
            jnp.zeros(env.action_size) if policy_fn is None else policy_fn(policy_params, s.obs)
        )
        alive = 1.0 - s.done
        obs = s.obs
        s = env.step(s, action)
        out = (obs, alive) if keep_obs else None
        seen = None if observe is None else observe(s)
        return (s, ret + s.reward), (out, s.data.qpos[0], alive, seen)

    (s, ret), (out, xs, alive, seen) = jax.lax.scan(
        body, (state, jnp.float32(0.0)), None, length=num_steps
    )
    res = summarize(env, s, ret, xs, alive, x0, out, keep_obs)
    if observe is None:
        return res
    first = observe(state)
    return res._replace(
        observed=jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, seen)
    )


def make_rollout(
    env: A1Env,
    num_steps: int | None = None,
    policy_fn: PolicyFn | None = None,
    params_axis: Any = None,
    keep_obs: bool = False,
    observe: ObserveFn | None = None,
) -> Callable[..., RolloutResult]:
    """Returns a jitted ``rollout(genotypes, tasks, keys, cells, policy_params)``.

    Args:
      env: the environment.
      num_steps: control steps per episode (default: the config's episode length).
      policy_fn: ``policy_fn(params, obs) -> action``; None runs the open-loop TG.
      params_axis: vmap in_axes of ``policy_params`` (0 = one set per world, None =
        shared, or a pytree of those).
      keep_obs: also return the observations (T, B, obs) and their live mask, e.g. for
        the ARS observation normaliser.
      observe: ``observe(env_state) -> pytree``, applied to the reset state and to the
        state after every control step; the result's ``observed`` stacks it time-major,
        (T + 1, B, ...) (render's qpos per frame, bench's terrain clearances). On the C
        backend the state's ``data`` holds ``qpos`` and ``qvel`` only.

    The returned function takes genotypes (B, 5), tasks (EnvTask of (B,) arrays),
    terrain keys (B,), nominal cells (B,) and policy_params, and returns a
    RolloutResult whose observation axis is time-major.
    """
    num_steps = num_steps or env.config.episode_steps
    if resolve_backend(env.config) == "c":
        return rollout_c.make_rollout(env, num_steps, policy_fn, params_axis, keep_obs, observe)
    ep = functools.partial(_episode, env, num_steps, policy_fn, keep_obs, observe)
    batched = jax.vmap(ep, in_axes=(0, 0, 0, 0, params_axis))

    def rollout(genotypes, tasks, keys, cells, policy_params=None):
        res = batched(genotypes, tasks, keys, cells, policy_params)
        if keep_obs:
            assert res.obs is not None and res.obs_mask is not None  # kept by _episode
            res = res._replace(
                obs=jnp.swapaxes(res.obs, 0, 1), obs_mask=jnp.swapaxes(res.obs_mask, 0, 1)
            )
        if observe is not None:
            res = res._replace(observed=jax.tree.map(lambda a: jnp.swapaxes(a, 0, 1), res.observed))
        return res

    return jax.jit(rollout)


def cell_batch(cells: jax.Array, key: jax.Array, noise: bool):
    """(tasks, terrain keys) for a batch of cells, with parameter noise if asked."""
    k_noise, k_terrain = jax.random.split(key)
    n = cells.shape[0]
    tasks = jax.vmap(lambda c, k: terrain.cell_task(c, k, noise))(
        cells, jax.random.split(k_noise, n)
    )
    return tasks, jax.random.split(k_terrain, n)
