"""Selection, goal switching and variation of EETG's MAP-Elites (paper Sec. III-A).

Goal switching: the offspring's target cell has the parent's type with probability 0.7
and each of the other types (EETG: three) with equal probability; the variant (EETG: the
parameter value) inside the type is uniform. Variation: Iso+LineDD (Vassiliades & Mouret 2018,
"Discovering the elite hypervolume by leveraging interspecies correlation").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from eetg_jax.qd.grid import TaskGrid
from eetg_jax.qd.repertoire import Repertoire


def select_targets(
    key: jax.Array, parent_cells: jax.Array, grid: TaskGrid, p_same: float = 0.7
) -> jax.Array:
    """Goal switching: target cells for offspring of parents in parent_cells.

    The target type is the parent's type with probability p_same and each other
    type with (1 - p_same) / (num_types - 1); the variant is uniform in the type.

    Args:
      key: PRNG key.
      parent_cells: [B] int parent cells.
      grid: the cells (their types).
      p_same: probability of keeping the parent's type.

    Returns:
      [B] int32 target cells.
    """
    key_same, key_other, key_variant = jax.random.split(key, 3)
    shape = jnp.shape(parent_cells)
    per_type, num_types = grid.cells_per_type, grid.num_types
    parent_type = jnp.asarray(parent_cells, jnp.int32) // per_type
    if num_types > 1:
        same = jax.random.bernoulli(key_same, p_same, shape)
        shift = jax.random.randint(key_other, shape, 1, num_types)
        target_type = jnp.where(same, parent_type, (parent_type + shift) % num_types)
    else:  # one type: nothing to switch to
        target_type = parent_type
    variant = jax.random.randint(key_variant, shape, 0, per_type)
    return (target_type * per_type + variant).astype(jnp.int32)


def select_parents(key: jax.Array, repertoire: Repertoire, n: int) -> tuple[jax.Array, jax.Array]:
    """n parents drawn uniformly (with replacement) among the filled cells.

    If no cell is filled, cells are drawn uniformly among all cells and the
    returned genotypes are meaningless (the caller must replace them).

    Returns:
      genotypes [n, G] and their cells [n] int32.
    """
    cells = sample_filled(key, repertoire.filled, n)
    return repertoire.genotypes[cells], cells


def sample_filled(key: jax.Array, filled: jax.Array, n: int) -> jax.Array:
    """n cells [n] int32 drawn uniformly (with replacement) among the filled ones, or
    among all cells if none is filled (parents of MAP-Elites, ARS's cells)."""
    weights = jnp.where(jnp.any(filled), filled.astype(jnp.float32), 1.0)
    return jax.random.choice(
        key, filled.shape[0], (n,), replace=True, p=weights / jnp.sum(weights)
    ).astype(jnp.int32)


def iso_line_dd(
    key: jax.Array,
    x1: jax.Array,
    x2: jax.Array,
    iso_sigma: float,
    line_sigma: float,
    grid: TaskGrid,
) -> jax.Array:
    """Iso+LineDD variation: x1 + N(0, iso_sigma) + N(0, line_sigma) (x2 - x1).

    Computed in normalised genotype space (each gene divided by its range
    ``genotype_high - genotype_low``, so iso_sigma is a fraction of each range),
    mapped back, then clipped to the grid's box. The iso noise is drawn per gene, the
    line coefficient once per child. A gene decoded by floor (EETG's gait) is moved
    like any other; its decoded value changes when it crosses an integer.

    Args:
      key: PRNG key.
      x1: [..., G] parents.
      x2: [..., G] second parents (uniformly selected elites).
      iso_sigma: isotropic noise std, fraction of each gene's range.
      line_sigma: std of the coefficient along x2 - x1.
      grid: the genotypes' box.

    Returns:
      [..., G] children inside the box.
    """
    key_iso, key_line = jax.random.split(key)
    low, span = grid.low(), grid.span()
    z1, z2 = (x1 - low) / span, (x2 - low) / span
    iso = iso_sigma * jax.random.normal(key_iso, z1.shape)
    line = line_sigma * jax.random.normal(key_line, z1.shape[:-1] + (1,))
    child = z1 + iso + line * (z2 - z1)
    return grid.clip(low + child * span)
