"""Pieces every algorithm shares: TG scoring, ARS population evaluation, budgets.

All functions here build jittable closures over a fixed env and policy network; the
per-call inputs (genotypes, cells, policy parameters, keys) are arrays.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from eetg_jax import rollout as R
from eetg_jax import terrain
from eetg_jax.env import A1Env
from eetg_jax.es import ars
from eetg_jax.networks import PolicyNetwork, make_policy_network
from eetg_jax.sharding import constrain_population

# Table I of the paper, in episodes: (TG optimisation, policy optimisation).
PAPER_BUDGETS = {
    "eetg": (384_000, 4_608_000),
    "pmtg_enc": (0, 5_280_000),
    "pmtg_ind": (0, 23_040_000),
    "cmaes_pmtg_enc": (384_000, 4_608_000),
    "cmaes_pmtg_ind": (1_280_000, 23_040_000),
    "eetg_itr": (384_000, 4_608_000),
    "eetg_itr_policy": (384_000, 4_608_000),
}


def scaled_budget(algo: str, scale: float) -> tuple[int, int]:
    """Table I budgets times one factor, so ratios between algorithms stay the paper's."""
    if algo not in PAPER_BUDGETS:
        raise ValueError(f"unknown algorithm {algo!r}; allowed: {', '.join(PAPER_BUDGETS)}")
    if not scale > 0:
        raise ValueError(f"--budget-scale must be > 0, got {scale}")
    tg_eps, pol_eps = PAPER_BUDGETS[algo]
    return int(round(tg_eps * scale)), int(round(pol_eps * scale))


def ars_config(num_directions: int) -> ars.ARSConfig:
    """The ARS settings every algorithm shares (only the population size varies), so
    Table I compares TG priors, not ARS tuning: top half of the directions, step 0.005,
    noise 0.005 (docs/choices.md: noise 0.03 wrecks the MLP's gait)."""
    return ars.ARSConfig(num_directions=num_directions, top_directions=max(1, num_directions // 2),
                         step_size=0.005, noise_std=0.005)


SMALL_ARS = ars_config(16)  # CPU presets, one policy
PAPER_ARS = ars_config(4096)  # 8192 rollouts per iteration: the width an H100 needs
SMALL_IND_ARS = ars_config(2)  # per cell (x 80 cells) in the Ind. baselines
PAPER_IND_ARS = ars_config(32)


@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """The residual policy: an MLP on normalised observations (flat parameters)."""

    hidden: tuple[int, ...] = (64, 64)

    def network(self, env: A1Env) -> PolicyNetwork:
        return make_policy_network(env.observation_size, env.action_size, self.hidden)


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
    (sharding.population_sharding) the B worlds are spread over its devices.
    """
    ro = R.make_rollout(env, num_steps)

    def scoring_fn(key, genotypes, cells):
        tasks, keys = R.cell_batch(cells, key, noise)
        res = ro(*constrain_population((genotypes, tasks, keys, cells), mesh))
        fitness = jnp.where(res.nan, jnp.nan, res.ret)
        return fitness, {"distance_x": res.distance_x, "fell": res.fell.astype(jnp.float32)}

    return scoring_fn


def make_policy_scoring_fn(env: A1Env, net: PolicyNetwork, num_steps: int | None = None, noise: bool = False,
                           mesh=None):
    """Like make_tg_scoring_fn, but the TGs run under a fixed policy (EETG Itr.+Policy).

    Returns ``scoring_fn(key, genotypes, cells, policy_params=(flat, normalizer))``; with
    a mesh the worlds are spread over its devices (the policy is replicated).
    """
    ro = R.make_rollout(env, num_steps, policy_fn(net), params_axis=(None, None))

    def scoring_fn(key, genotypes, cells, policy_params):
        tasks, keys = R.cell_batch(cells, key, noise)
        res = ro(*constrain_population((genotypes, tasks, keys, cells), mesh), policy_params)
        return jnp.where(res.nan, jnp.nan, res.ret), {"distance_x": res.distance_x}

    return scoring_fn


def make_ars_evaluate_fn(env: A1Env, net: PolicyNetwork, num_steps: int | None = None, noise: bool = True,
                         mesh=None):
    """ARS population evaluation over cells with their TGs.

    Returns ``evaluate(key, params_batch [2N, P], normalizer, cells [N], genotypes
    [N, 5]) -> (returns [2N], obs [T, 2N, obs], mask [T, 2N])``: direction i's + and -
    rollouts (rows i and i + N) share cell, TG, parameter noise and terrain key.
    NaN rollouts return NaN (ARS drops the direction). With a mesh the 2N rollouts are
    spread over its devices.
    """
    ro = R.make_rollout(env, num_steps, policy_fn(net), params_axis=(0, None), keep_obs=True)

    def evaluate(key, params_batch, normalizer, cells, genotypes):
        tasks, keys = R.cell_batch(cells, key, noise)
        tile = lambda a: jnp.concatenate([a, a], axis=0)
        batch = constrain_population((tile(genotypes), jax.tree.map(tile, tasks), tile(keys), tile(cells), params_batch), mesh)
        res = ro(*batch[:4], (batch[4], normalizer))
        return jnp.where(res.nan, jnp.nan, res.ret), res.obs, res.obs_mask

    return evaluate


def sample_cells(key, filled: jax.Array, n: int) -> jax.Array:
    """n cells drawn uniformly among the filled ones (all cells if none is filled)."""
    p = jnp.where(jnp.any(filled), filled.astype(jnp.float32), 1.0)
    return jax.random.choice(key, terrain.NUM_CELLS, (n,), p=p / p.sum()).astype(jnp.int32)
