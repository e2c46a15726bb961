"""What multi-task MAP-Elites searches: a grid of tasks (its cells) and a box of genotypes.

The optimiser knows nothing of the robot: the caller builds the grid (EETG's from the
env's 4 x 20 cells and the TG ranges, ``algorithms/tg_stages.TG_GRID``).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class TaskGrid:
    """Cells ``type * cells_per_type + variant``, grouped in types (goal switching keeps
    the parent's type with ``MEConfig.p_same_type``), and the genotypes' box.

    Attributes:
      num_types: groups of cells (EETG: 4 environment types).
      cells_per_type: cells of each group (EETG: 20 variants of the type's parameter).
      genotype_low, genotype_high: [G] the box; a gene's range high - low is the unit of
        the Iso noise.
      genotype_max: [G] the largest value each gene may take (random genotypes and
        children stay in low..max); None: high. EETG's gait gene is decoded by floor,
        so it stops just below its high.
    """

    num_types: int
    cells_per_type: int
    genotype_low: tuple[float, ...]
    genotype_high: tuple[float, ...]
    genotype_max: tuple[float, ...] | None = None

    def __post_init__(self):
        for name in ("num_types", "cells_per_type"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise ValueError(f"TaskGrid.{name}={v!r}; allowed: integers >= 1")
        low, high, top = self.genotype_low, self.genotype_high, self.top
        if not (len(low) == len(high) == len(top) >= 1):
            raise ValueError(
                f"TaskGrid genotype bounds of lengths low {len(low)}, high {len(high)}, max "
                f"{len(top)}; allowed: one equal length >= 1"
            )
        for i, (lo, hi, mx) in enumerate(zip(low, high, top, strict=True)):
            if not lo < hi or not lo <= mx <= hi:
                raise ValueError(
                    f"TaskGrid gene {i}: low {lo}, high {hi}, max {mx}; allowed: low < high "
                    "and low <= max <= high"
                )

    @property
    def top(self) -> tuple[float, ...]:
        return self.genotype_high if self.genotype_max is None else self.genotype_max

    @property
    def num_cells(self) -> int:
        return self.num_types * self.cells_per_type

    @property
    def genotype_size(self) -> int:
        return len(self.genotype_low)

    def low(self) -> jax.Array:
        return jnp.asarray(self.genotype_low, jnp.float32)

    def span(self) -> jax.Array:
        """[G] high - low: the unit of the normalised genotype space."""
        return jnp.asarray(self.genotype_high, jnp.float32) - self.low()

    def clip(self, genotypes: jax.Array) -> jax.Array:
        """Genotypes [..., G] clipped to low..max."""
        return jnp.clip(genotypes, self.low(), jnp.asarray(self.top, jnp.float32))

    def random_genotypes(self, key: jax.Array, n: int) -> jax.Array:
        """n genotypes [n, G] drawn uniformly from low..max."""
        u = jax.random.uniform(key, (n, self.genotype_size))
        return self.low() + u * (jnp.asarray(self.top, jnp.float32) - self.low())
