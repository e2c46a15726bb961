"""PMTG baselines (paper Sec. IV-A, Table I): a residual policy trained with ARS on top
of one fixed, pre-defined TG (Iscen et al. 2018).

* PMTG (Enc.): one TG and one policy for all 80 cells; the policy also observes the
  one-hot (type, variant) of its cell (``EnvConfig(env_encoding=True)``). Each ARS
  direction runs in a uniformly drawn cell with one cell width of parameter noise.
* PMTG (Ind.): the same TG, one independent ARS per cell; the 80 ARS states are
  vmapped, so one iteration rolls out 80 x 2N episodes in one call. The policy budget
  is split equally over the cells.

With ``num_devices > 1`` the ARS rollouts are spread over local devices (Enc.: the 2N
of an iteration; Ind.: the 80 x 2N, whole cells per device where the count allows).

The policy stage (``build_policy``, ``policy_phase``, ``deploy_policy``) is shared with
CMAES-PMTG, which only changes where the TG(s) come from.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from eetg_jax import qd, sharding, terrain, tg
from eetg_jax.algorithms import common, eetg
from eetg_jax.config import EnvConfig
from eetg_jax.env import A1Env
from eetg_jax.es import ars
from eetg_jax.evaluation import Deployment
from eetg_jax.networks import PolicyNetwork
from eetg_jax.run_io import Phase

# Forward-swinging trot; the best open-loop trot of docs/open_loop_tgs.md at our PD gains.
FIXED_TG = "swing=0.08,turn=0,lift=0.05,y=0,gait=trot"
NUM_CELLS = terrain.NUM_CELLS


@dataclasses.dataclass(frozen=True)
class PMTGConfig:
    """A PMTG run; saved as config.json. Budgets in episodes (tg_episodes is always 0).

    With ``independent`` the ARS settings are per cell: one iteration costs
    ``80 * 2 * num_directions`` episodes.
    """

    env: EnvConfig = EnvConfig(episode_seconds=2.0, env_encoding=True)
    ars: ars.ARSConfig = common.SMALL_ARS
    policy: common.PolicySpec = common.PolicySpec()
    tg: str = FIXED_TG
    independent: bool = False
    tg_episodes: int = 0
    policy_episodes: int = 1_056
    ars_chunk: int = 4
    ars_noise: bool = True
    num_devices: int = 1  # > 1: ARS rollouts and the evaluation spread over local devices
    eval_replications: int = 2
    eval_batch: int = 160
    seed: int = 0

    def ars_plan(self) -> tuple[int, int]:
        """(chunks, iterations per chunk) of ARS inside the policy budget."""
        per_iteration = 2 * self.ars.num_directions * (NUM_CELLS if self.independent else 1)
        return eetg.chunk_plan(self.policy_episodes // per_iteration, self.ars_chunk)


# ARS settings shared with EETG (common.ars_config); per-cell N=2, b=1 in small Ind.
# (one iteration = 320 episodes over the grid).
SMALL_IND_ARS, PAPER_IND_ARS, PAPER_ARS = common.SMALL_IND_ARS, common.PAPER_IND_ARS, common.PAPER_ARS


def presets(independent: bool) -> dict[str, PMTGConfig]:
    """``small`` (CPU) and ``paper`` (GPU) configurations of PMTG (Enc.) or (Ind.)."""
    small = PMTGConfig(env=EnvConfig(episode_seconds=2.0, env_encoding=not independent), independent=independent,
                       ars=SMALL_IND_ARS if independent else PMTGConfig.ars)
    paper = dataclasses.replace(
        small, env=EnvConfig(episode_seconds=5.0, env_encoding=not independent),
        ars=PAPER_IND_ARS if independent else PAPER_ARS, ars_chunk=25, eval_replications=20, eval_batch=1600,
        policy_episodes=common.PAPER_BUDGETS["pmtg_ind" if independent else "pmtg_enc"][1])
    return {"small": small, "paper": paper}


@dataclasses.dataclass
class PolicyPieces:
    """Jitted policy-stage pieces of one configuration."""

    env: A1Env
    net: PolicyNetwork
    evaluate_fn: Any
    ars_chunk: Any


def full_repertoire(genotype: jax.Array) -> qd.Repertoire:
    """Every cell filled with one TG: eetg.ars_iteration then draws cells uniformly."""
    g = jnp.broadcast_to(jnp.asarray(genotype, jnp.float32), (NUM_CELLS, tg.GENOTYPE_SIZE))
    return qd.Repertoire(genotypes=g, fitnesses=jnp.zeros(NUM_CELLS), filled=jnp.ones(NUM_CELLS, bool))


def ind_ars_iteration(key, states: ars.ARSState, genotypes: jax.Array, evaluate_fn, config: ars.ARSConfig):
    """One ARS iteration of all 80 per-cell ARS at once (vmapped over cells).

    Args:
      states: ARSState with a leading [80] axis.
      genotypes: [80, 5], cell c's TG.

    Returns:
      (states, metrics averaged over cells; evaluations summed).
    """
    n = config.num_directions

    def one(k, state, cell, genotype):
        cells = jnp.full((n,), cell, jnp.int32)
        genos = jnp.broadcast_to(genotype, (n, tg.GENOTYPE_SIZE))
        ev = lambda kk, p, norm: evaluate_fn(kk, p, norm, cells, genos)
        return ars.ars_step(k, state, ev, config)

    cells = jnp.arange(NUM_CELLS, dtype=jnp.int32)
    # Cells onto the mesh's "cells" axis (if evaluate_fn has a mesh; else a no-op).
    states, m = jax.vmap(one, spmd_axis_name=sharding.CELLS)(jax.random.split(key, NUM_CELLS), states, cells,
                                                            genotypes)
    metrics = {k: jnp.nanmean(v.astype(jnp.float32)) for k, v in m.items()}
    metrics.update(max_return=jnp.max(m["max_return"]), evaluations=jnp.sum(m["evaluations"]))
    return states, metrics


def ind_ars_scan(key, states, genotypes, evaluate_fn, config, num_steps: int):
    """num_steps ind_ars_iterations in one lax.scan; returns (states, last metrics)."""

    def body(s, k):
        return ind_ars_iteration(k, s, genotypes, evaluate_fn, config)

    states, metrics = jax.lax.scan(body, states, jax.random.split(key, num_steps))
    last = jax.tree.map(lambda a: a[-1], metrics)
    last["evaluations"] = jnp.sum(metrics["evaluations"])
    return states, last


def _enc_chunk(key, state, genotype, evaluate_fn, config, num_steps):
    return eetg.ars_scan(key, state, full_repertoire(genotype), evaluate_fn, config, num_steps)


def device_mesh(cfg, tg_sizes: dict[str, int] | None = None):
    """The rollout mesh over ``cfg.num_devices`` devices (None for one): it must divide
    the ARS batch and ``tg_sizes`` (the TG stage's batches, CMAES-PMTG)."""
    rollouts = 2 * cfg.ars.num_directions
    if cfg.independent:
        sizes = {f"{NUM_CELLS} cells x 2 x ars.num_directions": NUM_CELLS * rollouts}
    else:
        sizes = {"2 x ars.num_directions": rollouts}
    return sharding.device_mesh(cfg.num_devices, {**sizes, **(tg_sizes or {})},
                                cells=NUM_CELLS if cfg.independent else 1)


def build_policy(cfg, mesh=None) -> PolicyPieces:
    """Env, network and the jitted ARS chunk of the policy stage (Enc. or Ind.), its
    rollouts spread over ``mesh`` (device_mesh) if given."""
    env = A1Env(cfg.env)
    net = cfg.policy.network(env)
    evaluate_fn = common.make_ars_evaluate_fn(env, net, noise=cfg.ars_noise, mesh=mesh)
    scan = ind_ars_scan if cfg.independent else _enc_chunk
    chunk = jax.jit(functools.partial(scan, evaluate_fn=evaluate_fn, config=cfg.ars, num_steps=cfg.ars_plan()[1]))
    return PolicyPieces(env, net, evaluate_fn, chunk)


def _stack(tree, n: int = NUM_CELLS):
    return jax.tree.map(lambda a: jnp.broadcast_to(a, (n,) + jnp.shape(a)), tree)


def initial_ars(cfg, pieces: PolicyPieces) -> ars.ARSState:
    """ARS state template: one state, or 80 stacked (Ind.)."""
    state = ars.ars_init(jax.random.key(0), pieces.env.observation_size, pieces.net.num_params, cfg.ars,
                         init_params=jnp.zeros(pieces.net.num_params))
    return _stack(state) if cfg.independent else state


def policy_phase(cfg, pieces: PolicyPieces, tg_of: Callable[[dict], jax.Array]) -> Phase:
    """The ARS phase; its start sets carry["tg"] = tg_of(carry) ([5], or [80, 5] Ind.)."""
    obs_size, num_params = pieces.env.observation_size, pieces.net.num_params

    def start(key, carry):
        if cfg.independent:
            init = jax.vmap(pieces.net.init)(jax.random.split(key, NUM_CELLS))
            state = jax.vmap(lambda p: ars.ars_init(key, obs_size, num_params, cfg.ars, init_params=p))(init)
        else:
            state = ars.ars_init(key, obs_size, num_params, cfg.ars, init_params=pieces.net.init(key))
        return {**carry, "tg": tg_of(carry), "ars": state}

    def chunk(key, carry):
        state, m = pieces.ars_chunk(key, carry["ars"], carry["tg"])
        return {**carry, "ars": state}, m

    n, k = cfg.ars_plan()
    per_iteration = 2 * cfg.ars.num_directions * (NUM_CELLS if cfg.independent else 1)
    return Phase("ars", n, start, chunk, k * per_iteration)


def packed_network(net: PolicyNetwork, obs_size: int) -> PolicyNetwork:
    """A network whose flat parameters are [theta, obs mean, obs std]: lets Deployment
    (one shared normaliser) run per-cell policies with per-cell normalisers, given the
    identity normaliser."""
    p = net.num_params

    def apply(flat, obs):
        theta, mean, std = flat[:p], flat[p:p + obs_size], flat[p + obs_size:]
        return net.apply(theta, (obs - mean) / std)

    return PolicyNetwork(init=net.init, apply=apply, num_params=p + 2 * obs_size)


def deploy_policy(cfg, pieces: PolicyPieces, carry: dict, replications: int) -> np.ndarray:
    """The paper's protocol on the final TG(s) and policy(ies): returns [80, R]."""
    genotypes = jnp.broadcast_to(carry["tg"], (NUM_CELLS, tg.GENOTYPE_SIZE))
    key = jax.random.key(cfg.seed + 10_000)
    state = carry["ars"]
    if not cfg.independent:
        dep = Deployment(pieces.env, pieces.net, replications=replications, batch_size=cfg.eval_batch,
                         num_devices=cfg.num_devices)
        return dep.evaluate(key, genotypes, (state.policy_params, state.normalizer))
    obs_size = pieces.env.observation_size
    net = packed_network(pieces.net, obs_size)
    flat = jnp.concatenate([state.policy_params, state.normalizer.mean, state.normalizer.std], axis=1)
    identity = jax.tree.map(lambda a: a[0], state.normalizer)
    identity = identity.replace(mean=jnp.zeros(obs_size), std=jnp.ones(obs_size))
    dep = Deployment(pieces.env, net, replications=replications, batch_size=cfg.eval_batch,
                     num_devices=cfg.num_devices)
    return dep.evaluate(key, genotypes, (flat, identity), per_cell=True)


# ------------------------------------------------------------------ the algorithm
def build(cfg: PMTGConfig) -> PolicyPieces:
    return build_policy(cfg, device_mesh(cfg))


def fixed_tg(cfg: PMTGConfig) -> jax.Array:
    g = jnp.asarray(tg.parse_tg(cfg.tg))
    return _stack(g) if cfg.independent else g


def initial_carry(cfg: PMTGConfig, pieces: PolicyPieces) -> dict:
    return {"tg": fixed_tg(cfg), "ars": initial_ars(cfg, pieces)}


def make_phases(cfg: PMTGConfig, pieces: PolicyPieces) -> list[Phase]:
    return [policy_phase(cfg, pieces, lambda carry: fixed_tg(cfg))]


def deploy(cfg: PMTGConfig, pieces: PolicyPieces, carry: dict, replications: int) -> np.ndarray:
    return deploy_policy(cfg, pieces, carry, replications)
