"""The stages every algorithm of Table I is composed of.

TG stages (where the TGs come from):
  * ``MapElitesStage``: multi-task MAP-Elites over the grid (EETG, ablations);
  * ``CMAStage``: CMA-ES, one over all cells (Enc.) or one per cell (Ind.);
  * ``fixed_tg``: one pre-defined TG (PMTG).
Policy stages (ARS on the residual policy):
  * ``SharedPolicyStage``: one policy, each direction in a uniformly drawn cell with
    that cell's TG (from a grid, or one TG for every cell);
  * ``PerCellPolicyStage``: 80 independent ARS, vmapped over cells (Ind.).
Deployment (the paper's protocol, through evaluation.Deployment): ``deploy_shared``
and ``deploy_per_cell``; plus the device mesh of a run's rollouts.

Each stage holds jitted pieces built once per configuration and exposes
``phase(...)``: a resumable run_io.Phase over the algorithm's typed run state.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from eetg_jax import qd, scoring, sharding, tg
from eetg_jax.algorithms.base import GridConfig, GridPolicyState, PolicySpec
from eetg_jax.envs.a1 import terrain
from eetg_jax.envs.a1.env import A1Env
from eetg_jax.es import ars, cma_es
from eetg_jax.evaluation import Deployment, fill_empty
from eetg_jax.networks import PolicyNetwork
from eetg_jax.run_io import POLICY_OPTIMISATION, TG_OPTIMISATION, Phase

NUM_CELLS = terrain.NUM_CELLS
# What MAP-Elites searches in EETG: the 4 x 20 environment cells and the TG ranges (the
# gait gene, decoded by floor, stops just below 4: floor(4) is not a gait).
TG_GRID = qd.TaskGrid(
    num_types=terrain.NUM_TYPES,
    cells_per_type=terrain.NUM_VARIANTS,
    genotype_low=tuple(tg.TG_LOW.tolist()),
    genotype_high=tuple(tg.TG_HIGH.tolist()),
    genotype_max=tuple(tg.TG_HIGH[:-1].tolist()) + (float(tg.GAIT_GENE_MAX),),
)
DEPLOY_SEED_OFFSET = 10_000  # deployment key: key(seed + this), apart from training keys

Policy = tuple[jax.Array, Any]  # (flat parameters, normaliser)
# Per-step counts a chunk's history row sums: episodes, and those whose simulation
# produced NaN (they score NaN: never in the grid, dropped by ARS, worst for CMA-ES).
EPISODE_COUNTS = ("evaluations", "nan_episodes")


def scan_last(step: Callable, key, state, num_steps: int):
    """num_steps ``step(key, state) -> (state, metrics)`` in one lax.scan; returns
    (state, the last step's metrics with the episode counts "evaluations" and
    "nan_episodes" summed over the steps)."""
    state, metrics = jax.lax.scan(lambda s, k: step(k, s), state, jax.random.split(key, num_steps))
    last = jax.tree.map(lambda a: a[-1], metrics)
    for k in EPISODE_COUNTS:
        last[k] = jnp.sum(metrics[k])
    return state, last


def stack_cells(tree, n: int = NUM_CELLS):
    """Every leaf broadcast along a new leading [n] axis (one copy per cell)."""
    return jax.tree.map(lambda a: jnp.broadcast_to(a, (n,) + jnp.shape(a)), tree)


# ------------------------------------------------------------------ device mesh
def device_mesh(num_devices: int, sizes: dict[str, int], independent: bool = False):
    """The mesh a run's rollouts are spread over (None for one device): it must divide
    every batch in ``sizes``; Ind. runs lay their 80 cells along a "cells" axis."""
    return sharding.device_mesh(num_devices, sizes, cells=NUM_CELLS if independent else 1)


def ars_sizes(config: ars.ARSConfig, independent: bool = False) -> dict[str, int]:
    """The rollout batch of one ARS iteration, named as the config spells it."""
    rollouts = 2 * config.num_directions
    if independent:
        return {f"{NUM_CELLS} cells x 2 x ars.num_directions": NUM_CELLS * rollouts}
    return {"2 x ars.num_directions": rollouts}


# ------------------------------------------------------------------ TG stages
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
            start = jax.jit(
                functools.partial(qd.me_init, scoring_fn=score, config=config, grid=TG_GRID)
            )
            chunk = jax.jit(
                functools.partial(
                    qd.me_scan,
                    scoring_fn=score,
                    config=config,
                    grid=TG_GRID,
                    num_steps=steps_per_chunk,
                )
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

        return MapElitesStage(config, steps_per_chunk, jax.jit(start_under), jax.jit(chunk_under))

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
    key, state, es, params, scoring_fn, config: cma_es.CMAConfig, independent: bool, num_steps: int
):
    """num_steps generations (of 80 vmapped CMA-ES for Ind.) in one lax.scan."""

    evaluations = jnp.int32(generation_episodes(config, independent))

    def generation(k, s):
        if not independent:
            s, m = cma_es.cma_step(
                k, s, es, params, _enc_returns_fn(scoring_fn, config), decode_unit
            )
            return s, {**m, "evaluations": evaluations}

        def step(kk, ss, c):
            return cma_es.cma_step(kk, ss, es, params, _cell_returns_fn(scoring_fn, c), decode_unit)

        # Cells onto the mesh's "cells" axis (if scoring_fn has a mesh; else a no-op).
        s, m = jax.vmap(step, spmd_axis_name=sharding.CELLS)(
            jax.random.split(k, NUM_CELLS), s, jnp.arange(NUM_CELLS, dtype=jnp.int32)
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
            start = jax.jit(lambda key: jax.vmap(init)(jax.random.split(key, NUM_CELLS)))
        else:
            start = jax.jit(init)
        chunk = jax.jit(
            functools.partial(
                cma_scan,
                es=es,
                params=params,
                scoring_fn=score,
                config=config,
                independent=independent,
                num_steps=steps_per_chunk,
            )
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


# ------------------------------------------------------------------ policy stages
def ars_template(
    env: A1Env, net: PolicyNetwork, config: ars.ARSConfig, independent: bool = False
) -> ars.ARSState:
    """The ARS state's shape before anything ran: one state, or 80 stacked (Ind.)."""
    state = ars.ars_init(
        jax.random.key(0),
        env.observation_size,
        net.num_params,
        config,
        init_params=jnp.zeros(net.num_params),
    )
    return stack_cells(state) if independent else state


def ars_start(
    key, env: A1Env, net: PolicyNetwork, config: ars.ARSConfig, independent: bool = False
) -> ars.ARSState:
    """ARS from the network's initial parameters (zero output: the plain TG); Ind.:
    one draw per cell."""
    obs_size, num_params = env.observation_size, net.num_params
    if independent:
        init = jax.vmap(net.init)(jax.random.split(key, NUM_CELLS))
        return jax.vmap(lambda p: ars.ars_init(key, obs_size, num_params, config, init_params=p))(
            init
        )
    return ars.ars_init(key, obs_size, num_params, config, init_params=net.init(key))


def full_repertoire(genotype: jax.Array) -> qd.Repertoire:
    """Every cell filled with one TG: the shared policy's cells are then uniform."""
    g = jnp.broadcast_to(jnp.asarray(genotype, jnp.float32), (NUM_CELLS, tg.GENOTYPE_SIZE))
    return qd.Repertoire(
        genotypes=g, fitnesses=jnp.zeros(NUM_CELLS), filled=jnp.ones(NUM_CELLS, bool)
    )


def grid_ars_iteration(
    key, state: ars.ARSState, repertoire: qd.Repertoire, evaluate_fn, config: ars.ARSConfig
):
    """One ARS iteration over the grid: each direction (``config.cell_sampling ==
    "direction"``) or the whole iteration (``"iteration"``) in a uniformly drawn filled
    cell with that cell's elite TG (and parameter noise inside evaluate_fn)."""
    k_cells, k_step = jax.random.split(key)
    if config.cell_sampling == "iteration":
        cells = jnp.broadcast_to(
            qd.sample_filled(k_cells, repertoire.filled, 1), (config.num_directions,)
        )
    else:
        cells = qd.sample_filled(k_cells, repertoire.filled, config.num_directions)
    genotypes = repertoire.genotypes[cells]

    def ev(k, p, norm):
        return evaluate_fn(k, p, norm, cells, genotypes)

    return ars.ars_step(k_step, state, ev, config)


def per_cell_ars_iteration(
    key, states: ars.ARSState, genotypes: jax.Array, evaluate_fn, config: ars.ARSConfig
):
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

        def ev(kk, p, norm):
            return evaluate_fn(kk, p, norm, cells, genos)

        return ars.ars_step(k, state, ev, config)

    cells = jnp.arange(NUM_CELLS, dtype=jnp.int32)
    # Cells onto the mesh's "cells" axis (if evaluate_fn has a mesh; else a no-op).
    states, m = jax.vmap(one, spmd_axis_name=sharding.CELLS)(
        jax.random.split(key, NUM_CELLS), states, cells, genotypes
    )
    metrics = {k: jnp.nanmean(v.astype(jnp.float32)) for k, v in m.items()}
    metrics.update({"ars/max_return": jnp.max(m["ars/max_return"])})
    metrics.update({k: jnp.sum(m[k]) for k in EPISODE_COUNTS})
    return states, metrics


def _grid_scan(key, state, repertoire, evaluate_fn, config, num_steps):
    def step(k, s):
        return grid_ars_iteration(k, s, repertoire, evaluate_fn, config)

    return scan_last(step, key, state, num_steps)


def _one_tg_scan(key, state, genotype, evaluate_fn, config, num_steps):
    return _grid_scan(key, state, full_repertoire(genotype), evaluate_fn, config, num_steps)


def _per_cell_scan(key, states, genotypes, evaluate_fn, config, num_steps):
    def step(k, s):
        return per_cell_ars_iteration(k, s, genotypes, evaluate_fn, config)

    return scan_last(step, key, states, num_steps)


@dataclasses.dataclass(frozen=True)
class PolicyStage:
    """ARS on the residual policy: ``chunk(key, ARSState, tgs) -> (ARSState, metrics)``.

    ``tgs`` is what the policy is trained on: a qd.Repertoire (``SHARED_GRID``), one TG
    [5] for every cell (``SHARED_ONE_TG``), or one TG per cell [80, 5] with one policy
    per cell (``PER_CELL``).
    """

    env: A1Env
    net: PolicyNetwork
    config: ars.ARSConfig
    mode: str
    steps_per_chunk: int
    evaluate_fn: Callable  # scoring.make_ars_evaluate_fn's population evaluation
    chunk: Callable

    SHARED_GRID = "shared_grid"
    SHARED_ONE_TG = "shared_one_tg"
    PER_CELL = "per_cell"

    @staticmethod
    def build(
        env: A1Env,
        policy: PolicySpec,
        config: ars.ARSConfig,
        mode: str,
        steps_per_chunk: int,
        noise: bool = True,
        mesh=None,
    ) -> PolicyStage:
        net = policy.network(env)
        evaluate_fn = scoring.make_ars_evaluate_fn(env, net, noise=noise, mesh=mesh)
        scan = {
            PolicyStage.SHARED_GRID: _grid_scan,
            PolicyStage.SHARED_ONE_TG: _one_tg_scan,
            PolicyStage.PER_CELL: _per_cell_scan,
        }[mode]
        chunk = jax.jit(
            functools.partial(
                scan, evaluate_fn=evaluate_fn, config=config, num_steps=steps_per_chunk
            )
        )
        return PolicyStage(env, net, config, mode, steps_per_chunk, evaluate_fn, chunk)

    @staticmethod
    def one_tg_mode(independent: bool) -> str:
        """One TG per policy: one shared policy (Enc.), or one per cell (Ind.)."""
        return PolicyStage.PER_CELL if independent else PolicyStage.SHARED_ONE_TG

    @property
    def independent(self) -> bool:
        return self.mode == PolicyStage.PER_CELL

    @property
    def iteration_episodes(self) -> int:
        return 2 * self.config.num_directions * (NUM_CELLS if self.independent else 1)

    def template(self) -> ars.ARSState:
        return ars_template(self.env, self.net, self.config, self.independent)

    def phase(
        self,
        name: str,
        num_chunks: int,
        tgs_of: Callable,
        start: bool = True,
        set_tg: Callable | None = None,
    ) -> Phase:
        """ARS chunks on ``state.ars`` over ``tgs_of(state)``. ``start``: (re)initialise
        the policy first; ``set_tg(state) -> TGs``: store them in ``state.tg`` first."""

        def begin(key, state):
            if set_tg is not None:
                state = state.replace(tg=set_tg(state))
            if start:
                state = state.replace(
                    ars=ars_start(key, self.env, self.net, self.config, self.independent)
                )
            return state

        def chunk(key, state):
            a, m = self.chunk(key, state.ars, tgs_of(state))
            return state.replace(ars=a), m

        return Phase(
            name,
            POLICY_OPTIMISATION,
            num_chunks,
            begin,
            chunk,
            self.steps_per_chunk * self.iteration_episodes,
        )


def policy_of(state) -> Policy:
    """The (shared) policy of a run state: (flat parameters, normaliser)."""
    return state.ars.policy_params, state.ars.normalizer


# ------------------------------------------------------------------ deployment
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
    # brax types the normaliser's statistics as any nest of arrays; here they are arrays.
    flat = jnp.concatenate(
        [states.policy_params, states.normalizer.mean, states.normalizer.std],  # pyright: ignore[reportArgumentType]
        axis=1,
    )
    identity = jax.tree.map(lambda a: a[0], states.normalizer)
    identity = identity.replace(mean=jnp.zeros(obs_size), std=jnp.ones(obs_size))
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
        (flat, identity),
        per_cell=True,
        extras=extras,
    )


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


# ------------------------------------------------------------------ the grid composition
@dataclasses.dataclass(frozen=True)
class GridPieces:
    """The stages of a grid run (EETG and its ablations), jitted, reusable across runs."""

    env: A1Env
    map_elites: MapElitesStage
    policy: PolicyStage
    mesh: Any = None  # the population mesh (None for one device)


def grid_mesh(config: GridConfig):
    """The population mesh over ``config.num_devices`` local devices (None for one)."""
    sizes = {
        "me.batch_size": config.me.batch_size,
        "random init cells": config.me.num_init_cells(NUM_CELLS),
        **ars_sizes(config.ars),
    }
    return device_mesh(config.num_devices, sizes)


def build_grid(config: GridConfig, policy_scoring: bool = False) -> GridPieces:
    """MAP-Elites and the shared-policy ARS of a grid run; ``policy_scoring``:
    MAP-Elites scores TGs under the current policy (EETG Itr.+Policy)."""
    env = A1Env(config.env)
    mesh = grid_mesh(config)
    policy = PolicyStage.build(
        env,
        config.policy,
        config.ars,
        PolicyStage.SHARED_GRID,
        config.ars_plan()[1],
        noise=config.ars_noise,
        mesh=mesh,
    )
    me = MapElitesStage.build(
        env,
        policy.net,
        config.me,
        config.me_plan()[1],
        noise=config.me_noise,
        policy_scoring=policy_scoring,
        mesh=mesh,
    )
    return GridPieces(env, me, policy, mesh)


def grid_initial_state(config: GridConfig, pieces: GridPieces) -> GridPolicyState:
    """The full state template (every phase's state), also the state before anything ran."""
    return GridPolicyState(me=MapElitesStage.template(), ars=pieces.policy.template())


def repertoire_of(state: GridPolicyState) -> qd.Repertoire:
    return state.me.repertoire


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


def deploy_grid_run(
    config: GridConfig,
    pieces: GridPieces,
    state: GridPolicyState,
    replications: int,
    with_policy: bool = True,
    extras: bool = False,
):
    """Each cell's elite TG with the one policy (or, with_policy=False, the elite TGs
    alone, on the same noise draws): returns [80, R]."""
    return deploy_grid(
        pieces.env,
        pieces.policy.net,
        state.me.repertoire,
        policy_of(state) if with_policy else None,
        replications,
        config.eval_batch,
        config.num_devices,
        config.seed,
        extras,
    )
