"""Multi-task MAP-Elites (EETG, paper Sec. III-A) over a TaskGrid of cells and genotypes;
it imports nothing of the robot (envs/, tg.py)."""

from eetg_jax.qd.emitters import iso_line_dd, sample_filled, select_parents, select_targets
from eetg_jax.qd.grid import TaskGrid
from eetg_jax.qd.map_elites import (
    MEConfig,
    MEState,
    ScoringFn,
    me_init,
    me_scan,
    me_step,
    step_keys,
)
from eetg_jax.qd.repertoire import Repertoire, add, init_repertoire, qd_metrics

__all__ = [
    "MEConfig",
    "MEState",
    "Repertoire",
    "ScoringFn",
    "TaskGrid",
    "add",
    "init_repertoire",
    "iso_line_dd",
    "me_init",
    "me_scan",
    "me_step",
    "qd_metrics",
    "sample_filled",
    "select_parents",
    "select_targets",
    "step_keys",
]
