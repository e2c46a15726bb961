"""TG stages: where an algorithm's TGs come from.

  * ``MapElitesStage``: multi-task MAP-Elites over the grid (EETG, ablations);
  * ``CMAStage``: CMA-ES, one over all cells (Enc.) or one per cell (Ind.);
  * ``fixed_tg``: one pre-defined TG (PMTG).

Each stage holds jitted pieces built once per configuration and exposes ``phase(...)``:
a resumable run_io.Phase over the algorithm's typed run state.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from eetg_jax import qd, scoring, sharding, tg
from eetg_jax.algorithms.planning import (
    NUM_CELLS,
    cells_per_call,
    map_cells,
    scan_last,
    stack_cells,
)
from eetg_jax.envs.a1 import terrain
from eetg_jax.envs.a1.env import A1Env
from eetg_jax.es import cma_es
from eetg_jax.networks import PolicyNetwork
from eetg_jax.run_io import TG_OPTIMISATION, Phase

# What MAP-Elites searches in EETG: the 4 x 20 environment cells and the TG ranges (the
# gait gene, decoded by floor, stops just below 4: floor(4) is not a gait).
TG_GRID = qd.TaskGrid(
    num_types=terrain.NUM_TYPES,
    cells_per_type=terrain.NUM_VARIANTS,
    genotype_low=tuple(tg.TG_LOW.tolist()),
    genotype_high=tuple(tg.TG_HIGH.tolist()),
    genotype_max=tuple(tg.TG_HIGH[:-1].tolist()) + (float(tg.GAIT_GENE_MAX),),
)


def fixed_tg(spec: str, independent: bool = False) -> jax.Array:
    """A pre-defined TG: [5], or the same TG for every cell [80, 5] (Ind.)."""
    g = jnp.asarray(tg.parse_tg(spec))
    return stack_cells(g) if independent else g


def me_row(m: dict) -> dict:
    """A history row from a MAP-Elites chunk's stacked metrics: the last step's
    scalars, the chunk's evaluations and NaN episodes, and qd/type_mean_0..3."""
    row = {k: v[-1] for k, v in m.items() if k != "qd/type_mean" and jnp.ndim(v) == 1}
    row["evaluations"] = jnp.sum(m["evaluations"])
    row["nan_episodes"] = jnp.sum(m["qd/failed_evaluations"])
    row.update({f"qd/type_mean_{i}": m["qd/type_mean"][-1, i] for i in range(terrain.NUM_TYPES)})
    return row


@dataclasses.dataclass(frozen=True)
class MapElitesStage:
    """Multi-task MAP-Elites over TGs; with ``policy_scoring`` each TG is scored under
    the run's current policy (EETG Itr.+Policy), else open loop.

    ``start(key, policy) -> (MEState, metrics)`` and ``chunk(key, MEState, policy) ->
    (MEState, stacked metrics)``; ``policy`` is ignored by open-loop scoring.
    """

    config: qd.MEConfig
    steps_per_chunk: int
    start: Callable
    chunk: Callable

    @staticmethod
    def build(
        env: A1Env,
        net: PolicyNetwork,
        config: qd.MEConfig,
        steps_per_chunk: int,
        noise: bool = False,
        policy_scoring: bool = False,
        mesh=None,
    ) -> MapElitesStage:
        if not policy_scoring:
            score = scoring.make_tg_scoring_fn(env, noise=noise, mesh=mesh)
            start = sharding.jit_replicated(
                functools.partial(qd.me_init, scoring_fn=score, config=config, grid=TG_GRID),
                mesh,
            )
            chunk = sharding.jit_replicated(
                functools.partial(
                    qd.me_scan,
                    scoring_fn=score,
                    config=config,
                    grid=TG_GRID,
                    num_steps=steps_per_chunk,
                ),
                mesh,
            )
            return MapElitesStage(
                config,
                steps_per_chunk,
                lambda key, pp: start(key),
                lambda key, s, pp: chunk(key, s),
            )
        score_under = scoring.make_policy_scoring_fn(env, net, mesh=mesh)

        def start_under(key, pp):
            return qd.me_init(
                key,
                scoring_fn=lambda k, g, c: score_under(k, g, c, pp),
                config=config,
                grid=TG_GRID,
            )

        def chunk_under(key, state, pp):
            return qd.me_scan(
                key,
                state,
                scoring_fn=lambda k, g, c: score_under(k, g, c, pp),
                config=config,
                grid=TG_GRID,
                num_steps=steps_per_chunk,
            )

        return MapElitesStage(
            config,
            steps_per_chunk,
            sharding.jit_replicated(start_under, mesh),
            sharding.jit_replicated(chunk_under, mesh),
        )

    @staticmethod
    def template() -> qd.MEState:
        empty = qd.init_repertoire(TG_GRID.num_cells, TG_GRID.genotype_size)
        return qd.MEState(empty, jnp.int32(0), jnp.int32(0))

    def phase(self, name: str, num_chunks: int, policy_of: Callable, first: bool = True) -> Phase:
        """MAP-Elites chunks on ``state.me``; the first phase of a run seeds the grid
        (random TGs in 10% of the cells), later ones continue the same grid."""

        def start(key, state):
            return state.replace(me=self.start(key, policy_of(state))[0]) if first else state

        def chunk(key, state):
            me, m = self.chunk(key, state.me, policy_of(state))
            return state.replace(me=me), me_row(m)

        return Phase(
            name,
            TG_OPTIMISATION,
            num_chunks,
            start,
            chunk,
            self.steps_per_chunk * self.config.batch_size,
            start_evaluations=self.config.num_init_cells(NUM_CELLS) if first else 0,
        )


def decode_unit(u: jax.Array) -> jax.Array:
    """CMA-ES's normalised genotypes u in [0, 1]^5 (..., 5) -> TG genotypes, clipped to
    the TG ranges."""
    low = np.asarray(tg.TG_LOW)
    span = np.asarray(tg.TG_HIGH) - low
    return tg.clip_genotype(jnp.asarray(low) + jnp.clip(u, 0.0, 1.0) * jnp.asarray(span))


def _enc_returns_fn(scoring_fn, config: cma_es.CMAConfig):
    """A candidate's return: its mean over cells_per_candidate uniform cells (NaN, the
    worst, if any of its rollouts failed)."""

    def returns_fn(key, genotypes):
        k_cells, k_score = jax.random.split(key)
        m = config.cells_per_candidate
        cells = jax.random.randint(k_cells, (genotypes.shape[0] * m,), 0, NUM_CELLS)
        fitness, _ = scoring_fn(k_score, jnp.repeat(genotypes, m, axis=0), cells)
        return jnp.mean(fitness.reshape(-1, m), axis=1), _nan_count(fitness)

    return returns_fn


def _nan_count(fitness: jax.Array) -> dict:
    return {"nan_episodes": jnp.sum(jnp.isnan(fitness)).astype(jnp.int32)}


def _cell_returns_fn(scoring_fn, cell):
    def returns_fn(key, genotypes):
        cells = jnp.full((genotypes.shape[0],), cell, jnp.int32)
        fitness = scoring_fn(key, genotypes, cells)[0]
        return fitness, _nan_count(fitness)

    return returns_fn


def generation_episodes(config: cma_es.CMAConfig, independent: bool) -> int:
    """Episodes of one CMA-ES generation (of all 80 per-cell CMA-ES for Ind.)."""
    if independent:
        return NUM_CELLS * config.population_size
    return config.population_size * config.cells_per_candidate


def cma_scan(
    key,
    state,
    es,
    params,
    scoring_fn,
    config: cma_es.CMAConfig,
    independent: bool,
    num_steps: int,
    cells_per_call: int | None = None,
):
    """num_steps generations (of 80 vmapped CMA-ES for Ind., with ``cells_per_call`` in
    groups of that many cells: ``planning.map_cells``) in one lax.scan."""

    evaluations = jnp.int32(generation_episodes(config, independent))

    def generation(k, s):
        if not independent:
            s, m = cma_es.cma_step(
                k, s, es, params, _enc_returns_fn(scoring_fn, config), decode_unit
            )
            return s, {**m, "evaluations": evaluations}

        def step(kk, ss, c):
            return cma_es.cma_step(kk, ss, es, params, _cell_returns_fn(scoring_fn, c), decode_unit)

        s, m = map_cells(
            step,
            (jax.random.split(k, NUM_CELLS), s, jnp.arange(NUM_CELLS, dtype=jnp.int32)),
            cells_per_call,
        )
        return s, {
            "cma/mean_return": jnp.mean(m["cma/mean_return"]),
            "cma/max_return": jnp.max(m["cma/max_return"]),
            "cma/std": jnp.mean(m["cma/std"]),
            "evaluations": evaluations,
            "nan_episodes": jnp.sum(m["nan_episodes"]),
        }

    return scan_last(generation, key, state, num_steps)


@dataclasses.dataclass(frozen=True)
class CMAStage:
    """CMA-ES over the normalised TG space, scored open loop at nominal cells:
    ``start(key) -> state`` and ``chunk(key, state) -> (state, metrics)``."""

    config: cma_es.CMAConfig
    independent: bool
    steps_per_chunk: int
    start: Callable
    chunk: Callable

    @staticmethod
    def build(
        env: A1Env, config: cma_es.CMAConfig, independent: bool, steps_per_chunk: int, mesh=None
    ) -> CMAStage:
        es, params = cma_es.make_cma(config, tg.GENOTYPE_SIZE)
        score = scoring.make_tg_scoring_fn(env, noise=False, mesh=mesh)

        def init(k):
            return cma_es.cma_init(k, es, params, tg.GENOTYPE_SIZE)

        if independent:
            start = sharding.jit_replicated(
                lambda key: jax.vmap(init)(jax.random.split(key, NUM_CELLS)), mesh
            )
        else:
            start = sharding.jit_replicated(init, mesh)
        chunk = sharding.jit_replicated(
            functools.partial(
                cma_scan,
                es=es,
                params=params,
                scoring_fn=score,
                config=config,
                independent=independent,
                num_steps=steps_per_chunk,
                cells_per_call=(
                    cells_per_call(env, config.population_size, mesh) if independent else None
                ),
            ),
            mesh,
        )
        return CMAStage(config, independent, steps_per_chunk, start, chunk)

    @staticmethod
    def genotype(state) -> jax.Array:
        """The TG of a CMA-ES state: its decoded mean (vmaps over cells for free)."""
        return decode_unit(state.mean)

    def phase(self, num_chunks: int) -> Phase:
        def start(key, state):
            return state.replace(cma=self.start(key))

        def chunk(key, state):
            cma, m = self.chunk(key, state.cma)
            return state.replace(cma=cma), m

        return Phase(
            "cma_es",
            TG_OPTIMISATION,
            num_chunks,
            start,
            chunk,
            self.steps_per_chunk * generation_episodes(self.config, self.independent),
        )
