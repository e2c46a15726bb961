"""Intelligent Trial and Error over a repertoire of TGs (Cully et al. 2015, "Robots that
can adapt like animals"; M-BOA of Chatzilygeroudis et al. 2018 for the prior).

The paper's stated limitation (Sec. V) is that deployment is told which TG of the set to
use. Here the robot is not told its environment: it tries elites one episode at a time,
choosing the next by GP-UCB over the K candidates it has not tried yet (the world is
fixed, so a second episode of the same elite would only repeat its return). It stops as
Cully et al. do (limbo's MaxPredictedValue): once the best observed return reaches alpha
times the highest posterior mean, both measured above the floor (a failed episode's
return), so alpha is a fraction whatever the sign of the returns. The GP models the residual of the
observed return from a prior mean per candidate (from the transfer map), with a
Matern-5/2 kernel over the normalised TG parameters (tinygp). Everything is a fixed-shape
pytree, so one environment's procedure is a ``lax.scan`` of ``ite_step`` and many unseen
environments are one ``jax.vmap`` of it.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from tinygp import GaussianProcess, kernels
from tinygp.kernels.distance import L2Distance

from eetg_jax import tg

# Noise variance (x amplitude^2) of a trial slot not yet run: its residual 0 then weighs
# ~1e-6 of a real observation, so fixed-size arrays can hold a growing data set.
_UNSEEN_VARIANCE = 1e6

# trial_fn(key, candidate ()) -> observed return (); NaN = failed simulation.
TrialFn = Callable[[jax.Array, jax.Array], jax.Array]


@dataclasses.dataclass(frozen=True)
class ITEConfig:
    """Static settings (shapes and constants of the search).

    Attributes:
      max_trials: N, the trial budget (episodes) per environment.
      kappa: UCB exploration weight, ucb = mu + kappa * sigma.
      alpha: stop once (best - floor) >= alpha * (max posterior mean - floor).
      lengthscale: Matern-5/2 length scale in normalised TG units (each continuous
        gene spans [0, 1]; two different gaits are ``gait_distance`` apart).
      gait_distance: kernel distance between two elites that differ only in gait.
      stop_early: False runs every one of the max_trials (no alpha stop): the equal-effort
        comparison with random search.
    """

    max_trials: int = 10
    kappa: float = 1.0
    alpha: float = 0.9
    lengthscale: float = 0.5
    gait_distance: float = 1.0
    stop_early: bool = True


@struct.dataclass
class ITEParams:
    """Per-repertoire numbers (traced: sweep or vmap them without recompiling).

    Attributes:
      features: (K, 8) candidate inputs of the kernel (tg_features).
      prior: (K,) prior mean return of each candidate.
      valid: (K,) bool, False for an empty cell (never tried).
      amplitude: () kernel standard deviation of the residual (return units).
      noise: () observation noise standard deviation (return units).
      floor: () the lowest return: the value of a failed (NaN) trial.
    """

    features: jax.Array
    prior: jax.Array
    valid: jax.Array
    amplitude: jax.Array
    noise: jax.Array
    floor: jax.Array


@struct.dataclass
class ITEState:
    """One environment's search: the trials so far and the GP posterior at every
    candidate. ``tried`` is -1 for a trial slot not yet run."""

    tried: jax.Array  # (N,) int32
    observed: jax.Array  # (N,) float32, NaN already replaced by the floor
    num_trials: jax.Array  # () int32
    best_return: jax.Array  # () float32, -inf before the first trial
    best_candidate: jax.Array  # () int32
    stopped: jax.Array  # () bool
    mean: jax.Array  # (K,) posterior mean
    std: jax.Array  # (K,) posterior standard deviation


def tg_features(genotypes: jax.Array, gait_distance: float = 1.0) -> jax.Array:
    """Kernel inputs (K, 8): the four continuous genes scaled to [0, 1] by their ranges,
    and the gait one-hot scaled so two gaits are ``gait_distance`` apart (the gait is a
    category: walk is no nearer to trot than to pronk)."""
    lo, hi = jnp.asarray(tg.TG_LOW[:4]), jnp.asarray(tg.TG_HIGH[:4])
    cont = (genotypes[..., :4] - lo) / (hi - lo)
    gait = jax.nn.one_hot(tg.gait_index(genotypes), 4) * (gait_distance / np.sqrt(2.0))
    return jnp.concatenate([cont, gait], axis=-1)


def make_params(genotypes, prior, valid, amplitude, noise, floor, config: ITEConfig) -> ITEParams:
    def f32(a):
        return jnp.asarray(a, jnp.float32)

    return ITEParams(
        tg_features(f32(genotypes), config.gait_distance),
        f32(prior),
        jnp.asarray(valid, bool),
        f32(amplitude),
        f32(noise),
        f32(floor),
    )


def posterior(tried, observed, params: ITEParams, config: ITEConfig) -> tuple[jax.Array, jax.Array]:
    """GP posterior (mean, std) at every candidate given the trials so far.

    The GP is over the residual y - prior; a slot with tried == -1 is masked by a huge
    noise variance."""
    seen = tried >= 0
    idx = jnp.maximum(tried, 0)
    # L2: tinygp's stationary kernels default to the L1 distance, under which two gaits
    # would be sqrt(2) x gait_distance apart (tg_features scales for Euclidean).
    kernel = params.amplitude**2 * kernels.Matern52(scale=config.lengthscale, distance=L2Distance())
    diag = jnp.where(seen, params.noise**2, _UNSEEN_VARIANCE * params.amplitude**2)
    gp = GaussianProcess(kernel, params.features[idx], diag=diag)
    resid = jnp.where(seen, observed - params.prior[idx], 0.0)
    cond = gp.condition(resid, params.features).gp
    return params.prior + cond.loc, jnp.sqrt(jnp.maximum(cond.variance, 0.0))


def ucb(state: ITEState, params: ITEParams, config: ITEConfig) -> jax.Array:
    """Upper confidence bounds (K,); -inf for invalid and already tried candidates."""
    open_ = params.valid & ~tried_mask(state.tried, params.valid.shape[0])
    return jnp.where(open_, state.mean + config.kappa * state.std, -jnp.inf)


def tried_mask(tried: jax.Array, k: int) -> jax.Array:
    """(K,) bool: candidates among the trials so far (slots of -1 mark none)."""
    slot = jnp.where(tried >= 0, tried, k)  # -1 would wrap to the last candidate: send it out
    return jnp.zeros((k,), bool).at[slot].set(True, mode="drop")


def should_stop(state: ITEState, params: ITEParams, config: ITEConfig) -> jax.Array:
    """Cully et al.'s stop (limbo MaxPredictedValue) on the scale above the floor (unless
    ``config.stop_early`` is False), or the budget spent, or no untried candidate left."""
    top = jnp.max(jnp.where(params.valid, state.mean, -jnp.inf))
    reached = state.best_return - params.floor >= config.alpha * (top - params.floor)
    reached = reached & config.stop_early
    exhausted = ~jnp.any(jnp.isfinite(ucb(state, params, config)))
    return reached | (state.num_trials >= config.max_trials) | exhausted


@functools.partial(jax.jit, static_argnames=("config",))
def ite_init(params: ITEParams, config: ITEConfig) -> ITEState:
    """The state before any trial: posterior = prior, std = amplitude."""
    n, k = config.max_trials, params.prior.shape[0]
    return ITEState(
        tried=jnp.full((n,), -1, jnp.int32),
        observed=jnp.zeros((n,), jnp.float32),
        num_trials=jnp.int32(0),
        best_return=jnp.float32(-jnp.inf),
        best_candidate=jnp.int32(-1),
        stopped=jnp.bool_(False),
        mean=params.prior,
        std=jnp.full((k,), params.amplitude, jnp.float32),
    )


@functools.partial(jax.jit, static_argnames=("config",))
def ite_select(state: ITEState, params: ITEParams, config: ITEConfig) -> jax.Array:
    """The next candidate: argmax UCB (GP-UCB) over the untried ones."""
    return jnp.argmax(ucb(state, params, config)).astype(jnp.int32)


@functools.partial(jax.jit, static_argnames=("config",))
def ite_tell(
    state: ITEState, candidate, observed, params: ITEParams, config: ITEConfig
) -> ITEState:
    """Adds one trial (a NaN return counts as the floor) and updates the GP and the
    stopping test; a stopped (or full) search is returned unchanged."""
    y = jnp.where(jnp.isfinite(observed), observed, params.floor).astype(jnp.float32)
    i = state.num_trials
    active = ~state.stopped & (i < config.max_trials)
    tried = state.tried.at[i].set(candidate, mode="drop")
    obs = state.observed.at[i].set(y, mode="drop")
    mean, std = posterior(tried, obs, params, config)
    better = y > state.best_return
    new = ITEState(
        tried,
        obs,
        i + 1,
        jnp.where(better, y, state.best_return),
        jnp.where(better, candidate, state.best_candidate),
        state.stopped,
        mean,
        std,
    )
    stopped = should_stop(new, params, config)
    new = new.replace(stopped=stopped)  # pyright: ignore[reportAttributeAccessIssue]  # flax adds replace at runtime
    return jax.tree.map(lambda a, b: jnp.where(active, a, b), new, state)


@functools.partial(jax.jit, static_argnames=("trial_fn", "config"))
def ite_step(key, state: ITEState, trial_fn: TrialFn, params: ITEParams, config: ITEConfig):
    """One trial: select by UCB, run one episode (``trial_fn(key, candidate)``), update.

    Returns (state, metrics) with the candidate, its return and the best so far."""
    candidate = ite_select(state, params, config)
    ret = trial_fn(key, candidate)
    was_stopped = state.stopped
    state = ite_tell(state, candidate, ret, params, config)
    return state, {
        "candidate": candidate,
        "return": ret,
        "best_return": state.best_return,
        "tried": ~was_stopped,
        "stopped": state.stopped,
    }


@functools.partial(jax.jit, static_argnames=("trial_fn", "config"))
def ite_run(key, params: ITEParams, trial_fn: TrialFn, config: ITEConfig):
    """config.max_trials ite_steps in one lax.scan; returns (state, per-trial metrics).

    After the search stops the remaining steps change nothing (a vmapped batch has one
    shape; metrics["tried"] says which steps ran an episode), so
    metrics["best_return"][k-1] is the best return within a budget of k trials."""

    def body(s, k):
        return ite_step(k, s, trial_fn, params, config)

    return jax.lax.scan(body, ite_init(params, config), jax.random.split(key, config.max_trials))


def random_run(key, params: ITEParams, trial_fn: TrialFn, num_trials: int):
    """Baseline: distinct valid candidates in random order; best return after k trials
    (k = 1..num_trials), NaN counted as the floor."""
    k_perm, k_trials = jax.random.split(key)
    score = jnp.where(params.valid, jax.random.uniform(k_perm, params.valid.shape), -1.0)
    order = jnp.argsort(-score)[:num_trials].astype(jnp.int32)
    rets = jax.vmap(trial_fn)(jax.random.split(k_trials, num_trials), order)
    rets = jnp.where(jnp.isfinite(rets), rets, params.floor)
    return jax.lax.cummax(rets), order
