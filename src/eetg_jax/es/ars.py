"""Augmented Random Search, V2-t (Mania, Guy & Recht 2018, Alg. 2), as pure functions.

EETG and PMTG train the residual policy with ARS (paper Sec. III-B). V2: the policy
sees observations normalised by running statistics of all states visited so far
(a masked Welford normaliser, ``brax.training.acme.running_statistics``); -t: only
the b best directions, ranked by max(r+, r-), enter the update

    theta <- theta + alpha / (b sigma_R) * sum_k (r+_k - r-_k) delta_k,

with sigma_R the std of the 2b selected returns. Directions with a NaN (or
infinite) return are dropped before ranking.

When the directions of one iteration run in different environments (EETG's grid, one
cell per direction), max(r+, r-) ranks the environment as much as the perturbation: top-b
then prefers directions that landed in easy cells. ``rank_by="spread"`` ranks by
max(r+, r-) - (r+ + r-)/2 = |r+ - r-| / 2 instead, the pair's mean standing for the
unperturbed policy's return in that cell and key (antithetic pairs share both), and takes
sigma_R over the pair-centred returns, so neither the ranking nor the step size sees the
cell's difficulty (docs/choices.md, "ARS environment sampling").
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from eetg_jax._setup import quiet_optional_backends
from eetg_jax.config import COUNT, POSITIVE, Range, check_ranges

with quiet_optional_backends():  # brax imports MJX, which prints when Warp is absent
    from brax.training.acme import running_statistics, specs

NormalizerState = running_statistics.RunningStatisticsState
EvaluateFn = Callable[
    [jax.Array, jax.Array, NormalizerState], tuple[jax.Array, jax.Array, jax.Array]
]


@dataclasses.dataclass(frozen=True)
class ARSConfig:
    """ARS settings.

    Attributes:
      num_directions: N, perturbation directions per iteration (2N rollouts).
      top_directions: b, best directions used in the update.
      step_size: alpha.
      noise_std: nu, std of the parameter perturbation.
    """

    num_directions: int = 8
    top_directions: int = 4
    step_size: float = 0.02
    noise_std: float = 0.03
    # Grid stages (EETG): "direction" draws a cell per direction (Fig. 2: "at each training
    # episode"), "iteration" one cell for the whole iteration (Sec. III-B).
    cell_sampling: str = "direction"
    rank_by: str = "max"  # "max": V2-t's max(r+, r-); "spread": |r+ - r-| / 2 (see above)

    def __post_init__(self):
        check_ranges(
            self,
            "ars.",
            {
                "num_directions": Range(1, 1 << 24),
                "top_directions": COUNT,
                "step_size": POSITIVE,
                "noise_std": POSITIVE,
            },
        )
        if not 0 < self.top_directions <= self.num_directions:
            raise ValueError(
                f"top_directions={self.top_directions} must be in "
                f"1..num_directions={self.num_directions}"
            )
        if self.cell_sampling not in CELL_SAMPLING:
            raise ValueError(
                f"ars.cell_sampling {self.cell_sampling!r} is not allowed; allowed: "
                f"{', '.join(CELL_SAMPLING)}"
            )
        if self.rank_by not in RANK_BY:
            raise ValueError(
                f"ars.rank_by {self.rank_by!r} is not allowed; allowed: {', '.join(RANK_BY)}"
            )


CELL_SAMPLING = ("direction", "iteration")
RANK_BY = ("max", "spread")


class Sizing(NamedTuple):
    """What BudgetRule.size chose for one policy budget."""

    directions: int  # N
    iterations: int  # policy_episodes // (2 N)
    signal_sd: float  # the step's shared-gradient component, in its standard deviations
    meets_rule: bool  # signal_sd >= min_signal_sd and iterations >= min_iterations

    def describe(self, rule: BudgetRule, per: str = "") -> str:
        """``per``: " per cell" for the Ind. baselines' per-cell ARS."""
        head = (
            f"ARS {self.directions} directions{per} x {self.iterations} iterations: "
            f"{self.signal_sd:.1f} SD of signal a step"
        )
        if self.meets_rule:
            return (
                f"{head} (the budget rule's >= {rule.min_signal_sd:g} SD and "
                f">= {rule.min_iterations} iterations)"
            )
        why = (
            "too few steps to move far from its start"
            if self.signal_sd >= rule.min_signal_sd
            else "its steps are mostly noise"
        )
        # the episodes the floors need at these directions, and at the fewest the rule allows
        need = 2 * max(self.directions, rule.signal_directions()) * rule.min_iterations
        return (
            f"{head}: BELOW the budget rule (>= {rule.min_signal_sd:g} SD and >= "
            f"{rule.min_iterations} iterations need >= {need:,} policy episodes{per} at "
            f"{max(self.directions, rule.signal_directions())} directions, >= "
            f"{rule.episodes_needed():,} at the rule's fewest, {rule.signal_directions()}), "
            f"so the policy cannot learn much here: {why}"
        )


@dataclasses.dataclass(frozen=True)
class BudgetRule:
    """ARS's directions for a policy budget (docs/choices.md, "ARS: the budget rule").

    With d_k = r+_k - r-_k = s_k + n_k (a gradient signal that two disjoint halves of
    the grid share, plus noise), ``rho`` = corr(d^A, d^B), and a step of N directions
    carries sqrt(N rho / (1 + rho)) standard deviations of the shared gradient
    (experiments/ars_signal.py). The rule takes the fewest directions with at least
    ``min_signal_sd`` of them, raised to fill ``fill_rollouts`` worlds an iteration (a
    GPU's width) while that leaves ``min_iterations``, then spreads the budget's whole
    iterations evenly (N = budget // 2I, so no episode is left over). Where the budget
    cannot give both floors the signal wins (steps that are mostly noise moved the
    policy away from its TGs: the random walk measured at the small budgets), down to
    one iteration of all the budget, and ``meets_rule`` is False. Step size and noise do
    not enter: V2-t's step along the gradient is alpha g / sigma_R whatever N.
    """

    rho: float = 0.08  # the paper checkpoint's corr(d^A, d^B): +0.08 [+0.02, +0.14]
    min_signal_sd: float = 4.0
    min_iterations: int = 50
    fill_rollouts: int = 0

    def signal_sd(self, directions: int) -> float:
        return math.sqrt(directions * self.rho / (1.0 + self.rho))

    def signal_directions(self) -> int:
        """The fewest N with signal_sd(N) >= min_signal_sd (216 at rho 0.08)."""
        return math.ceil(self.min_signal_sd**2 * (1.0 + self.rho) / self.rho - 1e-9)

    def episodes_needed(self) -> int:
        return 2 * self.signal_directions() * self.min_iterations

    def size(self, policy_episodes: int) -> Sizing:
        n = max(self.signal_directions(), self.fill_rollouts // 2)
        if policy_episodes // (2 * n) < self.min_iterations:  # the fill gives way first
            n = max(self.signal_directions(), policy_episodes // (2 * self.min_iterations))
        iterations = max(1, policy_episodes // (2 * n))
        n = max(1, policy_episodes // (2 * iterations))
        sd = self.signal_sd(n)
        ok = sd >= self.min_signal_sd and iterations >= self.min_iterations
        return Sizing(n, iterations, sd, ok)


@struct.dataclass
class ARSState:
    """ARS state.

    Attributes:
      policy_params: [P] flat policy parameters theta.
      normalizer: running mean/std of the observations.
      iteration: int32 scalar, number of tell calls so far.
    """

    policy_params: jax.Array
    normalizer: NormalizerState
    iteration: jax.Array


def ars_init(
    key: jax.Array,
    obs_size: int,
    num_params: int,
    config: ARSConfig,
    init_params: jax.Array | None = None,
) -> ARSState:
    """Initial state: theta = init_params, or zeros (a zero linear policy).

    For an MLP pass ``network.init(key)`` (zero output layer, random hidden
    layers): its output is zero as well, but with all-zero hidden layers a
    perturbation would only change the output at second order in nu.
    """
    del key, config
    params = jnp.zeros((num_params,), jnp.float32) if init_params is None else init_params
    normalizer = running_statistics.init_state(specs.Array((obs_size,), jnp.float32))
    return ARSState(jnp.asarray(params, jnp.float32), normalizer, jnp.int32(0))


# |normalised observation| at most this: an entry the statistics have (nearly) never seen
# vary, e.g. the one-hot of a gait no elite uses (std at brax's floor 1e-6), would enter the
# policy at 1e6 when it turns up. A standard normal passes +-5 once in 1.7 million draws.
OBS_CLIP = 5.0


def normalize_obs(obs: jax.Array, normalizer: NormalizerState) -> jax.Array:
    """(obs - mean) / std with the running statistics, clipped to +-OBS_CLIP,
    obs [..., obs_size]."""
    return running_statistics.normalize(obs, normalizer, max_abs_value=OBS_CLIP)


def ars_ask(key: jax.Array, state: ARSState, config: ARSConfig) -> tuple[jax.Array, jax.Array]:
    """Antithetic perturbations.

    Returns:
      deltas [N, P] ~ N(0, I) and params_batch [2N, P]: rows 0..N-1 are
      theta + nu delta, rows N..2N-1 theta - nu delta (row i pairs with i + N).
    """
    theta = state.policy_params
    deltas = jax.random.normal(key, (config.num_directions, theta.shape[0]))
    step = config.noise_std * deltas
    return deltas, jnp.concatenate([theta + step, theta - step], axis=0)


def _update_normalizer(
    normalizer: NormalizerState, obs: jax.Array, obs_mask: jax.Array
) -> NormalizerState:
    """Masked Welford update; non-finite or masked rows are ignored."""
    # brax types the statistics as any nest of arrays; here they are one array.
    obs_size = normalizer.mean.shape[-1]  # pyright: ignore[reportAttributeAccessIssue]
    flat = obs.reshape(-1, obs_size)
    mask = obs_mask.reshape(-1).astype(bool) & jnp.all(jnp.isfinite(flat), axis=-1)
    flat = jnp.where(mask[:, None], flat, 0.0)
    new = running_statistics.update(normalizer, flat, weights=mask.astype(jnp.float32))
    keep = jnp.any(mask)

    def pick(a, b):
        return jnp.where(keep, a, b)

    return new.replace(  # pyright: ignore[reportAttributeAccessIssue]  # brax's flax dataclass
        count=jax.tree.map(pick, new.count, normalizer.count),
        mean=pick(new.mean, normalizer.mean),
        summed_variance=pick(new.summed_variance, normalizer.summed_variance),
        std=pick(new.std, normalizer.std),
    )


def _select_top(r_plus: jax.Array, r_minus: jax.Array, top: int, rank_by: str = "max") -> jax.Array:
    """[N] bool: the top valid directions by max(r+, r-) (or by |r+ - r-| / 2)."""
    valid = jnp.isfinite(r_plus) & jnp.isfinite(r_minus)
    score = jnp.maximum(r_plus, r_minus)
    if rank_by == "spread":
        score = score - 0.5 * (r_plus + r_minus)
    score = jnp.where(valid, score, -jnp.inf)
    _, index = jax.lax.top_k(score, top)
    return jnp.zeros_like(valid).at[index].set(valid[index])


def ars_update(
    theta: jax.Array, deltas: jax.Array, returns: jax.Array, config: ARSConfig
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """The V2-t parameter step (Alg. 2, lines 6-7). Returns (theta, metrics)."""
    n = config.num_directions
    r_plus, r_minus = returns[:n], returns[n:]
    selected = _select_top(r_plus, r_minus, config.top_directions, config.rank_by)
    both = jnp.concatenate([selected, selected])
    b = jnp.sum(selected)
    spread_of = returns
    if config.rank_by == "spread":  # sigma_R within pairs, not across cells
        mid = 0.5 * (r_plus + r_minus)
        spread_of = returns - jnp.concatenate([mid, mid])
    sigma_r = jnp.std(jnp.where(both, spread_of, 0.0), where=both)
    sigma_r = jnp.where((b > 0) & (sigma_r > 0), sigma_r, 1.0)
    diff = jnp.where(selected, r_plus - r_minus, 0.0)
    step = config.step_size / (jnp.maximum(b, 1) * sigma_r) * (diff @ deltas)
    finite = jnp.isfinite(returns)
    metrics = {
        "ars/mean_return": jnp.sum(jnp.where(finite, returns, 0.0)) / jnp.sum(finite),
        "ars/max_return": jnp.max(jnp.where(finite, returns, -jnp.inf)),
        "ars/sigma_r": sigma_r,
        "ars/update_norm": jnp.linalg.norm(step),
        "ars/num_nan_directions": jnp.sum(~(finite[:n] & finite[n:])),
        "ars/num_selected": b,
    }
    return theta + step, metrics


def ars_tell(
    state: ARSState,
    deltas: jax.Array,
    returns: jax.Array,
    obs: jax.Array,
    obs_mask: jax.Array,
    config: ARSConfig,
) -> tuple[ARSState, dict[str, jax.Array]]:
    """Updates theta from the 2N returns and the normaliser from the visited states.

    Args:
      state: ARS state used by ars_ask.
      deltas: [N, P] from ars_ask.
      returns: [2N] returns of params_batch (NaN = failed rollout).
      obs: [..., obs_size] observations visited (e.g. [T, 2N, obs_size]).
      obs_mask: obs.shape[:-1], True for observations that count (alive steps).
      config: ARS settings.

    Returns:
      (state, metrics): under ``ars/`` the mean/max return of the population, sigma_R,
      update norm, number of NaN directions and of directions used; the generic
      ``evaluations`` (2N) and ``nan_episodes`` (returns that are NaN or infinite).
    """
    theta, metrics = ars_update(state.policy_params, deltas, returns, config)
    state = ARSState(
        policy_params=theta,
        normalizer=_update_normalizer(state.normalizer, obs, obs_mask),
        iteration=state.iteration + 1,
    )
    return state, {
        **metrics,
        "evaluations": jnp.int32(2 * config.num_directions),
        "nan_episodes": jnp.sum(~jnp.isfinite(returns)).astype(jnp.int32),
    }


def ars_step(
    key: jax.Array, state: ARSState, evaluate_fn: EvaluateFn, config: ARSConfig
) -> tuple[ARSState, dict[str, jax.Array]]:
    """One ARS iteration: ask, evaluate the whole population in one call, tell.

    ``evaluate_fn(key, params_batch [2N, P], normalizer) -> (returns [2N], obs
    [..., obs_size], obs_mask obs.shape[:-1])`` receives the batch ordered as in
    ars_ask and must roll out rows i and i + N in the same conditions (same cell,
    same terrain and noise keys: draw them per direction and tile them twice), so
    that r+ - r- measures the perturbation alone. It normalises observations with
    the given (pre-update) normaliser, e.g. through normalize_obs.
    """
    key_ask, key_evaluate = jax.random.split(key)
    deltas, params_batch = ars_ask(key_ask, state, config)
    returns, obs, obs_mask = evaluate_fn(key_evaluate, params_batch, state.normalizer)
    return ars_tell(state, deltas, returns, obs, obs_mask, config)
