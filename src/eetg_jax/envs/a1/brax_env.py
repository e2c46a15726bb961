"""The 4 x 20 grid as a ``brax.envs.Env``: brax's ``ppo.train`` and its wrappers (vmap,
episode, auto-reset) run on the project's A1 unchanged.

``reset(rng)`` draws one world: a cell (uniform over ``cells``, by default all 80), the
paper's parameter noise (one cell width, terrain.cell_task) and the terrain key; the
world is then ``A1Env.reset`` of that cell, so its heightfield, ramp, TG and Enc. one-hot
are those of ``rollout.make_rollout`` on the same (cell, task, key). ``step`` is
``A1Env.step``: the PMTG action (12 foot-position residuals + 4 per-leg frequency
offsets, in [-1, 1]), the same reward and termination.

A world's state is split in two. ``info["world"]`` holds what never changes over an
episode (its heightfield, TG, task and cell: WORLD_FIELDS); ``pipeline_state`` holds the rest
of A1Env's EnvState (mjx.Data, TG phases, foot targets, running reward sums), those fields
emptied. brax's AutoResetWrapper puts a done world's first ``pipeline_state`` and ``obs`` back
and leaves ``info`` alone, so the world restarts whole, on its own terrain and cell. It does
not draw a new world: a batch keeps its worlds until it is reset, which ``ppo.train`` does
after every epoch when ``num_resets_per_eval > 0``, and algorithms/ppo_pmtg.py at every
chunk. The split also keeps a copy of each heightfield out of auto-reset's
``first_pipeline_state`` and its select at every step (8,181 floats a world).

Bit for bit: one episode through ``brax.envs.training.wrap`` gives the return of
``rollout.make_rollout`` on the same (cell, task, key) and policy once XLA's
while-loop-invariant-code-motion pass is off; with it on (the default), the two programs'
loop nests differ (brax's EpisodeWrapper wraps each step in a scan of ``action_repeat``),
the pass hoists their loop-invariant work differently, and the episodes part by float32
rounding from the second control step on, which contact then grows (tests/test_brax_env.py:
returns within 7e-5 relative after 2 s on its 8 worlds).
"""

from __future__ import annotations

import dataclasses
from typing import Any, cast

import jax
import jax.numpy as jnp
from brax.envs import base as brax_base

from eetg_jax import tg
from eetg_jax.config import EnvConfig
from eetg_jax.envs.a1 import terrain
from eetg_jax.envs.a1.env import A1Env

# What of A1Env's EnvState is the world and never changes over an episode: kept in
# ``info["world"]``, beside the dynamic state in ``pipeline_state``.
WORLD_FIELDS = ("hfield", "genotype", "task", "cell")
# Per-step metrics beside the reward terms (summed over an episode by EpisodeWrapper).
STEP_METRICS = ("distance_x", "nan")


class GridEnv(brax_base.Env):
    """One world of the grid per ``reset``; vmap it (brax's VmapWrapper) for a batch.

    Args:
      config: the A1's config. Its ``backend`` must be "mjx" or "auto" (taken as MJX):
        brax steps each world one control step at a time, which only MJX does.
      genotypes: the TG, [5] for every cell or [80, 5], cell c's TG.
      cells: the cells a reset draws from (uniformly); default all 80.
      noise: the paper's Gaussian noise of one cell width on the parameter.
    """

    def __init__(
        self,
        config: EnvConfig,
        genotypes,
        cells=None,
        noise: bool = True,
    ):
        if config.backend == "c":
            raise ValueError(
                "GridEnv: env.backend=c; brax steps worlds one control step at a time, which "
                "only MJX does (use env.backend=mjx)"
            )
        self.a1 = A1Env(dataclasses.replace(config, backend="mjx"))
        g = jnp.asarray(genotypes, jnp.float32)
        if g.shape not in ((tg.GENOTYPE_SIZE,), (terrain.NUM_CELLS, tg.GENOTYPE_SIZE)):
            raise ValueError(f"GridEnv: genotypes of shape {g.shape}; allowed (5,) or (80, 5)")
        self.genotypes = jnp.broadcast_to(g, (terrain.NUM_CELLS, tg.GENOTYPE_SIZE))
        cells = range(terrain.NUM_CELLS) if cells is None else cells
        self.cells = jnp.asarray(cells, jnp.int32).reshape(-1)
        if self.cells.size == 0 or not bool(
            jnp.all((self.cells >= 0) & (self.cells < terrain.NUM_CELLS))
        ):
            raise ValueError(f"GridEnv: cells {cells!r}; allowed: a non-empty set of 0..79")
        self.noise = noise

    # ----------------------------------------------------------------- worlds
    def draw(self, rng: jax.Array) -> tuple[jax.Array, terrain.EnvTask, jax.Array]:
        """(cell, task, terrain key) of the world ``rng`` stands for: what ``reset``
        hands A1Env.reset, and what rollout.make_rollout takes to run the same episode."""
        key = _typed(rng)
        k_cell, k_noise, k_terrain = jax.random.split(key, 3)
        cell = self.cells[jax.random.randint(k_cell, (), 0, self.cells.shape[0])]
        return cell, terrain.cell_task(cell, k_noise, self.noise), k_terrain

    def reset_world(self, cell, task: terrain.EnvTask, key: jax.Array) -> brax_base.State:
        """The brax State of a given world (cell, task, terrain key)."""
        s = self.a1.reset(self.genotypes[cell], task, key, cell)
        metrics: dict[str, jax.Array] = dict.fromkeys(
            (*self.a1.reward_terms(), *STEP_METRICS), jnp.zeros((), jnp.float32)
        )
        world = {f: getattr(s, f) for f in WORLD_FIELDS}
        return brax_base.State(_dynamic(s), s.obs, s.reward, s.done, metrics, {"world": world})

    # ------------------------------------------------------------- brax's Env
    def reset(self, rng: jax.Array) -> brax_base.State:
        return self.reset_world(*self.draw(rng))

    def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
        # pipeline_state holds A1Env's dynamic EnvState (brax types it as its own State)
        prev = cast(Any, state.pipeline_state).replace(**state.info["world"])
        s = self.a1.step(prev, action)
        # brax's EpisodeWrapper sums metrics over an episode: per-step values, each reward
        # term as the change of A1Env's running sum (which auto-reset restores to 0).
        metrics = {k: s.metrics[k] - prev.metrics[k] for k in self.a1.reward_terms()}
        metrics["distance_x"] = s.data.qpos[0] - prev.data.qpos[0]
        metrics["nan"] = s.nan - prev.nan  # 1 at the step the simulation diverged
        return state.replace(  # pyright: ignore[reportAttributeAccessIssue]  # flax adds replace
            pipeline_state=_dynamic(s), obs=s.obs, reward=s.reward, done=s.done, metrics=metrics
        )

    @property
    def observation_size(self) -> int:
        return self.a1.observation_size

    @property
    def action_size(self) -> int:
        return self.a1.action_size

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def episode_steps(self) -> int:
        """Control steps of the project's episode: brax's ``episode_length``."""
        return self.a1.config.episode_steps


def _dynamic(s):
    """An EnvState without its world (WORLD_FIELDS emptied): what changes over an episode."""
    return s.replace(**{f: jnp.zeros((0,)) for f in WORLD_FIELDS})


def _typed(rng: jax.Array) -> jax.Array:
    """A typed PRNG key from brax's raw uint32 [2] (jax.random.PRNGKey) or a typed one."""
    if jnp.issubdtype(rng.dtype, jax.dtypes.prng_key):
        return rng
    return jax.random.wrap_key_data(rng)
