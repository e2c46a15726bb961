"""Scoring and evaluation factories every algorithm shares (below the algorithms).

Each ``make_*_fn`` builds a jittable closure over a fixed env (and policy network);
the per-call inputs (genotypes, cells, policy parameters, keys) are arrays. A failed
simulation scores NaN (rollout.RolloutResult.ret): never inserted into a grid, dropped by
ARS, worst for CMA-ES.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from eetg_jax import rollout as R
from eetg_jax.envs.a1.env import A1Env
from eetg_jax.es import ars
from eetg_jax.networks import PolicyNetwork
from eetg_jax.sharding import constrain_population, per_device_rollout


def _on_mesh(env: A1Env, ro, mesh, params_axis=None):
    """``(ro, constrain)``: on the MuJoCo C backend with a mesh, ro as one shard_map (each
    process simulates its own worlds on its cores) and no constraint; else ro and
    constrain_population (MJX: the SPMD partitioner splits the batch)."""
    if mesh is not None and R.resolve_backend(env.config) == "c":
        return per_device_rollout(ro, mesh, params_axis), lambda tree, mesh: tree
    return ro, constrain_population


def policy_fn(net: PolicyNetwork):
    """policy_fn((flat_params, normalizer), obs) for rollout.make_rollout."""

    def fn(params, obs):
        flat, normalizer = params
        return net.apply(flat, ars.normalize_obs(obs, normalizer))

    return fn


def make_tg_scoring_fn(env: A1Env, num_steps: int | None = None, noise: bool = False, mesh=None):
    """MAP-Elites scoring: each genotype rolled out open loop in its target cell.

    Returns ``scoring_fn(key, genotypes [B, 5], cells [B]) -> (fitness [B], extras)``
    with NaN fitness for a simulation that produced NaN (never inserted). With a mesh
    (sharding.device_mesh) the B worlds are spread over its devices.
    """
    ro, constrain = _on_mesh(env, R.make_rollout(env, num_steps), mesh)

    def scoring_fn(key, genotypes, cells):
        tasks, keys = R.cell_batch(cells, key, noise)
        res = ro(*constrain((genotypes, tasks, keys, cells), mesh))
        return res.ret, {
            "distance_x": res.distance_x,
            "fell": res.fell.astype(jnp.float32),
        }

    return scoring_fn


def make_policy_scoring_fn(
    env: A1Env, net: PolicyNetwork, num_steps: int | None = None, noise: bool = False, mesh=None
):
    """Like make_tg_scoring_fn, but the TGs run under a fixed policy (EETG Itr.+Policy).

    Returns ``scoring_fn(key, genotypes, cells, policy_params=(flat, normalizer))``; with
    a mesh the worlds are spread over its devices (the policy is replicated).
    """
    axis = (None, None)
    ro, constrain = _on_mesh(env, R.make_rollout(env, num_steps, policy_fn(net), axis), mesh, axis)

    def scoring_fn(key, genotypes, cells, policy_params):
        tasks, keys = R.cell_batch(cells, key, noise)
        res = ro(*constrain((genotypes, tasks, keys, cells), mesh), policy_params)
        return res.ret, {"distance_x": res.distance_x}

    return scoring_fn


def make_ars_evaluate_fn(
    env: A1Env, net: PolicyNetwork, num_steps: int | None = None, noise: bool = True, mesh=None
):
    """ARS population evaluation over cells with their TGs.

    Returns ``evaluate(key, params_batch [2N, P], normalizer, cells [N], genotypes
    [N, 5]) -> (returns [2N], obs [T, 2N, obs], mask [T, 2N])``: direction i's + and -
    rollouts (rows i and i + N) share cell, TG, parameter noise and terrain key.
    NaN rollouts return NaN (ARS drops the direction). With a mesh the 2N rollouts are
    spread over its devices.
    """
    axis = (0, None)
    ro = R.make_rollout(env, num_steps, policy_fn(net), params_axis=axis, keep_obs=True)
    ro, constrain = _on_mesh(env, ro, mesh, axis)

    def evaluate(key, params_batch, normalizer, cells, genotypes):
        tasks, keys = R.cell_batch(cells, key, noise)

        def tile(a):
            return jnp.concatenate([a, a], axis=0)

        batch = constrain(
            (tile(genotypes), jax.tree.map(tile, tasks), tile(keys), tile(cells), params_batch),
            mesh,
        )
        res = ro(*batch[:4], (batch[4], normalizer))
        return res.ret, res.obs, res.obs_mask

    return evaluate
