"""Trial and error on unseen environments, against the choices that know more or less.

An unseen environment is a cell drawn with the evaluation noise on its parameter and a
fresh terrain key; the searcher is not told the cell. On the same environments:

* ``oracle``: the cell's own elite (the paper's deployment assumption);
* ``type_oracle``: knows the type, takes the elite best on average over its cells;
* ``best_average``: the one elite best on average over all 80 cells;
* ``random``: distinct random elites, the best after k trials;
* ``ite``: GP-UCB trial and error (ite.py), the best after k trials.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from eetg_jax import rollout as R
from eetg_jax.adapt import ite
from eetg_jax.adapt.transfer import Player, mean_map
from eetg_jax.envs.a1 import terrain

FIXED = ("oracle", "type_oracle", "best_average")
SEARCHES = ("ite", "random")


def unseen_envs(key, envs_per_cell: int, cells=None):
    """(cells [M], (tasks, terrain keys)) for M = len(cells) x envs_per_cell noisy worlds
    (cells: default all 80)."""
    cells = (
        jnp.arange(terrain.NUM_CELLS, dtype=jnp.int32)
        if cells is None
        else jnp.asarray(cells, jnp.int32)
    )
    cells = jnp.tile(cells, envs_per_cell)
    tasks, keys = R.cell_batch(cells, key, noise=True)
    return cells, (tasks, keys)


def make_trial_fn(player: Player, genotypes, policy_params: Any = None):
    """``trial(key, env, candidate) -> return``: one episode of elite ``candidate`` in one
    world ``env = (task, terrain key)``. The nominal cell handed to the env is the
    candidate's own (EETG's observation does not read it), never the true one."""
    ro = player.rollout(policy_params is not None)
    genotypes = jnp.asarray(genotypes, jnp.float32)
    extra = () if policy_params is None else (policy_params,)

    def trial(key, env, candidate):
        del key  # the world is fixed by env: trying the same elite twice gives its return again
        task, tkey = env

        def one(a):
            return jnp.asarray(a)[None]

        res = ro(
            genotypes[candidate][None], jax.tree.map(one, task), tkey[None], one(candidate), *extra
        )
        return res.ret[0]  # NaN for a failed simulation

    return trial


def fixed_choices(
    t: np.ndarray, valid: np.ndarray, cells: np.ndarray, map_cells=None
) -> dict[str, np.ndarray]:
    """Elite index per environment [M] of each fixed baseline, from the map T [80, C, R]
    over ``map_cells`` (default: the full 80 x 80 map)."""
    m = np.where(valid[:, None], mean_map(t), -np.inf)
    m = np.where(np.isfinite(m), m, -np.inf)
    v = terrain.NUM_VARIANTS
    col_type = (np.arange(terrain.NUM_CELLS) if map_cells is None else np.asarray(map_cells)) // v
    by_type = np.stack([m[:, col_type == k].mean(axis=1) for k in range(terrain.NUM_TYPES)], axis=1)
    types = cells // v
    return {
        "oracle": cells.astype(np.int32),
        "type_oracle": np.argmax(by_type, axis=0)[types].astype(np.int32),
        "best_average": np.full(cells.shape, np.argmax(m.mean(axis=1)), np.int32),
    }


def make_adaptation(trial_fn, config: ite.ITEConfig):
    """Jitted ``adaptation(key, params, envs, choices [3, M]) -> dict`` over M worlds:
    "ite" [M, N] best after k trials (plus "ite_tried" [M, N], "ite_candidate"),
    "random" [M, N], and the fixed baselines' returns [M] (NaN -> floor)."""

    def one_env(key, params, env, choices):
        k_ite, k_rand, k_fix = jax.random.split(key, 3)

        def fn(k, c):
            return trial_fn(k, env, c)

        state, m = ite.ite_run(k_ite, params, fn, config)
        rand, _ = ite.random_run(k_rand, params, fn, config.max_trials)
        fixed = jax.vmap(fn)(jax.random.split(k_fix, len(FIXED)), choices)
        fixed = jnp.where(jnp.isfinite(fixed), fixed, params.floor)
        out = {
            "ite": m["best_return"],
            "ite_tried": m["tried"],
            "ite_candidate": m["candidate"],
            "random": rand,
        }
        return {**out, **{name: fixed[i] for i, name in enumerate(FIXED)}}

    def adaptation(key, params, envs, choices):
        n = choices.shape[1]
        return jax.vmap(one_env, in_axes=(0, None, 0, 1))(
            jax.random.split(key, n), params, envs, choices
        )

    return jax.jit(adaptation)


def percent_of_oracle(
    types: np.ndarray, results: dict[str, np.ndarray]
) -> dict[str, dict[str, np.ndarray]]:
    """Per type: 100 x median(method) / median(oracle); a search gives one value per k.

    NaN where the oracle's median is not positive (a ratio would mean nothing)."""
    out = {}
    for k, name in enumerate(terrain.ENV_TYPES):
        sel = types == k
        ref = float(np.median(results["oracle"][sel]))
        row = {}
        for method in SEARCHES + FIXED:
            med = np.median(results[method][sel], axis=0)
            row[method] = (
                np.where(ref > 0, 100.0 * med / ref, np.nan)
                if ref > 0
                else np.full(np.shape(med), np.nan)
            )
        row["oracle_median"] = np.float64(ref)
        out[name] = row
    return out


def trials_to(pct_curve: np.ndarray, level: float = 90.0) -> int | None:
    """First k (1-based) with pct >= level, None if never within the budget."""
    hit = np.where(np.asarray(pct_curve) >= level)[0]
    return int(hit[0]) + 1 if hit.size else None
