"""The transfer map: every elite TG of a repertoire in every cell of the grid.

``T[i, c, r]`` is the return of elite i (with the run's policy, or open loop) in cell c,
replication r, with the evaluation noise on the environment parameter. All elites meet
the same noisy worlds of a (cell, replication), so columns compare like with like. The
map is the prior of trial and error (ite.py) and the source of the type-oracle and
best-on-average baselines.
"""

from __future__ import annotations

import warnings
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from eetg_jax import rollout as R
from eetg_jax.envs.a1 import terrain

PRIORS = ("own", "type")


class Player:
    """Compiled episodes of genotypes in given worlds, open loop or under one shared
    policy: ``play(genotypes [B, 5], tasks, keys, cells, policy_params=None) -> [B]``
    returns, NaN where the simulation diverged. One compile per kind and batch size."""

    def __init__(self, env, policy_fn=None):
        self.env = env
        self._open_loop = R.make_rollout(env)
        self._policy = (
            None
            if policy_fn is None
            else R.make_rollout(env, policy_fn=policy_fn, params_axis=(None, None))
        )

    def rollout(self, with_policy: bool):
        if not with_policy:
            return self._open_loop
        if self._policy is None:
            raise ValueError("this Player has no policy")
        return self._policy

    def play(self, genotypes, tasks, keys, cells, policy_params: Any = None) -> jax.Array:
        ro = self.rollout(policy_params is not None)
        args = (genotypes, tasks, keys, cells) + (() if policy_params is None else (policy_params,))
        res = ro(*args)
        return res.ret  # NaN where the simulation diverged


def _play_pairs(
    player: Player, genotypes, elites, world_cells, tasks, keys, policy_params, batch: int
) -> np.ndarray:
    """Returns [n] of elite ``elites[i]`` in world i, in batches of ``batch`` (the last
    one padded by wrapping, so one compile per batch size)."""
    n = elites.shape[0]
    out = []
    for start in range(0, n, batch):
        idx = jnp.arange(start, start + batch) % n
        world = jnp.asarray(idx)
        task = jax.tree.map(lambda a, world=world: a[world], tasks)
        out.append(
            np.asarray(
                player.play(
                    genotypes[elites[world]], task, keys[world], world_cells[world], policy_params
                )
            )
        )
    return np.concatenate(out)[:n]


def transfer_map(
    player: Player,
    key,
    genotypes,
    replications: int,
    policy_params: Any = None,
    cells=None,
    batch_size: int = 320,
) -> np.ndarray:
    """Returns T [E, C, R] for genotypes [E, 5] in cells [C] (default all 80).

    The E x C x R episodes run in batches of ``batch_size`` (the last one padded by
    wrapping, so there is one compile)."""
    if replications <= 0:
        raise ValueError(f"replications must be > 0, got {replications}")
    genotypes = jnp.asarray(genotypes, jnp.float32)
    cells = (
        jnp.arange(terrain.NUM_CELLS, dtype=jnp.int32)
        if cells is None
        else jnp.asarray(cells, jnp.int32)
    )
    e, c = genotypes.shape[0], cells.shape[0]
    world_cells = jnp.tile(cells, replications)  # world w = r * C + j
    tasks, keys = R.cell_batch(world_cells, key, noise=True)
    n = e * c * replications
    idx = jnp.arange(n)
    elite, world = idx // (c * replications), idx % (c * replications)
    ret = _play_pairs(
        player,
        genotypes,
        elite,
        world_cells[world],
        jax.tree.map(lambda a: a[world], tasks),
        keys[world],
        policy_params,
        min(batch_size, n),
    )
    return np.transpose(ret.reshape(e, replications, c), (0, 2, 1))


def own_cell_returns(
    player: Player,
    key,
    genotypes,
    replications: int,
    policy_params: Any = None,
    batch_size: int = 320,
) -> np.ndarray:
    """[80, R]: elite i in its own cell i (noisy worlds): the diagonal of the full map,
    for a map over a subset of cells (``map_cells``)."""
    genotypes = jnp.asarray(genotypes, jnp.float32)
    world_cells = jnp.tile(
        jnp.arange(terrain.NUM_CELLS, dtype=jnp.int32), replications
    )  # r * 80 + i
    tasks, keys = R.cell_batch(world_cells, key, noise=True)
    # batch_size as given (padded by wrapping): pass the map's batch to share its compile
    ret = _play_pairs(
        player, genotypes, world_cells, world_cells, tasks, keys, policy_params, batch_size
    )
    return ret.reshape(replications, terrain.NUM_CELLS).T


def world_returns(
    player: Player, genotypes, envs, policy_params: Any = None, batch_size: int = 320
) -> np.ndarray:
    """[M, K]: every elite in every world ``envs = (tasks [M], terrain keys [M])``, one
    deterministic episode each: the returns a trial of that elite there gives (the
    trials, the baselines and the hindsight oracle all read this one table). The nominal
    cell handed to the env is the elite's own (EETG's observation does not read it),
    never the world's."""
    genotypes = jnp.asarray(genotypes, jnp.float32)
    tasks, keys = envs
    m, k = keys.shape[0], genotypes.shape[0]
    idx = jnp.arange(m * k)
    world, elite = idx // k, (idx % k).astype(jnp.int32)
    ret = _play_pairs(
        player,
        genotypes,
        elite,
        elite,  # the cell argument: the candidate's own
        jax.tree.map(lambda a: a[world], tasks),
        keys[world],
        policy_params,
        min(batch_size, m * k),
    )
    return ret.reshape(m, k)


def map_cells(key, per_type: int, exclude=None) -> np.ndarray:
    """[4 x per_type] cells, sorted: per_type distinct random variants of each type (all
    80 for per_type >= 20). Cells in ``exclude`` (the map's, when drawing the unseen
    worlds' cells) are taken only where a type has fewer than per_type others; without
    ``exclude``, or where the draw meets none of it, the cells are the same as without."""
    v = terrain.NUM_VARIANTS
    if per_type >= v:
        return np.arange(terrain.NUM_CELLS, dtype=np.int32)
    excluded = set() if exclude is None else {int(c) for c in np.asarray(exclude).ravel()}
    keys = jax.random.split(key, terrain.NUM_TYPES)
    picks = []
    for t in range(terrain.NUM_TYPES):
        order = (t * v + np.asarray(jax.random.permutation(keys[t], v))).tolist()
        ranked = [c for c in order if c not in excluded] + [c for c in order if c in excluded]
        picks.append(np.sort(ranked[:per_type]))
    return np.concatenate(picks).astype(np.int32)


def mean_map(t: np.ndarray) -> np.ndarray:
    """[E, C] mean over replications, ignoring NaN (NaN where all were NaN)."""
    with np.errstate(invalid="ignore"):
        s = np.nansum(t, axis=-1)
        n = np.sum(np.isfinite(t), axis=-1)
    return np.where(n > 0, s / np.maximum(n, 1), np.nan)


def prior_mean(t: np.ndarray, kind: str = "own", cells=None, own=None) -> np.ndarray:
    """Prior expected return [80] of each elite from a map T [80, C, R] over ``cells``
    (default: the full 80 x 80 map).

    ``own``: its own-cell return (M-BOA's prior: the repertoire's fitness, here under
    the deployed policy): the map's diagonal, or ``own`` [80, R] (own_cell_returns) for a
    map over a subset. ``type``: its mean over the map's cells of its own type."""
    if kind not in PRIORS:
        raise ValueError(f"unknown prior {kind!r}; allowed: {', '.join(PRIORS)}")
    m = mean_map(t)
    if kind == "own":
        return mean_map(np.asarray(own)) if own is not None else np.diag(m).copy()
    v = terrain.NUM_VARIANTS
    col_type = (np.arange(terrain.NUM_CELLS) if cells is None else np.asarray(cells)) // v
    typ = np.arange(m.shape[0]) // v
    with np.errstate(invalid="ignore"):
        return np.array([np.nanmean(m[i, col_type == typ[i]]) for i in range(m.shape[0])])


MIN_REPLICATIONS = 3  # the GP noise is the spread between replications: 2 hardly measure it


def gp_scales(t: np.ndarray, prior: np.ndarray, valid: np.ndarray) -> tuple[float, float, float]:
    """(amplitude, noise, floor) read off the map T [E, C, R]: the residual's spread over
    all cells, the spread between the map's R >= MIN_REPLICATIONS replications (measured,
    floored at 1e-3 x amplitude only to keep the GP solve well conditioned), and the
    lowest return seen."""
    if t.shape[-1] < MIN_REPLICATIONS:
        raise ValueError(
            f"the transfer map has {t.shape[-1]} replication(s); the GP noise is measured from "
            f"them: allowed >= {MIN_REPLICATIONS} (adapt --replications)"
        )
    m = mean_map(t)[valid]
    resid = m - prior[valid][:, None]
    amplitude = float(np.nanstd(resid)) if np.isfinite(resid).any() else 1.0
    amplitude = max(amplitude, 1e-3)
    with warnings.catch_warnings():  # a (elite, cell) with < 2 finite episodes: NaN, skipped
        warnings.simplefilter("ignore", RuntimeWarning)
        var = np.nanvar(t[valid], axis=-1, ddof=1)
    within = float(np.sqrt(np.nanmean(var))) if np.isfinite(var).any() else 0.0
    noise = max(within, 1e-3 * amplitude)
    finite = t[np.isfinite(t)]
    floor = float(finite.min()) if finite.size else 0.0
    return amplitude, noise, floor
