"""The multi-task MAP-Elites grid of EETG: one elite TG per environment cell.

The cells are tasks (EETG: environments, ``cell = type * 20 + variant``, see
``qd.grid``), not behaviour descriptors (paper Sec. III-A, multi-task MAP-Elites of
Mouret & Maguire 2020). Each cell keeps the genotype with the highest fitness (return)
found there.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Repertoire:
    """The grid of elites.

    Attributes:
      genotypes: [C, G] elite genotype of each cell (zeros where empty).
      fitnesses: [C] elite fitness, -inf where empty.
      filled: [C] bool, whether the cell holds an elite.
    """

    genotypes: jax.Array
    fitnesses: jax.Array
    filled: jax.Array

    @property
    def num_cells(self) -> int:
        return self.fitnesses.shape[0]


def init_repertoire(num_cells: int, genotype_size: int) -> Repertoire:
    """An empty grid of num_cells cells for genotypes of genotype_size genes."""
    return Repertoire(
        genotypes=jnp.zeros((num_cells, genotype_size), jnp.float32),
        fitnesses=jnp.full((num_cells,), -jnp.inf, jnp.float32),
        filled=jnp.zeros((num_cells,), bool),
    )


def _batch_winners(
    cells: jax.Array, fitnesses: jax.Array, valid: jax.Array, num_cells: int
) -> tuple[jax.Array, jax.Array]:
    """Per cell, the best valid batch row: (index [C] (B if none), fitness [C])."""
    batch = fitnesses.shape[0]
    masked = jnp.where(valid, fitnesses, -jnp.inf)
    best = jax.ops.segment_max(masked, cells, num_segments=num_cells)
    is_best = valid & (masked == best[jnp.clip(cells, 0, num_cells - 1)])
    rows = jnp.where(is_best, jnp.arange(batch), batch)
    index = jax.ops.segment_min(rows, cells, num_segments=num_cells)
    return jnp.minimum(index, batch), best


def add(
    repertoire: Repertoire,
    genotypes: jax.Array,
    cells: jax.Array,
    fitnesses: jax.Array,
    force: bool = False,
) -> Repertoire:
    """Elitist insertion of a batch of evaluated genotypes into their target cells.

    Rows aimed at the same cell compete first (the highest fitness wins, the first
    row on ties); the winner replaces the incumbent only if strictly better, or
    always when ``force`` (the random initialisation of the paper, where solutions
    enter "even if they have a low fitness"). Non-finite fitness (NaN = failed
    evaluation, -inf) never enters, even with ``force``.

    Args:
      repertoire: the grid.
      genotypes: [B, G] candidate genotypes.
      cells: [B] int target cell of each candidate (out-of-range rows are dropped).
      fitnesses: [B] fitness of each candidate in its target cell.
      force: insert the batch winners whatever the incumbent's fitness.

    Returns:
      The updated grid.
    """
    num_cells = repertoire.num_cells
    cells = jnp.asarray(cells, jnp.int32)
    fitnesses = jnp.asarray(fitnesses, jnp.float32)
    valid = jnp.isfinite(fitnesses) & (cells >= 0) & (cells < num_cells)
    index, best = _batch_winners(cells, fitnesses, valid, num_cells)
    has_winner = index < fitnesses.shape[0]
    better = has_winner if force else has_winner & (best > repertoire.fitnesses)
    winner_genotypes = genotypes[jnp.minimum(index, fitnesses.shape[0] - 1)]
    return Repertoire(
        genotypes=jnp.where(better[:, None], winner_genotypes, repertoire.genotypes),
        fitnesses=jnp.where(better, best, repertoire.fitnesses),
        filled=repertoire.filled | better,
    )


def qd_metrics(repertoire: Repertoire, qd_offset: float, num_types: int) -> dict[str, jax.Array]:
    """Grid metrics.

    Args:
      repertoire: the grid.
      qd_offset: fixed value below any possible fitness; the QD score adds
        ``fitness - qd_offset`` over filled cells, so it can only grow under
        elitist insertion.
      num_types: the grid's types (TaskGrid.num_types): its cells in that many rows.

    Returns:
      ``qd/coverage`` (fraction of filled cells), ``qd/qd_score``, ``qd/max_fitness``
      (-inf if empty), ``qd/mean_fitness`` (NaN if empty), ``qd/num_filled`` (scalars)
      and ``qd/type_mean`` [num_types]: mean elite fitness per type (NaN where a type
      has no elite).
    """
    filled, fit = repertoire.filled, repertoire.fitnesses
    count = jnp.sum(filled)
    per_type = filled.reshape(num_types, -1)
    type_sum = jnp.sum(jnp.where(per_type, fit.reshape(per_type.shape), 0.0), axis=1)
    type_count = jnp.sum(per_type, axis=1)
    return {
        "qd/coverage": jnp.mean(filled.astype(jnp.float32)),
        "qd/num_filled": count,
        "qd/qd_score": jnp.sum(jnp.where(filled, fit - qd_offset, 0.0)),
        "qd/max_fitness": jnp.max(jnp.where(filled, fit, -jnp.inf)),
        "qd/mean_fitness": jnp.sum(jnp.where(filled, fit, 0.0)) / count,
        "qd/type_mean": jnp.where(type_count > 0, type_sum / type_count, jnp.nan),
    }
