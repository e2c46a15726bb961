"""Trial and error on unseen environments, against the choices that know more or less.

An unseen environment is a cell drawn with the evaluation noise on its parameter and a
fresh terrain key; the searcher is not told the cell. Every elite is played once in
every unseen world (transfer.world_returns): an episode is deterministic given its world,
so that table holds what any trial there returns, and every method below reads it:

* ``hindsight``: the best elite of the map on that world (the true oracle: no method
  that picks among the elites can beat it, so every % of it is <= 100);
* ``cell_elite``: the world's cell's own elite (the paper's deployment assumption);
* ``type_oracle``: knows the type, takes the elite best on average over its cells;
* ``best_average``: the one elite best on average over all the map's cells;
* ``random``: distinct random elites, the best within k trials;
* ``ite``: GP-UCB trial and error (ite.py), the best within k trials.

Trials are distinct episodes: neither search runs an elite twice in one world. The two
searches are compared at equal effort: at k, each has run k episodes (ITE without its
alpha stop). ITE's stop rule is reported beside them (``stop_rule``): the trials it runs
before it stops, and the % of the hindsight oracle it holds then.
"""

from __future__ import annotations

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from eetg_jax import rollout as R
from eetg_jax.adapt import ite
from eetg_jax.adapt.transfer import mean_map
from eetg_jax.envs.a1 import terrain

FIXED = ("cell_elite", "type_oracle", "best_average")
SEARCHES = ("ite", "random")
METHODS = SEARCHES + FIXED
GOAL_PCT = 90.0
GOAL_TRIALS = 5
LEVEL = 0.95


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
        "cell_elite": cells.astype(np.int32),
        "type_oracle": np.argmax(by_type, axis=0)[types].astype(np.int32),
        "best_average": np.full(cells.shape, np.argmax(m.mean(axis=1)), np.int32),
    }


def make_adaptation(config: ite.ITEConfig):
    """Jitted ``adaptation(key, params, table [M, K], choices [3, M]) -> dict`` over M
    worlds, ``table`` = transfer.world_returns: "ite" [M, N] best within k trials, all
    k run (no alpha stop; plus "ite_tried" [M, N], "ite_candidate"), "random" [M, N], the
    stop rule's "ite_stop_trials" [M] and "ite_at_stop" [M] (its best return when it
    stops: the same searches, cut there), the fixed baselines' returns [M] and
    "hindsight" [M] (NaN -> floor everywhere)."""
    every = dataclasses.replace(config, stop_early=False)

    def one_env(key, params, row, choices):
        k_ite, k_rand = jax.random.split(key)
        row = jnp.where(jnp.isfinite(row), row, params.floor)

        def fn(_, c):
            return row[c]  # the world's episode of elite c

        stopped, _ = ite.ite_run(k_ite, params, fn, config)
        _, m = ite.ite_run(k_ite, params, fn, every)
        rand, _ = ite.random_run(k_rand, params, fn, config.max_trials)
        out = {
            "ite": m["best_return"],
            "ite_tried": m["tried"],
            "ite_candidate": m["candidate"],
            "ite_stop_trials": stopped.num_trials,
            "ite_at_stop": stopped.best_return,
            "random": rand,
            "hindsight": jnp.max(jnp.where(params.valid, row, -jnp.inf)),
        }
        return {**out, **{name: row[choices[i]] for i, name in enumerate(FIXED)}}

    def adaptation(key, params, table, choices):
        n = table.shape[0]
        return jax.vmap(one_env, in_axes=(0, None, 0, 1))(
            jax.random.split(key, n), params, table, choices
        )

    return jax.jit(adaptation)


def curves(results: dict[str, np.ndarray], num_trials: int) -> dict[str, np.ndarray]:
    """Every method as [M, N]: the best within k trials (a fixed choice: the same at
    every k)."""
    out = {m: np.asarray(results[m], float) for m in SEARCHES}
    for m in FIXED:
        out[m] = np.repeat(np.asarray(results[m], float)[:, None], num_trials, axis=1)
    return out


def _quantiles(draws: np.ndarray) -> np.ndarray:
    """The interval of draws [B, N] per column; NaN where every draw is NaN (an oracle
    median <= 0 gives no ratio)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanquantile(draws, [(1 - LEVEL) / 2, (1 + LEVEL) / 2], axis=0)


def _pct(values: np.ndarray, oracle: np.ndarray) -> np.ndarray:
    """100 x median(values) / median(oracle) over the worlds axis (-2 of values [.., M,
    N], -1 of oracle [.., M]); NaN where the oracle's median is not positive."""
    ref = np.median(oracle, axis=-1)[..., None]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ref > 0, 100.0 * np.median(values, axis=-2) / ref, np.nan)


def percent_of_oracle(
    types: np.ndarray,
    results: dict[str, np.ndarray],
    num_resamples: int = 2000,
    seed: int = 0,
) -> dict[str, dict]:
    """Per type and method: 100 x median(method) / median(hindsight) after k = 1..N
    trials, (point [N], lower [N], upper [N]) with a bootstrap over the type's worlds
    (the same draws for every method, so their intervals pair), plus the bootstrap draws
    [B, N] per method ("draws") for difference intervals."""
    n = np.asarray(results["ite"]).shape[1]
    cur = curves(results, n)
    hind = np.asarray(results["hindsight"], float)
    rng = np.random.default_rng(seed)
    out = {}
    for k, name in enumerate(terrain.ENV_TYPES):
        sel = np.flatnonzero(types == k)
        idx = sel[rng.integers(0, sel.size, (num_resamples, sel.size))]
        row: dict = {"hindsight_median": float(np.median(hind[sel])), "draws": {}}
        for method, c in cur.items():
            draws = _pct(c[idx], hind[idx])  # [B, N]
            lo, hi = _quantiles(draws)
            row[method] = (_pct(c[sel], hind[sel]), lo, hi)
            row["draws"][method] = draws
        out[name] = row
    return out


def stop_rule(
    types: np.ndarray, results: dict[str, np.ndarray], num_resamples: int = 2000, seed: int = 0
) -> dict[str, dict[str, tuple[float, float, float]]]:
    """Per type, ITE's stop rule: "trials" (median trials run before it stops) and "pct"
    (100 x median best return at the stop / median hindsight), each (point, lower, upper)
    with a bootstrap over the type's worlds."""
    trials = np.asarray(results["ite_stop_trials"], float)
    at_stop = np.asarray(results["ite_at_stop"], float)[:, None]
    hind = np.asarray(results["hindsight"], float)
    rng = np.random.default_rng(seed)
    out = {}
    for k, name in enumerate(terrain.ENV_TYPES):
        sel = np.flatnonzero(types == k)
        idx = sel[rng.integers(0, sel.size, (num_resamples, sel.size))]
        t_lo, t_hi = _quantiles(np.median(trials[idx], axis=1)[:, None])[:, 0]
        p_lo, p_hi = _quantiles(_pct(at_stop[idx], hind[idx]))[:, 0]
        out[name] = {
            "trials": (float(np.median(trials[sel])), float(t_lo), float(t_hi)),
            "pct": (float(_pct(at_stop[sel], hind[sel])[0]), float(p_lo), float(p_hi)),
        }
    return out


def prior_error(types: np.ndarray, table: np.ndarray, prior: np.ndarray, valid: np.ndarray):
    """Per type, how well the transfer map's prior predicts the worlds' returns (table [M,
    K] of every elite in each world): the median over the type's worlds of the RMSE of
    prior - return and of the rank correlation, over the valid elites."""
    from scipy import stats

    t = np.asarray(table, float)[:, valid]
    pr = np.asarray(prior, float)[valid]
    floor = np.nanmin(t)
    t = np.where(np.isfinite(t), t, floor)
    rmse = np.sqrt(np.mean((t - pr) ** 2, axis=1))
    rank = np.array([stats.spearmanr(pr, row)[0] for row in t])
    return {
        name: {
            "rmse": float(np.median(rmse[types == k])),
            "rank_corr": float(np.median(rank[types == k])),
        }
        for k, name in enumerate(terrain.ENV_TYPES)
    }


def difference(row: dict, a: str, b: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pct(a) - pct(b), lower, upper), each [N], from one type's paired draws."""
    lo, hi = _quantiles(row["draws"][a] - row["draws"][b])
    return row[a][0] - row[b][0], lo, hi


def goal(pct: dict, ks=(1, 2, 3, 5)) -> dict:
    """The goal, against the hindsight oracle: ITE >= 90 % within 5 trials on every type,
    and above best-on-average and random at every k <= 5 (the interval of the difference
    above 0). Returns {"met": bool | None, "reasons": [str]} (None: fewer than 5 trials)."""
    n = len(next(iter(pct.values()))["ite"][0])
    if n < GOAL_TRIALS:
        return {"met": None, "reasons": [f"needs --trials >= {GOAL_TRIALS}, ran {n}"]}
    reasons = []
    for name, row in pct.items():
        p = row["ite"][0][GOAL_TRIALS - 1]
        if not (np.isfinite(p) and p >= GOAL_PCT):
            reasons.append(f"{name}: ITE at k={GOAL_TRIALS} is {p:.0f} % (< {GOAL_PCT:.0f})")
        for other in ("best_average", "random"):
            _, lo, _ = difference(row, "ite", other)
            below = [k for k in ks if k <= n and not lo[k - 1] > 0]
            if below:
                reasons.append(f"{name}: ITE not above {other} with an interval at k={below}")
    return {"met": not reasons, "reasons": reasons}
