"""Evolution strategies: ARS for the residual policy, CMA-ES for TGs (baselines)."""

from eetg_jax.es.ars import (
    ARSConfig,
    ARSState,
    EvaluateFn,
    ars_ask,
    ars_init,
    ars_step,
    ars_tell,
    ars_update,
    normalize_obs,
)
from eetg_jax.es.cma_es import CMAConfig, cma_init, cma_step, make_cma, negated_fitness

__all__ = [
    "ARSConfig",
    "ARSState",
    "CMAConfig",
    "EvaluateFn",
    "ars_ask",
    "ars_init",
    "ars_step",
    "ars_tell",
    "ars_update",
    "cma_init",
    "cma_step",
    "make_cma",
    "negated_fitness",
    "normalize_obs",
]
