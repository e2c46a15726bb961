"""Deployment: the learnt TGs (and policies) in all 80 cells by the paper's protocol
(evaluation.Deployment): one shared policy (``deploy_shared``, ``deploy_grid``), one policy
per cell (``deploy_per_cell``), and a one-TG run's (``deploy_tg_run``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from eetg_jax import qd, tg
from eetg_jax.algorithms.planning import NUM_CELLS
from eetg_jax.algorithms.policy_stages import Policy, policy_of
from eetg_jax.envs.a1.env import A1Env
from eetg_jax.es import ars
from eetg_jax.evaluation import Deployment, fill_empty
from eetg_jax.networks import PolicyNetwork

DEPLOY_SEED_OFFSET = 10_000  # deployment key: key(seed + this), apart from training keys


def deploy_shared(
    env: A1Env,
    net: PolicyNetwork,
    genotypes,
    policy: Policy | None,
    replications: int,
    batch_size: int,
    num_devices: int,
    seed: int,
    extras: bool = False,
):
    """Each cell's TG (genotypes [80, 5]) with the one policy, or (policy None) the TGs
    alone: returns [80, R] (``extras``: Deployment.evaluate's dict)."""
    dep = Deployment(
        env, net, replications=replications, batch_size=batch_size, num_devices=num_devices
    )
    return dep.evaluate(jax.random.key(seed + DEPLOY_SEED_OFFSET), genotypes, policy, extras=extras)


def deploy_grid(
    env,
    net,
    repertoire: qd.Repertoire,
    policy: Policy | None,
    replications,
    batch_size,
    num_devices,
    seed,
    extras: bool = False,
):
    """Each cell's elite TG (empty cells: best elite of the type) with the policy, or
    the elite TGs alone."""
    genotypes = fill_empty(np.asarray(repertoire.genotypes), np.asarray(repertoire.fitnesses))
    return deploy_shared(
        env, net, genotypes, policy, replications, batch_size, num_devices, seed, extras
    )


def packed_network(net: PolicyNetwork, obs_size: int) -> PolicyNetwork:
    """A network whose flat parameters are [theta, obs mean, obs std]: lets Deployment
    (one shared normaliser) run per-cell policies with per-cell normalisers, given the
    identity normaliser."""
    p = net.num_params

    def apply(flat, obs):
        theta, mean, std = flat[:p], flat[p : p + obs_size], flat[p + obs_size :]
        return net.apply(theta, (obs - mean) / std)

    return PolicyNetwork(init=net.init, apply=apply, num_params=p + 2 * obs_size)


def deploy_per_cell(
    env: A1Env,
    net: PolicyNetwork,
    genotypes,
    states: ars.ARSState,
    replications: int,
    batch_size: int,
    num_devices: int,
    seed: int,
    extras: bool = False,
):
    """Cell c's TG with cell c's policy and normaliser (states stacked [80]): [80, R]."""
    obs_size = env.observation_size
    dep = Deployment(
        env,
        packed_network(net, obs_size),
        replications=replications,
        batch_size=batch_size,
        num_devices=num_devices,
    )
    return dep.evaluate(
        jax.random.key(seed + DEPLOY_SEED_OFFSET),
        genotypes,
        packed_params(states, obs_size),
        per_cell=True,
        extras=extras,
    )


def packed_params(states: ars.ARSState, obs_size: int):
    """Per-cell ARS states (stacked [80]) as ``packed_network``'s parameters:
    ``(flat [80, P + 2 obs], identity normaliser)``."""
    # brax types the normaliser's statistics as any nest of arrays; here they are arrays.
    flat = jnp.concatenate(
        [states.policy_params, states.normalizer.mean, states.normalizer.std],  # pyright: ignore[reportArgumentType]
        axis=1,
    )
    identity = jax.tree.map(lambda a: a[0], states.normalizer)
    identity = identity.replace(mean=jnp.zeros(obs_size), std=jnp.ones(obs_size))
    return flat, identity


def deploy_tgs(
    env: A1Env,
    net: PolicyNetwork,
    state,
    independent: bool,
    replications: int,
    batch_size: int,
    num_devices: int,
    seed: int,
    extras: bool = False,
):
    """The TG(s) of ``state.tg`` ([5], or [80, 5] Ind.) with the policy (policies) of
    ``state.ars``: returns [80, R]."""
    genotypes = jnp.broadcast_to(state.tg, (NUM_CELLS, tg.GENOTYPE_SIZE))
    args = (replications, batch_size, num_devices, seed, extras)
    if independent:
        return deploy_per_cell(env, net, genotypes, state.ars, *args)
    return deploy_shared(env, net, genotypes, policy_of(state), *args)


def deploy_tg_run(config, pieces, state, replications: int, extras: bool = False):
    """A one-TG run's deployment (PMTG, CMAES-PMTG; Enc. or Ind.): the learnt TG(s) with
    the learnt policy (policies), by the config's evaluation settings: returns [80, R]."""
    return deploy_tgs(
        pieces.env,
        pieces.policy.net,
        state,
        config.independent,
        replications,
        config.eval_batch,
        config.num_devices,
        config.seed,
        extras,
    )
