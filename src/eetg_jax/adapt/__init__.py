"""Deployment without being told the environment: the transfer map of a repertoire and
Intelligent Trial and Error over it (docs/adaptation.md; the paper's Sec. V limitation)."""

from eetg_jax.adapt.ite import (
    ITEConfig,
    ITEParams,
    ITEState,
    ite_init,
    ite_run,
    ite_select,
    ite_step,
    ite_tell,
    make_params,
    posterior,
    random_run,
    should_stop,
    tg_features,
    tried_mask,
)

__all__ = [
    "ITEConfig",
    "ITEParams",
    "ITEState",
    "ite_init",
    "ite_run",
    "ite_select",
    "ite_step",
    "ite_tell",
    "make_params",
    "posterior",
    "random_run",
    "should_stop",
    "tg_features",
    "tried_mask",
]
