"""Evolution strategies for the residual policy (ARS)."""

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

__all__ = [
    "ARSConfig",
    "ARSState",
    "EvaluateFn",
    "ars_ask",
    "ars_init",
    "ars_step",
    "ars_tell",
    "ars_update",
    "normalize_obs",
]
