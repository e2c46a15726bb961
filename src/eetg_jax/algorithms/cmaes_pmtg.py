"""CMAES-PMTG baselines (paper Sec. IV-A, Table I): first learn the TG with CMA-ES
(Hansen et al. 2003; evosax 0.3.2), then train the residual policy on it with ARS.

* CMAES-PMTG (Enc.): one CMA-ES over the 5-gene TG; a candidate's fitness is its mean
  open-loop return over ``cells_per_candidate`` uniformly drawn cells. Then one Enc.
  policy (the cell's one-hot in the observation) as in PMTG (Enc.).
* CMAES-PMTG (Ind.): one CMA-ES per cell (80, vmapped), each candidate scored once in
  its cell; then one policy per cell with that cell's TG, as in PMTG (Ind.).

CMA-ES searches the normalised space u in [0, 1]^5; ``decode`` clips u and maps it onto
the TG ranges. evosax minimises, so ``negated_fitness`` turns returns into its fitness,
once. TG evaluations use the cells' nominal parameters, like MAP-Elites in EETG.

With ``num_devices > 1`` a generation's TG rollouts (Enc.: population x cells per
candidate; Ind.: the flattened 80 cells x population) and the ARS phase that follows
are spread over local devices.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from evosax.algorithms import CMA_ES

from eetg_jax import sharding, terrain, tg
from eetg_jax.algorithms import common, eetg, pmtg
from eetg_jax.config import EnvConfig
from eetg_jax.es import ars
from eetg_jax.run_io import Phase

NUM_CELLS = terrain.NUM_CELLS
_LOW = np.asarray(tg.TG_LOW)
_SPAN = np.asarray(tg.TG_HIGH) - _LOW


@dataclasses.dataclass(frozen=True)
class CMAConfig:
    """CMA-ES settings.

    Attributes:
      population_size: candidates per generation (per cell for Ind.).
      cells_per_candidate: Enc. only: uniformly drawn cells averaged per candidate
        (Ind. scores each candidate once in its own cell).
      std_init: initial step size in the normalised [0, 1]^5 space.
    """

    population_size: int = 4
    cells_per_candidate: int = 4
    std_init: float = 0.3


@dataclasses.dataclass(frozen=True)
class CMAESPMTGConfig:
    """A CMAES-PMTG run; saved as config.json. Budgets in episodes."""

    env: EnvConfig = EnvConfig(episode_seconds=2.0, env_encoding=True)
    cma: CMAConfig = CMAConfig()
    ars: ars.ARSConfig = common.SMALL_ARS
    policy: common.PolicySpec = common.PolicySpec()
    independent: bool = False
    tg_episodes: int = 77
    policy_episodes: int = 922
    cma_chunk: int = 4
    ars_chunk: int = 4
    ars_noise: bool = True
    num_devices: int = 1  # > 1: TG and ARS rollouts and the evaluation spread over local devices
    eval_replications: int = 2
    eval_batch: int = 160
    seed: int = 0

    def generation_episodes(self) -> int:
        if self.independent:
            return NUM_CELLS * self.cma.population_size
        return self.cma.population_size * self.cma.cells_per_candidate

    def cma_plan(self) -> tuple[int, int]:
        """(chunks, generations per chunk) of CMA-ES inside the TG budget."""
        return eetg.chunk_plan(self.tg_episodes // self.generation_episodes(), self.cma_chunk)

    def ars_plan(self) -> tuple[int, int]:
        return pmtg.PMTGConfig.ars_plan(self)  # same rule as PMTG


def presets(independent: bool) -> dict[str, CMAESPMTGConfig]:
    """``small`` and ``paper`` configurations of CMAES-PMTG (Enc.) or (Ind.).

    Small Ind. uses 3 candidates per cell (240 episodes a generation) so that the
    default small budget (256 TG episodes) holds one generation.
    """
    name = "cmaes_pmtg_ind" if independent else "cmaes_pmtg_enc"
    small = CMAESPMTGConfig(
        env=EnvConfig(episode_seconds=2.0, env_encoding=not independent), independent=independent,
        cma=CMAConfig(population_size=3 if independent else 4, cells_per_candidate=4),
        ars=pmtg.SMALL_IND_ARS if independent else CMAESPMTGConfig.ars)
    tg_eps, pol_eps = common.PAPER_BUDGETS[name]
    paper = dataclasses.replace(
        small, env=EnvConfig(episode_seconds=5.0, env_encoding=not independent),
        cma=CMAConfig(population_size=16 if independent else 32, cells_per_candidate=40),
        ars=pmtg.PAPER_IND_ARS if independent else pmtg.PAPER_ARS, tg_episodes=tg_eps, policy_episodes=pol_eps,
        cma_chunk=25, ars_chunk=25, eval_replications=20, eval_batch=1600)
    return {"small": small, "paper": paper}


# ------------------------------------------------------------------ CMA-ES adapter
def decode(u: jax.Array) -> jax.Array:
    """Normalised genotypes (..., 5) -> TG genotypes, clipped to the TG ranges."""
    return tg.clip_genotype(jnp.asarray(_LOW) + jnp.clip(u, 0.0, 1.0) * jnp.asarray(_SPAN))


def negated_fitness(returns: jax.Array) -> jax.Array:
    """evosax minimises: fitness = -return; a NaN return becomes +inf (worst)."""
    return jnp.where(jnp.isfinite(returns), -returns, jnp.inf)


def make_cma(config: CMAConfig):
    """(strategy, params) of a CMA-ES over u in [0, 1]^5, started at the centre."""
    es = CMA_ES(population_size=config.population_size, solution=jnp.zeros(tg.GENOTYPE_SIZE))
    params = es.default_params.replace(std_init=jnp.asarray(config.std_init, jnp.float32))
    return es, params


def cma_init(key, es, params):
    return es.init(key, jnp.full((tg.GENOTYPE_SIZE,), 0.5), params)


def cma_step(key, state, es, params, returns_fn):
    """One generation; ``returns_fn(key, genotypes [pop, 5]) -> returns [pop]``
    (maximised). Returns (state, metrics)."""
    k_ask, k_eval, k_tell = jax.random.split(key, 3)
    u, state = es.ask(k_ask, state, params)
    returns = returns_fn(k_eval, decode(u))
    state, _ = es.tell(k_tell, u, negated_fitness(returns), state, params)
    finite = jnp.isfinite(returns)
    return state, {"mean_return": jnp.sum(jnp.where(finite, returns, 0.0)) / jnp.maximum(jnp.sum(finite), 1),
                   "max_return": jnp.max(jnp.where(finite, returns, -jnp.inf)),
                   "std": state.std}


def cma_genotype(state) -> jax.Array:
    """The TG of a CMA-ES state: its decoded mean."""
    return decode(state.mean)


# ------------------------------------------------------------------ TG stage
def _enc_returns_fn(scoring_fn, config: CMAConfig):
    def returns_fn(key, genotypes):
        k_cells, k_score = jax.random.split(key)
        m = config.cells_per_candidate
        cells = jax.random.randint(k_cells, (genotypes.shape[0] * m,), 0, NUM_CELLS)
        fitness, _ = scoring_fn(k_score, jnp.repeat(genotypes, m, axis=0), cells)
        return jnp.mean(fitness.reshape(-1, m), axis=1)  # NaN if any rollout failed

    return returns_fn


def _cell_returns_fn(scoring_fn, cell):
    def returns_fn(key, genotypes):
        return scoring_fn(key, genotypes, jnp.full((genotypes.shape[0],), cell, jnp.int32))[0]

    return returns_fn


def cma_scan(key, state, es, params, scoring_fn, cfg: CMAESPMTGConfig, num_steps: int):
    """num_steps generations (of 80 vmapped CMA-ES for Ind.) in one lax.scan."""

    def body(s, k):
        if not cfg.independent:
            return cma_step(k, s, es, params, _enc_returns_fn(scoring_fn, cfg.cma))
        step = lambda kk, ss, c: cma_step(kk, ss, es, params, _cell_returns_fn(scoring_fn, c))
        # Cells onto the mesh's "cells" axis (if scoring_fn has a mesh; else a no-op).
        s, m = jax.vmap(step, spmd_axis_name=sharding.CELLS)(jax.random.split(k, NUM_CELLS), s,
                                                             jnp.arange(NUM_CELLS, dtype=jnp.int32))
        return s, {"mean_return": jnp.mean(m["mean_return"]), "max_return": jnp.max(m["max_return"]),
                   "std": jnp.mean(m["std"])}

    state, metrics = jax.lax.scan(body, state, jax.random.split(key, num_steps))
    last = jax.tree.map(lambda a: a[-1], metrics)
    last["evaluations"] = jnp.int32(num_steps * cfg.generation_episodes())
    return state, last


@dataclasses.dataclass
class Pieces:
    policy: pmtg.PolicyPieces
    es: object
    params: object
    cma_start: object
    cma_chunk: object


def build(cfg: CMAESPMTGConfig) -> Pieces:
    generation = (f"{NUM_CELLS} cells x cma.population_size" if cfg.independent
                  else "cma.population_size x cma.cells_per_candidate")
    mesh = pmtg.device_mesh(cfg, {generation: cfg.generation_episodes()})  # one generation's rollouts
    policy = pmtg.build_policy(cfg, mesh)
    es, params = make_cma(cfg.cma)
    scoring_fn = common.make_tg_scoring_fn(policy.env, noise=False, mesh=mesh)
    if cfg.independent:
        start = jax.jit(lambda key: jax.vmap(lambda k: cma_init(k, es, params))(jax.random.split(key, NUM_CELLS)))
    else:
        start = jax.jit(lambda key: cma_init(key, es, params))
    chunk = jax.jit(functools.partial(cma_scan, es=es, params=params, scoring_fn=scoring_fn, cfg=cfg,
                                      num_steps=cfg.cma_plan()[1]))
    return Pieces(policy, es, params, start, chunk)


def initial_carry(cfg: CMAESPMTGConfig, pieces: Pieces) -> dict:
    g = jnp.zeros((NUM_CELLS, tg.GENOTYPE_SIZE) if cfg.independent else (tg.GENOTYPE_SIZE,))
    return {"cma": pieces.cma_start(jax.random.key(0)), "tg": g, "ars": pmtg.initial_ars(cfg, pieces.policy)}


def make_phases(cfg: CMAESPMTGConfig, pieces: Pieces) -> list[Phase]:
    """CMA-ES over the TG(s), then ARS on the learnt TG(s)."""

    def start(key, carry):
        return {**carry, "cma": pieces.cma_start(key)}

    def chunk(key, carry):
        state, m = pieces.cma_chunk(key, carry["cma"])
        return {**carry, "cma": state}, m

    n, k = cfg.cma_plan()
    tg_of = lambda carry: cma_genotype(carry["cma"])  # vmaps over cells for free
    return [Phase("cma_es", n, start, chunk, k * cfg.generation_episodes()),
            pmtg.policy_phase(cfg, pieces.policy, tg_of)]


def deploy(cfg: CMAESPMTGConfig, pieces: Pieces, carry: dict, replications: int) -> np.ndarray:
    return pmtg.deploy_policy(cfg, pieces.policy, carry, replications)
