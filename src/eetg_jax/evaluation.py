"""The paper's evaluation protocol (Sec. IV-A): the final TG(s) and policy(ies) deployed
in all 80 cells with Gaussian noise on the environment parameter, R replications.

A NaN episode (the simulation diverged, ``rollout.RolloutResult.nan``) is a failure: its
return stays NaN in the arrays (evaluation.npz also keeps a ``nan`` flag), it counts as a
fall (``fell`` = 1) that walked 0 m, and wherever returns are ranked or averaged (the
per-type medians of Table I, the claims' intervals, box plots, per-cell means) it scores
the lowest finite return observed on its environment type (``type_floor``; over every
algorithm where a table compares several): a failure ranks with the worst real episode,
not at 0, which a fall can undercut since returns can be negative. The number of NaN
episodes is reported beside the medians (evaluation.json, summary.json), never averaged
in silently.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from eetg_jax import multihost, scoring, sharding
from eetg_jax import rollout as R
from eetg_jax.envs.a1 import terrain
from eetg_jax.envs.a1.env import A1Env


def type_floor(*returns) -> np.ndarray:
    """[4] the lowest finite return of each type over the given arrays [80, K] (0 for a
    type with no finite episode: nothing to rank it against)."""
    out = np.zeros(terrain.NUM_TYPES)
    for t in range(terrain.NUM_TYPES):
        rows = slice(t * terrain.NUM_VARIANTS, (t + 1) * terrain.NUM_VARIANTS)
        v = np.concatenate([np.asarray(r, float)[rows].ravel() for r in returns])
        v = v[np.isfinite(v)]
        out[t] = v.min() if v.size else 0.0
    return out


def scored_returns(returns, floor=None) -> np.ndarray:
    """Returns [80, K] with each NaN episode (a failure) scored its type's ``floor`` [4]
    (default: type_floor of these returns)."""
    r = np.asarray(returns, float)
    floor = type_floor(r) if floor is None else np.asarray(floor, float)
    per_cell = np.repeat(floor, terrain.NUM_VARIANTS).reshape((-1,) + (1,) * (r.ndim - 1))
    return np.where(np.isnan(r), per_cell, r)


def nan_counts(returns) -> dict[str, int]:
    """NaN episodes per environment type of returns [80, K]."""
    n = np.isnan(np.asarray(returns)).reshape(terrain.NUM_TYPES, -1).sum(axis=1)
    return {name: int(n[i]) for i, name in enumerate(terrain.ENV_TYPES)}


def _spread(rollout_fn, mesh, params_axis=None, per_device: bool = False):
    """rollout_fn with its worlds over the mesh's devices (any batch size: shard_rollout
    pads it; ``per_device``: MuJoCo C, each process its own worlds), or unchanged
    without a mesh."""
    if mesh is None:
        return rollout_fn
    return sharding.shard_rollout(rollout_fn, mesh, params_axis, per_device)


# One jitted rollout per env (and network) and device count in a process, shared by every
# Deployment and check of them: a run's fixed evaluation, its final evaluation and the
# elite check then compile each batch shape once (the C backend's programs hold host
# callbacks, which the persistent compilation cache does not keep).
def open_loop_rollout(env: A1Env, num_devices: int = 1):
    """Open-loop episodes of ``env`` (``rollout.make_rollout(env)``), spread over
    ``num_devices``."""
    return _open_loop_rollout(env, int(num_devices))  # one cache key however it is called


def policy_rollout(env: A1Env, net, num_devices: int = 1):
    """Episodes of ``env`` under ``net`` with parameters ``(flat [B, P], normalizer)``."""
    return _policy_rollout(env, net, int(num_devices))


@functools.lru_cache(maxsize=16)
def _open_loop_rollout(env: A1Env, num_devices: int):
    mesh = sharding.device_mesh(num_devices, {})  # None for one; any batch (padded)
    per_device = R.resolve_backend(env.config) == "c"
    return _spread(R.make_rollout(env), mesh, per_device=per_device)


@functools.lru_cache(maxsize=16)
def _policy_rollout(env: A1Env, net, num_devices: int):
    mesh = sharding.device_mesh(num_devices, {})
    per_device = R.resolve_backend(env.config) == "c"
    ro = R.make_rollout(env, policy_fn=scoring.policy_fn(net), params_axis=(0, None))
    return _spread(ro, mesh, (0, None), per_device)


class Deployment:
    """Compiled evaluation of one env / policy architecture over fixed-size batches.

    ``evaluate(key, genotypes [80, 5], policy_params=None, per_cell=False)`` returns
    returns [80, R] (NaN for a NaN episode); with ``extras=True`` a dict of returns,
    distance_x (m walked along +x), fell (0/1: a fall or a NaN episode) and nan (0/1),
    each [80, R]. policy_params is ``(flat [P] or [80, P], normalizer)``; per_cell
    selects one parameter vector per cell (Ind. baselines). With ``num_devices > 1``
    each batch is spread over that many devices (of every process in a multi-process
    run; padded to a multiple of them).
    """

    def __init__(
        self,
        env: A1Env,
        net=None,
        replications: int = 20,
        batch_size: int = 320,
        num_devices: int = 1,
    ):
        self.env, self.net, self.replications = env, net, replications
        self.batch_size = min(batch_size, terrain.NUM_CELLS * replications)
        self._open_loop = open_loop_rollout(env, num_devices)
        if net is not None:
            self._policy = policy_rollout(env, net, num_devices)

    def evaluate(
        self,
        key,
        genotypes,
        policy_params: Any = None,
        per_cell: bool = False,
        extras: bool = False,
    ):
        return self.evaluate_on(self.draw(key), genotypes, policy_params, per_cell, extras)

    def draw(self, key) -> tuple:
        """The episodes ``key`` stands for: (cells [80 R], tasks, terrain keys), the 80
        cells ``replications`` times with their parameter noise; what ``evaluate`` runs."""
        cells = jnp.tile(jnp.arange(terrain.NUM_CELLS, dtype=jnp.int32), self.replications)
        tasks, keys = R.cell_batch(cells, key, noise=True)
        return cells, tasks, keys

    def evaluate_on(
        self,
        episodes: tuple,
        genotypes,
        policy_params: Any = None,
        per_cell: bool = False,
        extras: bool = False,
    ):
        """``evaluate`` on episodes drawn before (``draw``): the same set every call."""
        cells, tasks, keys = episodes
        n = terrain.NUM_CELLS * self.replications
        # Host copies: a run's state may be committed to its training mesh (an Ind. run's
        # (cells, pop) grid), and one program takes arrays of one mesh only.
        genotypes = jnp.asarray(multihost.to_host(genotypes))
        policy_params = multihost.to_host(policy_params)
        out = {"returns": [], "distance_x": [], "fell": [], "nan": []}
        for start in range(0, n, self.batch_size):
            idx = jnp.arange(start, start + self.batch_size) % n  # pad the last batch by wrapping
            c = cells[idx]
            args = (genotypes[c], jax.tree.map(lambda a, idx=idx: a[idx], tasks), keys[idx], c)
            if policy_params is None:
                res = self._open_loop(*args)
            else:
                flat, norm = policy_params
                flat = (
                    flat[c] if per_cell else jnp.broadcast_to(flat, (self.batch_size,) + flat.shape)
                )
                res = self._policy(*args, (flat, norm))
            fields = (
                ("returns", res.ret),
                ("distance_x", res.distance_x),
                ("fell", res.fell | res.nan),  # a NaN episode is a failure
                ("nan", res.nan),
            )
            for k, v in fields:
                out[k].append(np.asarray(v, np.float32))
        arrays = {
            k: np.concatenate(v)[:n].reshape(self.replications, terrain.NUM_CELLS).T
            for k, v in out.items()
        }
        return arrays if extras else arrays["returns"]


def per_type_medians(returns: np.ndarray, floor=None) -> dict[str, float]:
    """Median total reward per environment type over its 20 cells x R replications; a
    NaN episode scores its type's floor (scored_returns; see the module docstring)."""
    r = scored_returns(returns, floor).reshape(terrain.NUM_TYPES, terrain.NUM_VARIANTS, -1)
    return {name: float(np.median(r[i])) for i, name in enumerate(terrain.ENV_TYPES)}


def per_type_means(values: np.ndarray) -> dict[str, float]:
    """Mean per environment type (e.g. the fall rate from 0/1 flags)."""
    v = values.reshape(terrain.NUM_TYPES, terrain.NUM_VARIANTS, -1)
    return {name: float(np.mean(v[i])) for i, name in enumerate(terrain.ENV_TYPES)}


def fill_empty(genotypes: np.ndarray, fitnesses: np.ndarray) -> np.ndarray:
    """Genotypes [80, 5] for deployment: an empty cell (no elite) takes the best elite of
    its type, else of the whole grid."""
    out = np.array(genotypes, copy=True)
    ok = np.isfinite(fitnesses)
    if not ok.any():
        return out
    for c in np.where(~ok)[0]:
        t = c // terrain.NUM_VARIANTS
        same = [i for i in range(t * terrain.NUM_VARIANTS, (t + 1) * terrain.NUM_VARIANTS) if ok[i]]
        pool = same or list(np.where(ok)[0])
        out[c] = genotypes[max(pool, key=lambda i: fitnesses[i])]
    return out


WALK_SECONDS = 5.0
WALK_DISTANCE = 0.3  # m in WALK_SECONDS: a gait that walks, not a pronk in place


def elite_walk_check(
    env: A1Env,
    genotypes,
    fitnesses,
    seconds: float = WALK_SECONDS,
    min_distance: float = WALK_DISTANCE,
    seed: int = 0,
    num_devices: int = 1,
) -> dict:
    """Each cell's elite TG (empty cells: the type's best, as deployed) rolled out open
    loop for ``seconds`` in its own cell at the nominal parameter: the small preset's check
    (docs/choices.md, "The small preset").

    Returns the cells of the 60 non-beam cells whose elite walks ``min_distance`` or
    more, the beams (of 20) it stays on (does not fall), the median distance per type,
    and the per-cell distances and falls [80]. ``num_devices``: the run's (a run of
    several processes must spread the whole-episode rollout over all of them).
    """
    genotypes = fill_empty(np.asarray(genotypes), np.asarray(fitnesses))
    steps = int(round(seconds / env.config.ctrl_dt))
    cells = jnp.arange(terrain.NUM_CELLS, dtype=jnp.int32)
    tasks, keys = R.cell_batch(cells, jax.random.key(seed), noise=False)
    # the deployment's own open loop (compiled once per process) for a whole episode, else
    # the same over the walk's length; over the run's devices either way
    if steps != env.config.episode_steps:
        env = A1Env(dataclasses.replace(env.config, episode_seconds=seconds))
    res = open_loop_rollout(env, num_devices)(jnp.asarray(genotypes), tasks, keys, cells)
    dist, fell = np.asarray(res.distance_x), np.asarray(res.fell | res.nan)
    beam = np.arange(terrain.NUM_CELLS) // terrain.NUM_VARIANTS == terrain.NUM_TYPES - 1
    d = dist.reshape(terrain.NUM_TYPES, terrain.NUM_VARIANTS)
    return {
        "seconds": seconds,
        "min_distance": min_distance,
        "walking_non_beam": int(np.sum((dist >= min_distance) & ~beam)),
        "non_beam": int(np.sum(~beam)),
        "beams_stayed_on": int(np.sum(~fell & beam)),
        "beams": int(np.sum(beam)),
        "median_distance": {
            n: round(float(np.median(d[i])), 3) for i, n in enumerate(terrain.ENV_TYPES)
        },
        "distance": np.round(dist, 3).tolist(),
        "fell": fell.tolist(),
    }


def policy_beats_tg(median_policy: dict[str, float], median_tg: dict[str, float]) -> dict:
    """Types on which the policy's evaluation median beats the elite TGs' alone."""
    beats = {t: bool(median_policy[t] > median_tg[t]) for t in median_policy}
    return {"types_beaten": int(sum(beats.values())), "types": len(beats), "beats": beats}
