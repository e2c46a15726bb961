"""CMA-ES (Hansen et al. 2003; evosax 0.3.2) as pure init/step functions that maximise.

The search runs in a normalised space u in [0, 1]^D; the caller's ``decode`` maps u
onto the genotype space. evosax minimises, so ``negated_fitness`` turns returns into
its fitness, once.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp

from eetg_jax.config import POSITIVE, Range, check_ranges


@dataclasses.dataclass(frozen=True)
class CMAConfig:
    """CMA-ES settings.

    Attributes:
      population_size: candidates per generation (per cell for Ind.).
      cells_per_candidate: Enc. only: uniformly drawn cells averaged per candidate
        (Ind. scores each candidate once in its own cell).
      std_init: initial step size in the normalised [0, 1]^D space.
    """

    population_size: int = 4
    cells_per_candidate: int = 4
    std_init: float = 0.3

    def __post_init__(self):
        check_ranges(
            self,
            "cma.",
            {
                "population_size": Range(2, 1 << 20),
                "cells_per_candidate": Range(1, 80),
                "std_init": POSITIVE,
            },
        )


def negated_fitness(returns: jax.Array) -> jax.Array:
    """evosax minimises: fitness = -return; a NaN return becomes +inf (worst)."""
    return jnp.where(jnp.isfinite(returns), -returns, jnp.inf)


def make_cma(config: CMAConfig, num_genes: int):
    """(strategy, params) of a CMA-ES over u in [0, 1]^num_genes."""
    # Imported here: importing evosax starts JAX's backend, which a multi-process run
    # must start itself, after jax.distributed.initialize (multihost.py).
    from evosax.algorithms import CMA_ES

    es = CMA_ES(population_size=config.population_size, solution=jnp.zeros(num_genes))
    params = es.default_params.replace(std_init=jnp.asarray(config.std_init, jnp.float32))
    return es, params


def cma_init(key, es, params, num_genes: int):
    """A CMA-ES state started at the centre of [0, 1]^num_genes."""
    return es.init(key, jnp.full((num_genes,), 0.5), params)


def cma_step(key, state, es, params, returns_fn: Callable, decode: Callable):
    """One generation; ``returns_fn(key, decode(u) [pop, D]) -> (returns [pop], extras)``
    (returns maximised, NaN the worst; extras a dict of scalars, e.g. the NaN episodes
    behind the returns). Returns (state, metrics: ``cma/`` ones, then the extras)."""
    k_ask, k_eval, k_tell = jax.random.split(key, 3)
    u, state = es.ask(k_ask, state, params)
    returns, extras = returns_fn(k_eval, decode(u))
    state, _ = es.tell(k_tell, u, negated_fitness(returns), state, params)
    finite = jnp.isfinite(returns)
    return state, {
        "cma/mean_return": jnp.sum(jnp.where(finite, returns, 0.0))
        / jnp.maximum(jnp.sum(finite), 1),
        "cma/max_return": jnp.max(jnp.where(finite, returns, -jnp.inf)),
        "cma/std": state.std,
        **extras,
    }
