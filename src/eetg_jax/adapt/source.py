"""The one adapter between adaptation and the training code: loads what a finished run
left (elite TGs, their fitness, the policy). Everything else in ``adapt/`` sees only the
``Repertoire`` below, so a change of the run layout is a change here only."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from eetg_jax.envs.a1 import terrain

GRID_ALGORITHMS = ("eetg", "eetg_itr", "eetg_itr_policy")


@dataclasses.dataclass(frozen=True)
class Repertoire:
    """A finished run's repertoire and policy, ready to deploy.

    Attributes:
      env: the run's A1Env.
      policy_fn: ``policy_fn(policy_params, obs) -> action`` (rollout.make_rollout).
      policy_params: the trained policy (flat parameters, observation normaliser).
      genotypes: (80, 5) elite TG of each cell (an empty cell: the best of its type).
      fitness: (80,) MAP-Elites fitness, NaN for an empty cell.
      seed: the run's seed; eval_batch: its evaluation batch size.
    """

    env: Any
    policy_fn: Any
    policy_params: Any
    genotypes: np.ndarray
    fitness: np.ndarray
    seed: int
    eval_batch: int

    @property
    def filled(self) -> np.ndarray:
        return np.isfinite(self.fitness)


def load_repertoire(run_dir) -> Repertoire:
    """Loads a finished grid run (EETG or its ablations); ValueError / FileNotFoundError
    with one line saying what is missing otherwise."""
    from eetg_jax import driver, scoring
    from eetg_jax.algorithms.base import GridPolicyState
    from eetg_jax.evaluation import fill_empty

    path = Path(run_dir)
    if not (path / "config.json").exists():
        raise FileNotFoundError(f"{path} is not a run directory (no config.json)")
    if not (path / "summary.json").exists():
        raise ValueError(
            f"{path} has no finished repertoire (no summary.json: still running or stopped early; "
            "finish it with --resume)"
        )
    name, cfg = driver.load_run_config(path)
    if name not in GRID_ALGORITHMS:
        raise ValueError(
            f"{path} is a {name!r} run; "
            f"adaptation needs a grid of elites ({', '.join(GRID_ALGORITHMS)})"
        )
    pieces = driver.ALGORITHMS[name].build(cfg)
    state = driver.restore_state(path, cfg, pieces, name)
    assert isinstance(state, GridPolicyState)
    rep, pol = state.me.repertoire, state.ars
    fitness = np.asarray(rep.fitnesses, dtype=np.float32)
    fitness = np.where(np.isfinite(fitness), fitness, np.nan)  # the grid marks empty cells -inf
    if not np.isfinite(fitness).any():
        raise ValueError(f"{path}: the repertoire has no elite")
    assert fitness.shape == (terrain.NUM_CELLS,)
    net = cfg.policy.network(pieces.env)
    return Repertoire(
        pieces.env,
        scoring.policy_fn(net),
        (pol.policy_params, pol.normalizer),
        fill_empty(np.asarray(rep.genotypes), fitness),
        fitness,
        cfg.seed,
        cfg.eval_batch,
    )
