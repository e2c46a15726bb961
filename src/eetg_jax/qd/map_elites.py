"""Multi-task MAP-Elites, EETG Alg. 1 (paper Sec. III-A), over any ``TaskGrid``.

Pure functions over an ``MEState`` pytree; keys are arguments, never state. The
caller jits, e.g.::

    scan = jax.jit(functools.partial(
        me_scan, scoring_fn=scoring_fn, config=config, grid=grid, num_steps=K))
    state, metrics = scan(key, state)

Scoring contract: ``scoring_fn(key, genotypes [B, G], cells [B] int32) ->
(fitness [B] float32, extras dict)``; each genotype is evaluated in its own target
cell; a NaN fitness marks a failed evaluation and never enters the grid.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from eetg_jax.config import FRACTION, NON_NEGATIVE, Range, check_ranges
from eetg_jax.qd import emitters
from eetg_jax.qd.grid import TaskGrid
from eetg_jax.qd.repertoire import Repertoire, add, init_repertoire, qd_metrics

ScoringFn = Callable[[jax.Array, jax.Array, jax.Array], tuple[jax.Array, dict[str, jax.Array]]]


@dataclasses.dataclass(frozen=True)
class MEConfig:
    """MAP-Elites settings (all fix shapes or are constants of a run).

    Attributes:
      batch_size: offspring evaluated per step (one scoring_fn call).
      iso_sigma: Iso noise std, fraction of each gene's range.
      line_sigma: LineDD coefficient std.
      p_same_type: goal-switching probability of keeping the parent's type.
      init_fraction: fraction of the cells seeded with random TGs (paper: 10%).
      qd_offset: fixed value below any possible return, for the QD score. The
        driver must set it below the env's lowest possible episode return.
    """

    batch_size: int = 128
    iso_sigma: float = 0.01
    line_sigma: float = 0.1
    p_same_type: float = 0.7
    init_fraction: float = 0.1
    qd_offset: float = -1000.0

    def __post_init__(self):
        check_ranges(
            self,
            "me.",
            {
                "batch_size": Range(1, 1 << 24),
                "iso_sigma": NON_NEGATIVE,
                "line_sigma": NON_NEGATIVE,
                "p_same_type": FRACTION,
                "init_fraction": Range(0.0, 1.0, lo_open=True),
                "qd_offset": Range(),
            },
        )

    def num_init_cells(self, num_cells: int) -> int:
        """Cells seeded at random in a grid of num_cells."""
        return max(1, round(self.init_fraction * num_cells))


@struct.dataclass
class MEState:
    """MAP-Elites state: the grid and counters (int32 scalars)."""

    repertoire: Repertoire
    generation: jax.Array
    total_evaluations: jax.Array


class StepKeys(NamedTuple):
    """One subkey per random consumer of a MAP-Elites step."""

    parents: jax.Array
    partners: jax.Array
    fallback: jax.Array
    targets: jax.Array
    variation: jax.Array
    scoring: jax.Array


def step_keys(key: jax.Array) -> StepKeys:
    """Splits a step key into named, distinct subkeys."""
    return StepKeys(*jax.random.split(key, len(StepKeys._fields)))


def _metrics(
    state: MEState,
    config: MEConfig,
    grid: TaskGrid,
    evaluations: int,
    fitness: jax.Array,
    extras: dict[str, jax.Array],
) -> dict[str, jax.Array]:
    """qd_metrics plus counters, batch fitness stats and the means of [B] extras, all
    under ``qd/`` but the generic ``evaluations`` (episodes of this step)."""
    batch = fitness.shape[0]
    finite = jnp.isfinite(fitness)
    extra_means = {
        f"qd/extras/{k}": jnp.nanmean(jnp.asarray(v, jnp.float32))
        for k, v in extras.items()
        if jnp.shape(v) == (batch,)
    }
    return {
        **qd_metrics(state.repertoire, config.qd_offset, grid.num_types),
        "evaluations": jnp.int32(evaluations),
        "qd/total_evaluations": state.total_evaluations,
        "qd/generation": state.generation,
        "qd/failed_evaluations": jnp.sum(jnp.isnan(fitness)),
        "qd/batch_max_fitness": jnp.max(jnp.where(finite, fitness, -jnp.inf)),
        **extra_means,
    }


def me_init(
    key: jax.Array, scoring_fn: ScoringFn, config: MEConfig, grid: TaskGrid
) -> tuple[MEState, dict[str, jax.Array]]:
    """Random genotypes in num_init_cells distinct random cells, inserted whatever their
    fitness (NaN excepted).

    Returns:
      (state, metrics).
    """
    key_cells, key_genotypes, key_scoring = jax.random.split(key, 3)
    n = config.num_init_cells(grid.num_cells)
    cells = jax.random.permutation(key_cells, grid.num_cells)[:n].astype(jnp.int32)
    genotypes = grid.random_genotypes(key_genotypes, n)
    fitness, extras = scoring_fn(key_scoring, genotypes, cells)
    empty = init_repertoire(grid.num_cells, grid.genotype_size)
    repertoire = add(empty, genotypes, cells, fitness, force=True)
    state = MEState(repertoire, jnp.int32(0), jnp.int32(n))
    return state, _metrics(state, config, grid, n, fitness, extras)


def _parents(
    keys: StepKeys, repertoire: Repertoire, n: int, grid: TaskGrid
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Parents x1 [n, G], their cells [n] and partners x2 [n, G]; random genotypes
    if the grid is empty."""
    x1, cells = emitters.select_parents(keys.parents, repertoire, n)
    x2, _ = emitters.select_parents(keys.partners, repertoire, n)
    random = grid.random_genotypes(keys.fallback, 2 * n).reshape(2, n, -1)
    empty = ~jnp.any(repertoire.filled)
    return jnp.where(empty, random[0], x1), cells, jnp.where(empty, random[1], x2)


def me_step(
    key: jax.Array, state: MEState, scoring_fn: ScoringFn, config: MEConfig, grid: TaskGrid
) -> tuple[MEState, dict[str, jax.Array]]:
    """One MAP-Elites generation: SELECT, goal switch, MUTATE, EVALUATE, ADD.

    Parents are uniform among filled cells; the second Iso+LineDD parent is another
    uniform draw. All batch_size offspring are scored in one scoring_fn call, each
    in its goal-switched target cell.

    Returns:
      (state, metrics).
    """
    keys = step_keys(key)
    n = config.batch_size
    x1, parent_cells, x2 = _parents(keys, state.repertoire, n, grid)
    targets = emitters.select_targets(keys.targets, parent_cells, grid, config.p_same_type)
    children = emitters.iso_line_dd(
        keys.variation, x1, x2, config.iso_sigma, config.line_sigma, grid
    )
    fitness, extras = scoring_fn(keys.scoring, children, targets)
    state = MEState(
        repertoire=add(state.repertoire, children, targets, fitness),
        generation=state.generation + 1,
        total_evaluations=state.total_evaluations + n,
    )
    return state, _metrics(state, config, grid, n, fitness, extras)


def me_scan(
    key: jax.Array,
    state: MEState,
    scoring_fn: ScoringFn,
    config: MEConfig,
    grid: TaskGrid,
    num_steps: int,
) -> tuple[MEState, dict[str, jax.Array]]:
    """num_steps me_steps in a ``jax.lax.scan``.

    Returns:
      (final state, metrics stacked along a leading [num_steps] axis).
    """
    step = functools.partial(me_step, scoring_fn=scoring_fn, config=config, grid=grid)

    def body(carry: MEState, step_key: jax.Array):
        return step(step_key, carry)

    return jax.lax.scan(body, state, jax.random.split(key, num_steps))
