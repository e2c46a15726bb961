"""The transfer map: every elite TG of a repertoire in every cell of the grid.

``T[i, c, r]`` is the return of elite i (with the run's policy, or open loop) in cell c,
replication r, with the evaluation noise on the environment parameter. All elites meet
the same noisy worlds of a (cell, replication), so columns compare like with like. The
map is the prior of trial and error (ite.py) and the source of the type-oracle and
best-on-average baselines.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from eetg_jax import rollout as R
from eetg_jax import terrain

PRIORS = ("own", "type")


class Player:
    """Compiled episodes of genotypes in given worlds, open loop or under one shared
    policy: ``play(genotypes [B, 5], tasks, keys, cells, policy_params=None) -> [B]``
    returns, NaN where the simulation diverged. One compile per kind and batch size."""

    def __init__(self, env, policy_fn=None):
        self.env = env
        self._open_loop = R.make_rollout(env)
        self._policy = None if policy_fn is None else R.make_rollout(env, policy_fn=policy_fn,
                                                                      params_axis=(None, None))

    def rollout(self, with_policy: bool):
        if with_policy and self._policy is None:
            raise ValueError("this Player has no policy")
        return self._policy if with_policy else self._open_loop

    def play(self, genotypes, tasks, keys, cells, policy_params: Any = None) -> jax.Array:
        ro = self.rollout(policy_params is not None)
        args = (genotypes, tasks, keys, cells) + (() if policy_params is None else (policy_params,))
        res = ro(*args)
        return jnp.where(res.nan, jnp.nan, res.ret)


def transfer_map(player: Player, key, genotypes, replications: int, policy_params: Any = None,
                 cells=None, batch_size: int = 320) -> np.ndarray:
    """Returns T [E, C, R] for genotypes [E, 5] in cells [C] (default all 80).

    The E x C x R episodes run in batches of ``batch_size`` (the last one padded by
    wrapping, so there is one compile)."""
    if replications <= 0:
        raise ValueError(f"replications must be > 0, got {replications}")
    genotypes = jnp.asarray(genotypes, jnp.float32)
    cells = jnp.arange(terrain.NUM_CELLS, dtype=jnp.int32) if cells is None else jnp.asarray(cells, jnp.int32)
    e, c = genotypes.shape[0], cells.shape[0]
    world_cells = jnp.tile(cells, replications)  # world w = r * C + j
    tasks, keys = R.cell_batch(world_cells, key, noise=True)
    n = e * c * replications
    batch = min(batch_size, n)
    out = []
    for start in range(0, n, batch):
        idx = jnp.arange(start, start + batch) % n
        elite, world = idx // (c * replications), idx % (c * replications)
        task = jax.tree.map(lambda a: a[world], tasks)
        out.append(np.asarray(player.play(genotypes[elite], task, keys[world], world_cells[world], policy_params)))
    flat = np.concatenate(out)[:n].reshape(e, replications, c)
    return np.transpose(flat, (0, 2, 1))


def mean_map(t: np.ndarray) -> np.ndarray:
    """[E, C] mean over replications, ignoring NaN (NaN where all were NaN)."""
    with np.errstate(invalid="ignore"):
        s = np.nansum(t, axis=-1)
        n = np.sum(np.isfinite(t), axis=-1)
    return np.where(n > 0, s / np.maximum(n, 1), np.nan)


def prior_mean(t: np.ndarray, kind: str = "own") -> np.ndarray:
    """Prior expected return [80] of each elite from a full 80 x 80 map.

    ``own``: its own-cell return (M-BOA's prior: the repertoire's fitness, here under
    the deployed policy). ``type``: its mean over the 20 cells of its own type."""
    if kind not in PRIORS:
        raise ValueError(f"unknown prior {kind!r}; allowed: {', '.join(PRIORS)}")
    m = mean_map(t)
    if kind == "own":
        return np.diag(m).copy()
    v = terrain.NUM_VARIANTS
    typ = np.arange(terrain.NUM_CELLS) // v
    with np.errstate(invalid="ignore"):
        return np.array([np.nanmean(m[i, typ[i] * v:(typ[i] + 1) * v]) for i in range(m.shape[0])])


def gp_scales(t: np.ndarray, prior: np.ndarray, valid: np.ndarray) -> tuple[float, float, float]:
    """(amplitude, noise, floor) read off the map: the residual's spread over all cells,
    the spread between replications, and the lowest return seen."""
    m = mean_map(t)[valid]
    resid = m - prior[valid][:, None]
    amplitude = float(np.nanstd(resid)) if np.isfinite(resid).any() else 1.0
    amplitude = max(amplitude, 1e-3)
    reps = t[valid]
    within = float(np.sqrt(np.nanmean(np.nanvar(reps, axis=-1)))) if reps.shape[-1] > 1 else 0.0
    noise = max(within, 0.1 * amplitude)
    finite = t[np.isfinite(t)]
    floor = float(finite.min()) if finite.size else 0.0
    return amplitude, noise, floor
