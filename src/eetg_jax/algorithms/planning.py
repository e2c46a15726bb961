"""How a stage's work is laid out: steps scanned into chunks (``scan_last``), one copy
per cell (``stack_cells``), and the device mesh a run's rollouts are spread over."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from eetg_jax import sharding
from eetg_jax.envs.a1 import terrain
from eetg_jax.es import ars

NUM_CELLS = terrain.NUM_CELLS
# Per-step counts a chunk's history row sums: episodes, and those whose simulation
# produced NaN (they score NaN: never in the grid, dropped by ARS, worst for CMA-ES).
EPISODE_COUNTS = ("evaluations", "nan_episodes")


def scan_last(step: Callable, key, state, num_steps: int):
    """num_steps ``step(key, state) -> (state, metrics)`` in one lax.scan; returns
    (state, the last step's metrics with the episode counts "evaluations" and
    "nan_episodes" summed over the steps)."""
    state, metrics = jax.lax.scan(lambda s, k: step(k, s), state, jax.random.split(key, num_steps))
    last = jax.tree.map(lambda a: a[-1], metrics)
    for k in EPISODE_COUNTS:
        last[k] = jnp.sum(metrics[k])
    return state, last


def cells_per_call(env, worlds_per_cell: int, mesh=None) -> int | None:
    """How many cells of a per-cell stage (Ind.) one rollout holds: None for all 80 at once
    (MJX, whose batch a GPU wants whole; a run on a device mesh, whose processes split the
    cells among them), else, on MuJoCo C, the most cells that divide the 80 (one shape, one
    compile) and keep a C call within ``rollout_c.WORLDS_PER_CALL`` worlds (at least one).
    (Groups on a mesh are not tried: C on a mesh is one device a process, which only the
    multi-process job of tests/test_distributed.py exercises.)"""
    from eetg_jax import episode, rollout_c  # the C path only where it is used

    if mesh is not None or episode.resolve_backend(env.config) != "c":
        return None
    limit = max(1, rollout_c.WORLDS_PER_CALL // worlds_per_cell)
    group = max(g for g in range(1, NUM_CELLS + 1) if NUM_CELLS % g == 0 and g <= limit)
    return None if group == NUM_CELLS else group


def map_cells(fn: Callable, xs, group: int | None = None):
    """``fn`` over the leading [80] cell axis of every leaf of the tuple ``xs``, vmapped
    (cells onto the mesh's "cells" axis, where there is one): all at once, or with
    ``group`` in sequential groups of that many cells (a ``lax.scan`` over vmapped
    groups; group i holds cells i, i + 80 / group, ..., strided, so that a group would lie
    evenly over a mesh that splits the cells in blocks). The same numbers, a bounded batch."""
    each = jax.vmap(fn, spmd_axis_name=sharding.CELLS)
    if group is None:
        return each(*xs)
    n = NUM_CELLS // group

    def split(a):  # [80, ...] -> [n, group, ...], row i = cells i, i + n, ...
        return jnp.swapaxes(a.reshape((group, n) + a.shape[1:]), 0, 1)

    def join(a):  # the inverse
        return jnp.swapaxes(a, 0, 1).reshape((NUM_CELLS,) + a.shape[2:])

    _, ys = jax.lax.scan(lambda c, x: (c, each(*x)), None, jax.tree.map(split, xs))
    return jax.tree.map(join, ys)


def stack_cells(tree, n: int = NUM_CELLS):
    """Every leaf broadcast along a new leading [n] axis (one copy per cell)."""
    return jax.tree.map(lambda a: jnp.broadcast_to(a, (n,) + jnp.shape(a)), tree)


def device_mesh(num_devices: int, sizes: dict[str, int], independent: bool = False):
    """The mesh a run's rollouts are spread over (None for one device): it must divide
    every batch in ``sizes``; Ind. runs lay their 80 cells along a "cells" axis."""
    return sharding.device_mesh(num_devices, sizes, cells=NUM_CELLS if independent else 1)


def ars_sizes(config: ars.ARSConfig, independent: bool = False) -> dict[str, int]:
    """The rollout batch of one ARS iteration, named as the config spells it."""
    rollouts = 2 * config.num_directions
    if independent:
        return {f"{NUM_CELLS} cells x 2 x ars.num_directions": NUM_CELLS * rollouts}
    return {"2 x ars.num_directions": rollouts}
