"""Selection, goal switching and variation of EETG's MAP-Elites (paper Sec. III-A).

Goal switching: the offspring's target environment has the parent's type with
probability 0.7 and each of the three other types with 0.1; the variant (parameter
value) inside the type is uniform. Variation: Iso+LineDD (Vassiliades & Mouret 2018,
"Discovering the elite hypervolume by leveraging interspecies correlation").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from eetg_jax import tg
from eetg_jax.envs.a1 import terrain
from eetg_jax.qd.repertoire import Repertoire


def select_targets(key: jax.Array, parent_cells: jax.Array, p_same: float = 0.7) -> jax.Array:
    """Goal switching: target cells for offspring of parents in parent_cells.

    The target type is the parent's type with probability p_same and each other
    type with (1 - p_same) / 3; the variant is uniform in 0..19.

    Args:
      key: PRNG key.
      parent_cells: [B] int parent cells.
      p_same: probability of keeping the parent's environment type.

    Returns:
      [B] int32 target cells.
    """
    key_same, key_other, key_variant = jax.random.split(key, 3)
    shape = jnp.shape(parent_cells)
    parent_type = jnp.asarray(parent_cells, jnp.int32) // terrain.NUM_VARIANTS
    same = jax.random.bernoulli(key_same, p_same, shape)
    shift = jax.random.randint(key_other, shape, 1, terrain.NUM_TYPES)
    target_type = jnp.where(same, parent_type, (parent_type + shift) % terrain.NUM_TYPES)
    variant = jax.random.randint(key_variant, shape, 0, terrain.NUM_VARIANTS)
    return (target_type * terrain.NUM_VARIANTS + variant).astype(jnp.int32)


def select_parents(key: jax.Array, repertoire: Repertoire, n: int) -> tuple[jax.Array, jax.Array]:
    """n parents drawn uniformly (with replacement) among the filled cells.

    If no cell is filled, cells are drawn uniformly among all cells and the
    returned genotypes are meaningless (the caller must replace them).

    Returns:
      genotypes [n, 5] and their cells [n] int32.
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
) -> jax.Array:
    """Iso+LineDD variation: x1 + N(0, iso_sigma) + N(0, line_sigma) (x2 - x1).

    Computed in normalised genotype space (each gene divided by its range
    ``TG_HIGH - TG_LOW``, so iso_sigma is a fraction of each range), mapped back,
    then clipped to the TG ranges. The iso noise is drawn per gene, the line
    coefficient once per child. The gait gene is continuous and decoded by floor:
    the iso noise and the line term move it like any other gene, and the gait
    changes when the gene crosses an integer.

    Args:
      key: PRNG key.
      x1: [..., 5] parents.
      x2: [..., 5] second parents (uniformly selected elites).
      iso_sigma: isotropic noise std, fraction of each gene's range.
      line_sigma: std of the coefficient along x2 - x1.

    Returns:
      [..., 5] children inside the TG ranges.
    """
    key_iso, key_line = jax.random.split(key)
    low = jnp.asarray(tg.TG_LOW)
    span = jnp.asarray(tg.TG_HIGH) - low
    z1, z2 = (x1 - low) / span, (x2 - low) / span
    iso = iso_sigma * jax.random.normal(key_iso, z1.shape)
    line = line_sigma * jax.random.normal(key_line, z1.shape[:-1] + (1,))
    child = z1 + iso + line * (z2 - z1)
    return tg.clip_genotype(low + child * span)
