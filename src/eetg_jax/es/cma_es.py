"""CMA-ES (Hansen et al. 2003; evosax 0.3.2) as pure init/step functions that maximise.

The search runs in a normalised space u in [0, 1]^D; the caller's ``decode`` maps u
onto the genotype space. evosax minimises, so ``negated_fitness`` turns returns into
its fitness, once.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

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


# ------------------------------------------------------------------ the budget rule's analogue
def mean_weights(population_size: int) -> np.ndarray:
    """evosax CMA_ES's weights of its mean update (Hansen's Eq. 48, the positive ones, on
    its num_elites = lambda // 2 best), in numpy: sizing a preset must not start JAX's
    backend (a multi-process run starts it after joining: multihost.py)."""
    lam = int(population_size)
    prime = math.log((lam + 1) / 2) - np.log(np.arange(1, lam + 1, dtype=np.float64))
    return prime[: max(1, lam // 2)] / prime[prime > 0].sum()


@functools.lru_cache(maxsize=4096)
def signal_sd(population_size: int, rho: float, reps: int = 20_000) -> float:
    """The standard deviations of shared signal in one CMA-ES mean step of ``population_size``
    candidates whose fitness repeats with correlation ``rho`` (corr of two scorings on other
    keys: experiments/cell_signal.py), the analogue of ARS's sqrt(N rho / (1 + rho)).

    Model: a candidate's shared fitness is linear along one direction u, so its standardised
    fitness is sqrt(rho) x + sqrt(1 - rho) e, x = <u, z> and e independent N(0, 1); evosax's
    mean moves by sum_i w_i z_(i) over the top mu by fitness with its positive weights, whose
    component along u is sum_i w_i x_(i). Returned: its mean over its standard deviation, by
    Monte Carlo (fixed seed, so the rule is deterministic). Close to the ARS formula: 2.9 and
    3.4 SD at 16 candidates and rho 0.8 and 0.98 (the formula gives 2.7 and 2.8)."""
    w = mean_weights(population_size)
    rng = np.random.default_rng(0)
    x = rng.standard_normal((reps, population_size))
    y = math.sqrt(rho) * x + math.sqrt(max(0.0, 1.0 - rho)) * rng.standard_normal(x.shape)
    top = np.argsort(-y, axis=1)[:, : w.shape[0]]
    s = np.take_along_axis(x, top, axis=1) @ w
    return float(s.mean() / s.std())


class CMASizing(NamedTuple):
    """What CMABudgetRule.size chose for one TG budget."""

    population_size: int  # lambda
    generations: int
    signal_sd: float
    meets_rule: bool

    def describe(self, rule: CMABudgetRule, per: str = "") -> str:
        head = (
            f"CMA-ES {self.population_size} candidates{per} x {self.generations} generations: "
            f"{self.signal_sd:.1f} SD of signal a step"
        )
        if self.meets_rule:
            return (
                f"{head} (the budget rule's >= {rule.min_signal_sd:g} SD and >= "
                f"{rule.min_generations} generations)"
            )
        return (
            f"{head}: BELOW the budget rule (>= {rule.min_signal_sd:g} SD needs "
            f"{rule.signal_population()} candidates and >= {rule.min_generations} generations "
            f"of them), so CMA-ES cannot move its TG far here"
        )


@dataclasses.dataclass(frozen=True)
class CMABudgetRule:
    """CMA-ES's population for a TG budget, as ars.BudgetRule sizes ARS's directions
    (docs/choices.md, "ARS: the budget rule"): the fewest candidates (at least evosax's
    4 + 3 ln D, the textbook default) whose mean step carries ``min_signal_sd`` of shared
    signal (``signal_sd``), on a GPU raised to ``fill_population`` (a generation as wide
    as the card's worlds) while ``min_generations`` remain; the budget's whole generations
    then spread evenly (lambda = budget // (G e), nothing left over but the remainder).
    Where the budget cannot give both floors the fill gives way first, then the signal
    wins, down to one generation of all the budget, and ``meets_rule`` is False."""

    rho: float
    num_genes: int = 5
    min_signal_sd: float = 4.0
    min_generations: int = 50
    fill_population: int = 0

    def signal_sd(self, population_size: int) -> float:
        return signal_sd(int(population_size), float(self.rho))

    def signal_population(self) -> int:
        lam = max(2, 4 + int(3 * math.log(self.num_genes)))
        while self.signal_sd(lam) < self.min_signal_sd and lam < 1 << 16:
            lam += 1
        return lam

    def size(self, tg_episodes: int, candidate_episodes: int, chunk: int = 1) -> CMASizing:
        """``candidate_episodes``: the episodes one candidate costs in a generation
        (Enc.: cells_per_candidate; Ind.: 80, one per cell); ``chunk``: the run's
        generations a jitted chunk, so that the generations are whole chunks (the run
        makes no others) before the budget is spread over them."""
        budget = tg_episodes // candidate_episodes  # candidate evaluations
        lam = max(self.signal_population(), self.fill_population)
        if budget // lam < self.min_generations:  # the fill gives way first
            lam = max(self.signal_population(), budget // self.min_generations)
            lam = min(lam, max(2, budget))
        generations = max(1, budget // lam)
        if generations > chunk:
            generations -= generations % chunk
        lam = max(2, budget // generations)
        sd = self.signal_sd(lam)
        ok = sd >= self.min_signal_sd and generations >= self.min_generations
        return CMASizing(lam, generations, sd, ok)
