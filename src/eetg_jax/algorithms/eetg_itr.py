"""EETG ablations (paper Sec. IV-C, Fig. 4): K alternating MAP-Elites and ARS phases.

* EETG Itr.: MAP-Elites evaluates open-loop TGs, as in EETG.
* EETG Itr.+Policy: MAP-Elites evaluates each TG under the latest policy.

The grid and the policy (with its normaliser) are carried across iterations; the total
budget is EETG's, split equally over the K iterations (the random initialisation of
MAP-Elites belongs to the first one). Composed of EETG's stages, K times.
"""

from __future__ import annotations

import dataclasses

from eetg_jax import qd
from eetg_jax.algorithms import base, fixed_eval
from eetg_jax.algorithms.grid import GridPieces as Pieces
from eetg_jax.algorithms.grid import build_grid, repertoire_of
from eetg_jax.algorithms.grid import deploy_grid_run as deploy
from eetg_jax.algorithms.grid import grid_initial_state as initial_state
from eetg_jax.algorithms.planning import NUM_CELLS
from eetg_jax.algorithms.policy_stages import policy_of
from eetg_jax.config import EnvConfig
from eetg_jax.run_io import Phase

__all__ = ["ItrConfig", "Pieces", "build", "deploy", "initial_state", "make_phases", "presets"]


@dataclasses.dataclass(frozen=True)
class ItrConfig(base.GridConfig):
    """A grid run plus the number of iterations and whether ME runs under the policy.

    ``me_plan`` and ``ars_plan`` are per iteration.
    """

    me: qd.MEConfig = qd.MEConfig(batch_size=32, qd_offset=-100.0)
    iterations: int = 2
    with_policy: bool = False

    def me_plan(self) -> tuple[int, int]:
        seeded = self.me.num_init_cells(NUM_CELLS)
        steps = max(0, (self.tg_episodes - seeded) // self.me.batch_size)
        return base.chunk_plan(steps // self.iterations, self.me_chunk)

    def ars_plan(self) -> tuple[int, int]:
        iters = self.policy_episodes // (2 * self.ars.num_directions)
        return base.chunk_plan(iters // self.iterations, self.ars_chunk)


def presets(with_policy: bool) -> dict[str, ItrConfig]:
    """EETG's presets, but a small ME batch of 32 so each of the K=2 iterations gets steps."""
    return {
        # ARS chunks of 2: each of the K rounds plans whole chunks, and chunks of 4 left
        # 154 of `make baselines`' 922 policy episodes unspent (14 iterations a round).
        "small": ItrConfig(
            env=EnvConfig(episode_seconds=base.EPISODE_SECONDS),
            with_policy=with_policy,
            ars_chunk=2,
        ),
        "paper": ItrConfig(**base.GRID_PAPER, with_policy=with_policy),
    }


def build(cfg: ItrConfig) -> Pieces:
    return build_grid(cfg, policy_scoring=cfg.with_policy)


def make_phases(cfg: ItrConfig, pieces: Pieces) -> list[Phase]:
    """[MAP-Elites i, ARS i] for i = 1..K, as resumable phases; only the first of each
    initialises its state."""
    (me_n, _), (ars_n, _) = cfg.me_plan(), cfg.ars_plan()
    # The fixed set sees the elites as MAP-Elites scores them: under the policy or alone.
    tgs = fixed_eval.grid_tgs_under_policy if cfg.with_policy else fixed_eval.grid_tgs
    pairs = []
    for i in range(cfg.iterations):
        first = i == 0
        me = pieces.map_elites.phase(f"map_elites_{i + 1}", me_n, policy_of, first=first)
        pairs.append((me, tgs))
        ars_phase = pieces.policy.phase(f"ars_{i + 1}", ars_n, repertoire_of, start=first)
        pairs.append((ars_phase, fixed_eval.grid_policy))
    return fixed_eval.wrap_phases(pieces.fixed_eval, cfg.seed, pairs, cfg.fixed_eval_every)
