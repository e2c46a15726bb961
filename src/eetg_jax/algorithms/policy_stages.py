"""Policy stages: ARS on the residual policy (``PolicyStage``).

  * ``SHARED_GRID``: one policy, each direction in a uniformly drawn cell with that cell's
    TG from a grid;
  * ``SHARED_ONE_TG``: one policy, one TG for every cell;
  * ``PER_CELL``: 80 independent ARS, vmapped over cells (Ind.).

``phase(...)`` makes a resumable run_io.Phase over the algorithm's typed run state.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from eetg_jax import qd, scoring, sharding, tg
from eetg_jax.algorithms.base import PolicySpec
from eetg_jax.algorithms.planning import (
    EPISODE_COUNTS,
    NUM_CELLS,
    cells_per_call,
    map_cells,
    scan_last,
    stack_cells,
)
from eetg_jax.envs.a1.env import A1Env
from eetg_jax.es import ars
from eetg_jax.networks import PolicyNetwork
from eetg_jax.run_io import POLICY_OPTIMISATION, Phase

Policy = tuple[jax.Array, Any]  # (flat parameters, normaliser)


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
    key,
    states: ars.ARSState,
    genotypes: jax.Array,
    evaluate_fn,
    config: ars.ARSConfig,
    cells_per_call: int | None = None,
):
    """One ARS iteration of all 80 per-cell ARS (vmapped over cells; with
    ``cells_per_call``, in groups of that many cells: ``planning.map_cells``).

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
    states, m = map_cells(
        one, (jax.random.split(key, NUM_CELLS), states, cells, genotypes), cells_per_call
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


def _per_cell_scan(key, states, genotypes, evaluate_fn, config, num_steps, cells_per_call=None):
    def step(k, s):
        return per_cell_ars_iteration(k, s, genotypes, evaluate_fn, config, cells_per_call)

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
        if mode == PolicyStage.PER_CELL:
            group = cells_per_call(env, 2 * config.num_directions, mesh)
            scan = functools.partial(scan, cells_per_call=group)
        chunk = sharding.jit_replicated(
            functools.partial(
                scan, evaluate_fn=evaluate_fn, config=config, num_steps=steps_per_chunk
            ),
            mesh,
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
