"""ARS's update at the small budgets: signal or drift? (docs/choices.md, "ARS: signal or
drift at the small budgets")

At one point of a grid run's ARS (its start, as ``ars_start`` makes it with the run's own
key; those parameters with the last normaliser, "start+norm"; or a kept checkpoint), N
directions delta_k are drawn once and the antithetic differences
d_k = r(theta + nu delta_k) - r(theta - nu delta_k) are measured with the SAME deltas on
three sets of episodes:

  * A: each direction in a cell drawn uniformly among the filled cells of one half of the
    4 x 20 grid (the even columns, variants 0, 2, ..., 18 of every type), with that cell's
    elite TG and training noise (the run's ``ars_noise``), as in training;
  * B: the same for the other half (the odd columns), with its own keys: disjoint cells;
  * C: A's cells, with other parameter-noise and terrain keys.

If the update follows a gradient, d^A and d^B agree over the directions (their covariance
is 4 nu^2 <G_A, G_B>, G the gradient of the expected return); if it is drift, they are
unrelated. Reported per noise_std (the same deltas, cells and keys at each):

  * corr(d^A, d^B) and corr(d^A, d^C), Pearson, with a 95 % Fisher-z interval;
  * the cosine between the gradient estimates g = sum_k d_k delta_k of two sets (all N
    directions), and between the V2-t steps as ``ars.ars_update`` makes them (top b by
    max(r+, r-), b / N the run's own top_directions / num_directions), beside their
    reference under pure noise: the same cosines with set B's directions permuted (no
    shared signal; the mean and 95 % range over permutations);
  * the fall flips: directions whose + and - rollouts differ in falling, their fraction,
    their share of sum d^2, and corr(d^A, d^B) over the directions without one;
  * with rho = corr(d^A, d^B) and a shared signal s_k plus independent noise (d = s + n),
    a step of N directions has a component along the shared gradient sqrt(N rho /
    (1 + rho)) of its standard deviations above zero: N = s^2 (1 + rho) / rho directions
    give s of them;
  * the training step itself (``preset_steps``): random subsets of the run's own
    num_directions (16) of the N directions, V2-t's step from set A's returns with the
    run's step size, its norm (the history's ars/update_norm), the cosine of A's and B's
    steps, and its first-order gain in return measured on B (sum_k c_k d^B_k / (2 nu));
  * per point, corr(d^A) between two noise_stds (the same deltas, cells and keys): near 1
    where the return responds smoothly to the perturbation's size;
  * the held-out check (``line_check``, ``--line-norms``): theta moved by 0.1, 0.3, 1.0
    along A's V2-t step of all N directions and along a random direction, each rolled
    out on B's episodes beside theta: the paired change of return against the
    first-order prediction, and the return of theta itself there (so also what
    exploring at that noise_std costs: the perturbed pairs' mean less theta's).

At ``--directions`` N the perturbed rollouts are 2 x 3 x N episodes a noise_std, one
rollout call, and the held-out check (1 + 2 x 3) x N more (MuJoCo C at the run's solver
unless ``--set`` says otherwise).

    python experiments/ars_signal.py results/eetg-small-s0 --points start,last \\
        --noise-stds 0.005,0.02,0.05 --json out.json --md out.md [--set env.solver_iterations=10]

The run directory is read, never written. The physics is the run's own config.json's
(backend, solver) unless ``--set`` overrides it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from scipy import stats

from eetg_jax import config as cfgmod
from eetg_jax import driver, qd, scoring
from eetg_jax import rollout as R
from eetg_jax.algorithms.base import GridPolicyState
from eetg_jax.algorithms.policy_stages import ars_start
from eetg_jax.algorithms.registry import ALGORITHMS
from eetg_jax.envs.a1 import terrain
from eetg_jax.es import ars
from eetg_jax.run_io import POLICY_OPTIMISATION, RunDir, _as_fresh, phase_keys
from eetg_jax.utils import enable_compile_cache, machine

SETS = ("a", "b", "c")  # A: even columns; B: odd columns; C: A's cells, other keys
Z95 = 1.959963984540054


# ------------------------------------------------------------------ the cells
def half_masks() -> tuple[np.ndarray, np.ndarray]:
    """[80] bool masks of the two halves: even and odd columns (variants) of every type,
    so each half holds 10 cells of each of the 4 types."""
    variant = np.arange(terrain.NUM_CELLS) % terrain.NUM_VARIANTS
    even = variant % 2 == 0
    return even, ~even


def draw_sets(key: jax.Array, filled: jax.Array, num_directions: int):
    """(cells [3, N] int32, episode keys [3]) of the sets A, B and C: each direction's
    cell drawn uniformly among the filled cells of its half (all of the half when none
    is filled), C on A's cells; every set with its own episode key."""
    k_a, k_b, e_a, e_b, e_c = jax.random.split(key, 5)
    even, odd = (jnp.asarray(m) for m in half_masks())

    def draw(k, half):
        mask = filled & half
        return qd.sample_filled(k, jnp.where(jnp.any(mask), mask, half), num_directions)

    cells_a = draw(k_a, even)
    cells = jnp.stack([cells_a, draw(k_b, odd), cells_a])
    return cells, jnp.stack([e_a, e_b, e_c])


# ------------------------------------------------------------------ the episodes
def make_pair_fn(env, net, noise: bool = True, num_steps: int | None = None):
    """The jitted measurement: ``pairs(theta, normalizer, deltas [N, P], noise_std,
    genotypes [S, N, 5], cells [S, N], keys [S]) -> (r+, r-, fell+, fell-)``, each
    [S, N]. Set s's direction k rolls theta +- noise_std delta_k out in cell cells[s, k]
    with that TG, parameter noise and terrain key drawn from keys[s] as ARS's evaluation
    draws them (scoring.make_ars_evaluate_fn: rollout.cell_batch of the set's cells),
    shared by the + and - rollouts. All 2 S N episodes are one rollout call."""
    ro = R.make_rollout(env, num_steps, scoring.policy_fn(net), params_axis=(0, None))

    def pairs(theta, normalizer, deltas, noise_std, genotypes, cells, keys):
        s, n = cells.shape
        tasks, tkeys = jax.vmap(lambda c, k: R.cell_batch(c, k, noise))(cells, keys)

        def flat2(a):  # [S, N, ...] -> [2 S N, ...]: the + rollouts, then the - ones
            a = a.reshape((s * n,) + a.shape[2:])
            return jnp.concatenate([a, a], axis=0)

        step = noise_std * jnp.tile(deltas, (s, 1))
        params = jnp.concatenate([theta + step, theta - step], axis=0)
        res = ro(
            flat2(genotypes),
            jax.tree.map(flat2, tasks),
            flat2(tkeys),
            flat2(cells),
            (params, normalizer),
        )
        ret, fell = res.ret.reshape(2, s, n), res.fell.reshape(2, s, n)
        return ret[0], ret[1], fell[0], fell[1]

    return jax.jit(pairs)


def make_line_fn(env, net, noise: bool = True, num_steps: int | None = None):
    """The jitted held-out check: ``line(params [L, P], normalizer, genotypes [N, 5],
    cells [N], key) -> (returns, fell)`` [L, N]: each of the L parameter vectors on the
    same N episodes (cells, parameter noise and terrain keys drawn from ``key`` as
    ``make_pair_fn`` draws a set's), one rollout call."""
    ro = R.make_rollout(env, num_steps, scoring.policy_fn(net), params_axis=(0, None))

    def line(params, normalizer, genotypes, cells, key):
        tasks, tkeys = R.cell_batch(cells, key, noise)
        num, n = params.shape[0], cells.shape[0]

        def rep(a):  # [N, ...] -> [L N, ...], parameter vector l on rows l N .. (l + 1) N - 1
            return jnp.concatenate([a] * num, axis=0)

        res = ro(
            rep(genotypes),
            jax.tree.map(rep, tasks),
            rep(tkeys),
            rep(cells),
            (jnp.repeat(params, n, axis=0), normalizer),
        )
        return res.ret.reshape(num, n), res.fell.reshape(num, n)

    return jax.jit(line)


# ------------------------------------------------------------------ the statistics
def pearson(x: np.ndarray, y: np.ndarray) -> dict:
    """Pearson r of finite pairs with its 95 % Fisher-z interval (None where undefined)."""
    ok = np.isfinite(x) & np.isfinite(y)
    x, y, n = x[ok], y[ok], int(ok.sum())
    if n < 4 or np.std(x) == 0 or np.std(y) == 0:
        return {"r": None, "lo": None, "hi": None, "n": n}
    r = float(np.clip(np.corrcoef(x, y)[0, 1], -1.0, 1.0))
    if abs(r) == 1.0:
        return {"r": r, "lo": r, "hi": r, "n": n}
    z, se = math.atanh(r), 1.0 / math.sqrt(n - 3)
    return {"r": r, "lo": math.tanh(z - Z95 * se), "hi": math.tanh(z + Z95 * se), "n": n}


def cosine(u: np.ndarray, v: np.ndarray) -> float | None:
    nu, nv = np.linalg.norm(u), np.linalg.norm(v)
    return float(u @ v / (nu * nv)) if nu > 0 and nv > 0 else None


@jax.jit
def _gram(deltas):
    return deltas @ deltas.T


def ars_steps(deltas, r_plus, r_minus, config: ars.ARSConfig):
    """[S, P] V2-t steps of each set, as ars.ars_update makes them from theta = 0."""
    theta = jnp.zeros(deltas.shape[1], jnp.float32)

    def one(rp, rm):
        return ars.ars_update(theta, deltas, jnp.concatenate([rp, rm]), config)[0]

    return np.asarray(jax.jit(jax.vmap(one))(jnp.asarray(r_plus), jnp.asarray(r_minus)))


def _quad(gram, a, b):
    """<sum_k a_k delta_k, sum_k b_k delta_k> = a gram b for coefficient rows a, b
    [..., N], by matrix products ([..., N] intermediates, never [..., N, N])."""
    return np.sum((a @ gram) * b, axis=-1)


def _gram_cos(gram, a, b):
    """cosine(sum_k a_k delta_k, sum_k b_k delta_k) for coefficient rows a, b [..., N]."""
    ab, aa, bb = _quad(gram, a, b), _quad(gram, a, a), _quad(gram, b, b)
    return ab / np.sqrt(np.maximum(aa * bb, 1e-300))


def v2t_coefficients(r_plus, r_minus, config: ars.ARSConfig) -> np.ndarray:
    """[..., N] coefficients c of V2-t's step c @ deltas, as ars.ars_update makes it:
    alpha / (b sigma_R) (r+ - r-) on the top b valid directions (by max(r+, r-), or by
    |r+ - r-| / 2 with ``rank_by="spread"``), 0 elsewhere; sigma_R the std of the 2b
    selected returns (pair-centred for "spread"), 1 where it is 0."""
    r_plus, r_minus = np.asarray(r_plus, np.float64), np.asarray(r_minus, np.float64)
    valid = np.isfinite(r_plus) & np.isfinite(r_minus)
    score = np.maximum(r_plus, r_minus)
    mid = 0.5 * (r_plus + r_minus)
    if config.rank_by == "spread":
        score = score - mid
    score = np.where(valid, score, -np.inf)
    order = np.argsort(-score, axis=-1, kind="stable")[..., : config.top_directions]
    sel = np.zeros_like(valid)
    np.put_along_axis(sel, order, np.take_along_axis(valid, order, -1), -1)
    both = np.concatenate([r_plus, r_minus], -1)
    if config.rank_by == "spread":
        both = both - np.concatenate([mid, mid], -1)
    sel2 = np.concatenate([sel, sel], -1)
    b = sel.sum(-1)
    m = np.where(sel2, both, 0.0).sum(-1) / np.maximum(2 * b, 1)
    var = np.where(sel2, (both - m[..., None]) ** 2, 0.0).sum(-1) / np.maximum(2 * b, 1)
    sigma = np.sqrt(var)
    sigma = np.where((b > 0) & (sigma > 0), sigma, 1.0)
    scale = config.step_size / (np.maximum(b, 1) * sigma)
    return np.where(sel, r_plus - r_minus, 0.0) * scale[..., None]


def preset_steps(
    gram, r_plus, r_minus, noise_std: float, config: ars.ARSConfig, key, num_subsets=2000
) -> dict:
    """What one training step of the run's size makes of these directions: random subsets
    of ``config.num_directions`` of the N directions, V2-t's step from set A's returns,
    and its first-order return gain <G, step> estimated on a held-out set as
    sum_k c_k d_k / (2 nu) (unbiased to first order in nu, since E[d_k | delta_k] =
    2 nu <G, delta_k>): on B, the other half's cells, the gain in expected return over
    the grid; on C, A's own cells with other keys, which also counts each cell's own
    gradient along its direction (an upper reference, not a gain of the objective).
    With the step's norm (the history's ars/update_norm) and its cosine with the step
    set B makes of the same subset."""
    rng = np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel())
    n, k = r_plus.shape[1], config.num_directions
    if k > n:
        return {}
    subsets = np.stack([rng.choice(n, k, replace=False) for _ in range(num_subsets)])
    c_a = v2t_coefficients(r_plus[0][subsets], r_minus[0][subsets], config)
    c_b = v2t_coefficients(r_plus[1][subsets], r_minus[1][subsets], config)
    # each subset's coefficients scattered onto all N directions ([M, N]), so that the
    # norms and cosines are products with the [N, N] gram: the subsets' own [M, k, k]
    # grams were 268 GB at the paper's k = N = 4,096
    rows = np.arange(num_subsets)[:, None]
    w_a, w_b = np.zeros((num_subsets, n)), np.zeros((num_subsets, n))
    w_a[rows, subsets], w_b[rows, subsets] = c_a, c_b
    norm = np.sqrt(np.maximum(_quad(gram, w_a, w_a), 0.0))
    nb = np.sqrt(np.maximum(_quad(gram, w_b, w_b), 0.0))
    cos_ab = _quad(gram, w_a, w_b) / np.maximum(norm * nb, 1e-300)
    d = np.nan_to_num(r_plus - r_minus)

    def summary(x):
        return {
            "mean": float(np.mean(x)),
            "lo": float(np.quantile(x, 0.025)),
            "hi": float(np.quantile(x, 0.975)),
        }

    def gain(j):
        """The mean gain over subsets with its 95 % interval (it is linear in the held-out
        d: w @ d / (2 nu), w_k the mean coefficient of direction k; its standard error
        takes var d for each d_k, signal included: conservative), and the 95 % spread of
        one subset's step."""
        per_step = np.sum(c_a * d[j][subsets], -1) / (2 * noise_std)
        w = np.zeros(n)
        np.add.at(w, subsets.ravel(), c_a.ravel() / num_subsets)
        mean = float(w @ d[j] / (2 * noise_std))
        se = float(np.linalg.norm(w) * np.std(d[j]) / (2 * noise_std))
        return {
            "mean": mean,
            "lo": mean - Z95 * se,
            "hi": mean + Z95 * se,
            "step_lo": float(np.quantile(per_step, 0.025)),
            "step_hi": float(np.quantile(per_step, 0.975)),
        }

    return {
        "directions": k,
        "top_directions": config.top_directions,
        "step_size": config.step_size,
        "subsets": num_subsets,
        "update_norm": summary(norm),
        "cos_ab": summary(cos_ab),
        "gain_on_b": gain(1),
        "gain_on_c": gain(2),
    }


def noise_reference(gram, d_a, rp_b, rm_b, rp_a, rm_a, config, key, num_perm=2000) -> dict:
    """The cosines of two sets' estimates when they share no signal: set B's directions
    permuted against the deltas (its cells, keys and returns kept, its pairing with the
    deltas broken)."""
    rng = np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel())
    n = d_a.shape[0]
    perms = np.stack([rng.permutation(n) for _ in range(num_perm)])
    d_b = np.nan_to_num(rp_b - rm_b)
    cos_all = _gram_cos(gram, np.nan_to_num(d_a)[None], d_b[perms])
    top_a = v2t_coefficients(rp_a, rm_a, config)
    top_b = v2t_coefficients(rp_b[perms], rm_b[perms], config)
    cos_top = _gram_cos(gram, top_a[None], top_b)

    def summary(c):
        return {
            "mean": float(np.mean(c)),
            "lo": float(np.quantile(c, 0.025)),
            "hi": float(np.quantile(c, 0.975)),
        }

    return {"cos_all": summary(cos_all), "cos_top": summary(cos_top), "permutations": num_perm}


def signal_stats(
    deltas,
    r_plus,
    r_minus,
    fell_plus,
    fell_minus,
    noise_std: float,
    config: ars.ARSConfig,
    key,
    preset: ars.ARSConfig | None = None,
) -> dict:
    """The statistics of one measurement (module docstring): r+, r-, fell [3, N] of the
    sets A, B, C with the same deltas [N, P]; ``config`` (N directions) gives V2-t's top
    b, ``preset`` (the run's own ARS) the training step's size for ``preset_steps``."""
    r_plus, r_minus = np.asarray(r_plus, np.float64), np.asarray(r_minus, np.float64)
    fell_plus, fell_minus = np.asarray(fell_plus, bool), np.asarray(fell_minus, bool)
    n = r_plus.shape[1]
    d = r_plus - r_minus
    valid = np.isfinite(d)
    d0 = np.where(valid, d, 0.0)
    deltas64 = np.asarray(deltas, np.float64)
    gram = np.asarray(_gram(jnp.asarray(deltas)), np.float64)
    steps = ars_steps(jnp.asarray(deltas), r_plus, r_minus, config)
    g_all = d0 @ deltas64
    flip = fell_plus != fell_minus
    no_flip = ~flip[0] & ~flip[1]
    d2 = d0**2
    k_ref, k_sub = jax.random.split(key)
    out = {
        "corr_ab": pearson(d[0], d[1]),
        "corr_ac": pearson(d[0], d[2]),
        "corr_bc": pearson(d[1], d[2]),
        "corr_ab_without_flips": pearson(d[0][no_flip], d[1][no_flip]),
        "cos_all": {"ab": cosine(g_all[0], g_all[1]), "ac": cosine(g_all[0], g_all[2])},
        "cos_top": {"ab": cosine(steps[0], steps[1]), "ac": cosine(steps[0], steps[2])},
        "noise_reference": noise_reference(
            gram, d[0], r_plus[1], r_minus[1], r_plus[0], r_minus[0], config, k_ref
        ),
        "noise_reference_corr_95": math.tanh(Z95 / math.sqrt(n - 3)) if n > 3 else None,
        "flip_fraction": {s: float(flip[i].mean()) for i, s in enumerate(SETS)},
        "flip_share_of_d2": {
            s: float(d2[i][flip[i]].sum() / d2[i].sum()) if d2[i].sum() > 0 else None
            for i, s in enumerate(SETS)
        },
        "fall_fraction": {
            s: float(np.mean(np.concatenate([fell_plus[i], fell_minus[i]])))
            for i, s in enumerate(SETS)
        },
        "std_d": {s: float(np.std(d[i][valid[i]])) for i, s in enumerate(SETS)},
        "mean_abs_d": {s: float(np.mean(np.abs(d[i][valid[i]]))) for i, s in enumerate(SETS)},
        "mean_return": {
            s: float(np.nanmean(np.concatenate([r_plus[i], r_minus[i]])))
            for i, s in enumerate(SETS)
        },
        "nan_directions": {s: int((~valid[i]).sum()) for i, s in enumerate(SETS)},
        "update_norm_top": float(np.linalg.norm(steps[0])),
        "directions": n,
        "top_directions": config.top_directions,
        "directions_needed": directions_needed(pearson(d[0], d[1])["r"]),
        "preset_step": preset_steps(gram, r_plus, r_minus, noise_std, preset or config, k_sub),
    }
    return out


def directions_needed(rho: float | None) -> dict:
    """With d = s + n (s shared by A and B, rho = var s / var d), a step of N directions
    has its component along the shared gradient sqrt(N rho / (1 + rho)) standard
    deviations above zero: the SNR of a 16-direction step and N for an SNR of 1 and 2."""
    if rho is None or rho <= 0:
        return {"snr_at_16": 0.0 if rho is not None else None, "for_snr_1": None, "for_snr_2": None}
    return {
        "snr_at_16": math.sqrt(16 * rho / (1 + rho)),
        "for_snr_1": math.ceil((1 + rho) / rho),
        "for_snr_2": math.ceil(4 * (1 + rho) / rho),
    }


def scaled_config(config: ars.ARSConfig, num_directions: int) -> ars.ARSConfig:
    """The run's ARS with N directions and V2-t's top b in the same ratio b / N."""
    top = max(1, round(num_directions * config.top_directions / config.num_directions))
    return dataclasses.replace(config, num_directions=num_directions, top_directions=top)


def line_check(
    line_fn,
    theta,
    normalizer,
    deltas,
    r_plus,
    r_minus,
    genos,
    cells,
    keys,
    noise_std,
    config: ars.ARSConfig,
    norms,
    key,
) -> dict:
    """Does the estimated step raise the return on held-out cells? The V2-t step of set
    A's N directions (top b, ``config``), as a unit direction u, and a random unit
    direction w (the drift's kind of move) are taken at lengths ``norms`` from theta and
    rolled out on set B's own episodes (its cells, noise and terrain keys), beside theta
    itself: the paired mean change of return (95 % t interval) against theta, and the
    first-order prediction s <G_B, u> from d^B (the same episodes)."""
    theta = jnp.asarray(theta)
    step = jnp.asarray(ars_steps(jnp.asarray(deltas), r_plus[:1], r_minus[:1], config)[0])
    c = v2t_coefficients(r_plus[0], r_minus[0], config)
    norm = float(jnp.linalg.norm(step))
    u = step / jnp.maximum(norm, 1e-30)
    w = jax.random.normal(key, theta.shape)
    w = w / jnp.linalg.norm(w)
    params = jnp.stack([theta] + [theta + a * u for a in norms] + [theta + a * w for a in norms])
    t0 = time.time()
    ret, fell = jax.block_until_ready(line_fn(params, normalizer, genos[1], cells[1], keys[1]))
    ret, fell = np.asarray(ret, np.float64), np.asarray(fell, bool)
    d_b = np.nan_to_num(np.asarray(r_plus[1], np.float64) - np.asarray(r_minus[1], np.float64))
    slope = float(c @ d_b / (2 * noise_std) / max(norm, 1e-30))  # <G_B, u>, first order

    def change(row):
        diff = ret[row] - ret[0]
        diff = diff[np.isfinite(diff)]
        m, se = float(diff.mean()), float(diff.std(ddof=1) / math.sqrt(diff.size))
        t = float(stats.t.ppf(0.975, diff.size - 1))
        return {"mean": m, "lo": m - t * se, "hi": m + t * se, "fell": float(fell[row].mean())}

    k = len(norms)
    pert = 0.5 * (np.asarray(r_plus[1], np.float64) + np.asarray(r_minus[1], np.float64))
    return {
        "return_theta_on_b": float(np.nanmean(ret[0])),
        "fell_theta_on_b": float(fell[0].mean()),
        # the perturbed pairs' mean on the same episodes, less theta's: what exploring costs
        "perturbation_cost_on_b": float(np.nanmean(pert - ret[0])),
        "step_norm": norm,
        "slope_on_b": slope,
        "norms": [float(a) for a in norms],
        "along_step": [change(1 + i) for i in range(k)],
        "random": [change(1 + k + i) for i in range(k)],
        "predicted": [slope * a for a in norms],
        "episodes": int(ret.size),
        "seconds": round(time.time() - t0, 1),
    }


def measure(
    key: jax.Array,
    pair_fn,
    theta,
    normalizer,
    genotypes,
    filled,
    config: ars.ARSConfig,
    num_directions: int,
    noise_stds,
    sets=None,
    line_fn=None,
    line_norms=(),
) -> list[dict]:
    """The core: N deltas from ``key``, the three sets (``draw_sets``, or ``sets`` =
    (cells [3, N], keys [3]) given), and for each noise_std the statistics of
    ``signal_stats`` with its seconds (and with ``line_fn`` and ``line_norms`` the
    held-out ``line_check``). ``genotypes`` [80, 5], ``filled`` [80]."""
    k_delta, k_sets, k_ref, k_line = jax.random.split(key, 4)
    deltas = jax.random.normal(k_delta, (num_directions, jnp.shape(theta)[0]))
    cells, keys = sets if sets is not None else draw_sets(k_sets, filled, num_directions)
    cells = jnp.asarray(cells, jnp.int32)
    genos = jnp.asarray(genotypes)[cells]
    cfg = scaled_config(config, num_directions)
    out = []
    for nu in noise_stds:
        t0 = time.time()
        rp, rm, fp, fm = jax.block_until_ready(
            pair_fn(theta, normalizer, deltas, jnp.float32(nu), genos, cells, keys)
        )
        row = signal_stats(deltas, rp, rm, fp, fm, float(nu), cfg, k_ref, config)
        seconds = round(time.time() - t0, 1)
        if line_fn is not None and len(line_norms):
            row["line"] = line_check(
                line_fn,
                theta,
                normalizer,
                deltas,
                np.asarray(rp),
                np.asarray(rm),
                genos,
                cells,
                keys,
                float(nu),
                cfg,
                line_norms,
                k_line,
            )
        out.append(
            {
                "noise_std": float(nu),
                "episodes": int(2 * cells.size),
                "seconds": seconds,
                **row,
                "raw": {
                    "cells": np.asarray(cells).tolist(),
                    "r_plus": np.asarray(rp).tolist(),
                    "r_minus": np.asarray(rm).tolist(),
                    "fell_plus": np.asarray(fp).astype(int).tolist(),
                    "fell_minus": np.asarray(fm).astype(int).tolist(),
                },
            }
        )
    return out


# ------------------------------------------------------------------ the run's points
def load_point(run_path: Path, point: str, cfg, pieces, name: str):
    """(ARS state, the repertoire, description) at ``point``: "start" (ars_start with the
    key run_io.run_phases gives the ARS phase: ARS's first iteration, its normaliser still
    the identity), "start+norm" (those parameters with the newest checkpoint's
    normaliser: the start as the later iterations see their inputs), "last" (the newest
    checkpoint) or "chunk:C" (the checkpoint after ARS chunk C, if the run kept it: it
    keeps two)."""
    algo = ALGORITHMS[name]
    template = algo.initial_state(cfg, pieces)
    if not isinstance(template, GridPolicyState):
        raise ValueError(f"{run_path}: {name} is not a grid run with one shared policy")
    phases = algo.make_phases(cfg, pieces)
    p_idx = next(i for i, p in enumerate(phases) if p.kind == POLICY_OPTIMISATION)
    before = sum(p.num_chunks for p in phases[:p_idx])
    run = RunDir(run_path, resume=True)
    steps = sorted(run.ckpt.all_steps())
    if point in ("last", "start", "start+norm"):
        step = steps[-1]
    elif point.startswith("chunk:"):
        step = before + int(point.split(":", 1)[1]) + 1
        if step not in steps:
            kept = ", ".join(f"chunk:{s - before - 1}" for s in steps if s > before)
            raise ValueError(f"{run_path}: no checkpoint after {point} (kept: {kept or 'none'})")
    else:
        raise ValueError(f"point {point!r}: start, start+norm, last or chunk:C")
    restored = run.ckpt.restore(
        step,
        args=ocp.args.Composite(
            state=ocp.args.StandardRestore(jax.tree.map(ocp.utils.to_shape_dtype_struct, template)),
            meta=ocp.args.JsonRestore(),
        ),
    )
    state = jax.tree.map(_as_fresh, restored["state"], template)
    position = restored["meta"]["position"]
    rep = state.me.repertoire
    if point.startswith("start"):
        a = ars_start(phase_keys(cfg.seed, p_idx)[1], pieces.env, pieces.policy.net, cfg.ars)
        if point == "start+norm":
            a = a.replace(normalizer=state.ars.normalizer)
            return a, rep, {"point": point, "ars_iterations": 0, "checkpoint_step": int(step)}
        return a, rep, {"point": "start", "ars_iterations": 0, "checkpoint_step": None}
    chunk = position[1] if position[0] == p_idx else None
    return (
        state.ars,
        rep,
        {
            "point": point,
            "checkpoint_step": int(step),
            "ars_chunk": chunk,
            "ars_iterations": int(state.ars.iteration),
        },
    )


def run_signal(
    run_path, points, noise_stds, num_directions=128, seed=0, overrides=(), line_norms=()
) -> dict:
    """Every point x noise_std of one run directory (see the module docstring)."""
    run_path = Path(run_path)
    name, saved = driver.load_run_config(run_path)
    cfg = cfgmod.apply_overrides(saved, list(overrides))
    cfg = dataclasses.replace(cfg, num_devices=1)
    pieces = ALGORITHMS[name].build(cfg)
    env, net = pieces.env, pieces.policy.net
    pair_fn = make_pair_fn(env, net, noise=cfg.ars_noise)
    line_fn = make_line_fn(env, net, noise=cfg.ars_noise) if len(line_norms) else None
    out = {
        "run": str(run_path),
        "algorithm": name,
        "overrides": list(overrides),
        "env": {
            k: getattr(env.config, k)
            for k in ("backend", "solver_iterations", "ls_iterations", "episode_seconds")
        },
        "ars": dataclasses.asdict(cfg.ars),
        "ars_noise": cfg.ars_noise,
        "num_params": int(net.num_params),
        "ars_iterations_planned": int(np.prod(cfg.ars_plan())),
        "num_directions": num_directions,
        "seed": seed,
        "device": jax.devices()[0].device_kind,
        "machine": machine(),
        "points": [],
    }
    for point in points:
        a, rep, desc = load_point(run_path, point, cfg, pieces, name)
        # The same deltas, cells and keys at every point (common random numbers).
        key = jax.random.key(seed)
        print(f"[{run_path.name}] {point}: {desc}", file=sys.stderr, flush=True)
        settings = measure(
            key,
            pair_fn,
            a.policy_params,
            a.normalizer,
            rep.genotypes,
            rep.filled,
            cfg.ars,
            num_directions,
            noise_stds,
            line_fn=line_fn,
            line_norms=line_norms,
        )
        for s in settings:
            print(
                f"  noise {s['noise_std']}: corr_ab {_f(s['corr_ab']['r'])} "
                f"corr_ac {_f(s['corr_ac']['r'])} cos_top_ab {_f(s['cos_top']['ab'])} "
                f"flips {_f(s['flip_fraction']['a'])} ({s['seconds']} s)"
                + (
                    " line: "
                    + " ".join(
                        f"{a:g}: {_f(x['mean'])}/{_f(y['mean'])}"
                        for a, x, y in zip(
                            s["line"]["norms"],
                            s["line"]["along_step"],
                            s["line"]["random"],
                            strict=True,
                        )
                    )
                    if "line" in s
                    else ""
                ),
                file=sys.stderr,
                flush=True,
            )
        out["points"].append(
            {**desc, "corr_across_noise": across_noise(settings), "settings": settings}
        )
    return out


def across_noise(settings: list[dict]) -> list[dict]:
    """corr of d^A (and d^B) between two noise_stds at one point: the same deltas, cells
    and keys, so a smooth response keeps the directions' order; a chaotic one does not."""
    out = []
    for i, s in enumerate(settings):
        for t in settings[i + 1 :]:
            row = {"noise_stds": [s["noise_std"], t["noise_std"]]}
            for j, name in enumerate(SETS[:2]):
                ds = np.subtract(s["raw"]["r_plus"][j], s["raw"]["r_minus"][j])
                dt = np.subtract(t["raw"]["r_plus"][j], t["raw"]["r_minus"][j])
                row[name] = pearson(ds, dt)
            out.append(row)
    return out


# ------------------------------------------------------------------ the table
def _f(x, digits=2) -> str:
    return "-" if x is None else f"{x:+.{digits}f}"


def _ci(c) -> str:
    if c["r"] is None:
        return "-"
    return f"{c['r']:+.2f} [{c['lo']:+.2f}, {c['hi']:+.2f}]"


def _where(p: dict) -> str:
    if p["point"] == "start+norm":
        return "start, last normaliser"
    return p["point"] if p["point"] == "start" else f"{p['point']} (ARS it. {p['ars_iterations']})"


def _range(x: dict, digits: int = 2) -> str:
    return f"{_f(x['mean'], digits)} [{_f(x['lo'], digits)}, {_f(x['hi'], digits)}]"


def markdown(results: list[dict]) -> str:
    """Two tables over every run, point and noise_std: the signal, and the training step."""
    h1 = (
        "| run | point | noise_std | corr(d^A, d^B) [95 %] | corr(d^A, d^C) [95 %] "
        "| corr(d^A, d^B) without flips (n) | cos g, all N: A,B / A,C "
        "| cos V2-t top-b: A,B / A,C | pure noise: cos all / top-b, mean [95 %] "
        "| fall flips A / B / C | flip share of sum d^2, A | std d, A | mean return, A |"
    )
    h2 = (
        "| run | point | noise_std | SNR of a 16-dir. step | dirs for SNR 1 / 2 "
        "| preset step: update norm | cos of A's and B's preset steps "
        "| first-order gain of A's preset step on B, mean [95 %] | the same x the run's "
        "ARS iterations | on C (A's cells, new keys) |"
    )
    t1 = [h1, "|" + "---|" * (h1.count("|") - 1)]
    t2 = [h2, "|" + "---|" * (h2.count("|") - 1)]
    for res in results:
        run = Path(res["run"]).name
        for p in res["points"]:
            for s in p["settings"]:
                ref, need, step = s["noise_reference"], s["directions_needed"], s["preset_step"]
                nf = s["corr_ab_without_flips"]
                t1.append(
                    f"| {run} | {_where(p)} | {s['noise_std']:g} | {_ci(s['corr_ab'])} "
                    f"| {_ci(s['corr_ac'])} | {_f(nf['r'])} ({nf['n']}) "
                    f"| {_f(s['cos_all']['ab'])} / {_f(s['cos_all']['ac'])} "
                    f"| {_f(s['cos_top']['ab'])} / {_f(s['cos_top']['ac'])} "
                    f"| {_range(ref['cos_all'])} / {_range(ref['cos_top'])} "
                    f"| {s['flip_fraction']['a']:.2f} / {s['flip_fraction']['b']:.2f} / "
                    f"{s['flip_fraction']['c']:.2f} | {_f(s['flip_share_of_d2']['a'])} "
                    f"| {s['std_d']['a']:.3f} | {s['mean_return']['a']:.2f} |"
                )
                if step:
                    t2.append(
                        f"| {run} | {_where(p)} | {s['noise_std']:g} | {_f(need['snr_at_16'])} "
                        f"| {need['for_snr_1'] or '-'} / {need['for_snr_2'] or '-'} "
                        f"| {_range(step['update_norm'], 3)} | {_range(step['cos_ab'])} "
                        f"| {_range(step['gain_on_b'], 3)} "
                        f"| {_f(step['gain_on_b']['mean'] * res['ars_iterations_planned'])} "
                        f"| {_range(step['gain_on_c'], 3)} |"
                    )
    t3 = ["| run | point | noise_stds | corr d^A | corr d^B |", "|---|---|---|---|---|"]
    for res in results:
        for p in res["points"]:
            for row in p.get("corr_across_noise", []):
                a, b = row["noise_stds"]
                t3.append(
                    f"| {Path(res['run']).name} | {_where(p)} | {a:g} vs {b:g} "
                    f"| {_ci(row['a'])} | {_ci(row['b'])} |"
                )
    t4 = [
        "| run | point | noise_std | return of theta on B | exploring's cost on B "
        "| length | change along A's step [95 %] | first-order prediction "
        "| change along a random direction [95 %] | falls: step / random / theta |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for res in results:
        for p in res["points"]:
            for s in p["settings"]:
                if "line" not in s:
                    continue
                ln = s["line"]
                for a, x, pr, y in zip(
                    ln["norms"], ln["along_step"], ln["predicted"], ln["random"], strict=True
                ):
                    t4.append(
                        f"| {Path(res['run']).name} | {_where(p)} | {s['noise_std']:g} "
                        f"| {ln['return_theta_on_b']:.2f} | {_f(ln['perturbation_cost_on_b'])} "
                        f"| {a:g} | {_range(x)} | {_f(pr)} | {_range(y)} "
                        f"| {x['fell']:.2f} / {y['fell']:.2f} / {ln['fell_theta_on_b']:.2f} |"
                    )
    return "\n".join(t1 + [""] + t2 + [""] + t3 + [""] + t4) + "\n"


def dumps(results) -> str:
    """JSON with two-space indents and every list of numbers on one line."""
    text = json.dumps(results, indent=2)
    return re.sub(
        r"\[\s+([^\[\]{}\"]*?)\s+\]", lambda m: "[" + re.sub(r",\s+", ", ", m[1]) + "]", text
    )


def main(argv: list[str]) -> None:
    p = argparse.ArgumentParser(prog="ars_signal.py", description=__doc__.splitlines()[0])
    p.add_argument("run_dirs", nargs="+", type=Path)
    p.add_argument(
        "--points", default="start,last", help="start, start+norm, last, chunk:C (comma list)"
    )
    p.add_argument("--noise-stds", default="0.005,0.02,0.05")
    p.add_argument("--directions", type=int, default=128)
    p.add_argument("--seed", type=int, default=0, help="the deltas', cells' and keys' seed")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a config override of the run's own config.json (repeatable)",
    )
    p.add_argument(
        "--line-norms",
        default="0.1,0.3,1.0",
        help="lengths of the held-out check along A's step and a random direction ('' = off)",
    )
    p.add_argument("--json", type=Path)
    p.add_argument("--md", type=Path)
    args = p.parse_args(argv)
    enable_compile_cache()
    points = [s for s in args.points.split(",") if s]
    noise = [float(s) for s in args.noise_stds.split(",") if s]
    norms = [float(s) for s in args.line_norms.split(",") if s]
    results = [
        run_signal(r, points, noise, args.directions, args.seed, args.set, norms)
        for r in args.run_dirs
    ]
    table = markdown(results)
    if args.json:
        args.json.write_text(dumps(results) + "\n")
    if args.md:
        args.md.write_text(table)
    print(table)


if __name__ == "__main__":
    main(sys.argv[1:])
