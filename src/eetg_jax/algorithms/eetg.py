"""EETG (paper Sec. III): multi-task MAP-Elites over TGs, then ARS on one residual policy
conditioned on the TG parameters.

Composed of stages: MapElitesStage (TG) -> PolicyStage over the grid -> deploy_grid.
``make_phases`` exposes the jitted chunks over the typed run state for research scripts
that compose them differently (see experiments/).
"""

from __future__ import annotations

import dataclasses

from eetg_jax.algorithms import base, fixed_eval
from eetg_jax.algorithms.grid import GridPieces as Pieces
from eetg_jax.algorithms.grid import build_grid as build
from eetg_jax.algorithms.grid import deploy_grid_run as deploy
from eetg_jax.algorithms.grid import grid_initial_state as initial_state
from eetg_jax.algorithms.grid import repertoire_of
from eetg_jax.algorithms.policy_stages import policy_of
from eetg_jax.run_io import Phase

__all__ = ["EETGConfig", "Pieces", "build", "deploy", "initial_state", "make_phases", "presets"]


@dataclasses.dataclass(frozen=True)
class EETGConfig(base.GridConfig):
    """An EETG run (base.GridConfig's fields); saved as config.json."""


def presets() -> dict[str, EETGConfig]:
    """Named configurations: ``small`` (CPU, minutes) and ``paper`` (Table I budgets)."""
    return {"small": EETGConfig(**base.GRID_SMALL), "paper": EETGConfig(**base.GRID_PAPER)}


def make_phases(config: EETGConfig, pieces: Pieces) -> list[Phase]:
    """MAP-Elites then ARS, as resumable phases for run_io.run_phases; each chunk also
    evaluates the elites (ARS: the mean policy with them) on the fixed set."""
    (me_n, _), (ars_n, _) = config.me_plan(), config.ars_plan()
    pairs = [
        (pieces.map_elites.phase("map_elites", me_n, policy_of), fixed_eval.grid_tgs),
        (pieces.policy.phase("ars", ars_n, repertoire_of), fixed_eval.grid_policy),
    ]
    return fixed_eval.wrap_phases(pieces.fixed_eval, config.seed, pairs, config.fixed_eval_every)
