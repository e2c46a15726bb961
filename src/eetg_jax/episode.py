"""What both physics backends share, below both (``rollout.py``: MJX and the dispatch;
``rollout_c.py``: MuJoCo C): the episode summary, its builder, and the one place that
turns ``env.backend`` into an engine."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

# policy_fn(params, obs) -> action (16,) in [-1, 1]
PolicyFn = Callable[[Any, jax.Array], jax.Array]
# observe(env state) -> pytree of arrays, recorded at reset and after every control step
ObserveFn = Callable[[Any], Any]


class RolloutResult(NamedTuple):
    """Per-world episode summaries, each of shape (B,) unless noted."""

    ret: jax.Array  # total reward; NaN where the simulation produced NaN (see ``nan``)
    distance_x: jax.Array  # trunk x displacement (m) until the episode ended
    mean_vx: jax.Array  # distance_x / time alive (m/s)
    fell: jax.Array  # bool: ended by a fall
    nan: jax.Array  # bool: ended by NaN / divergence
    steps: jax.Array  # int: control steps alive
    terms: dict  # per reward term, summed over the episode
    obs: jax.Array | None  # (T, B, obs) observations seen by the policy (if asked)
    obs_mask: jax.Array | None  # (T, B) 1 where the observation came from a live world
    observed: Any = None  # observe's pytree, (T + 1, B, ...): the reset state, then each step


def summarize(env, s, ret, xs, alive, x0, out, keep_obs: bool) -> RolloutResult:
    """RolloutResult of one world from its last state, return, trunk x per step (T,),
    live mask (T,), initial x and (obs, mask) per step; shared by both backends."""
    steps = jnp.sum(alive).astype(jnp.int32)
    # Distance until the last live step (a fallen world's frozen position is kept anyway).
    dist = jnp.where(s.nan > 0, 0.0, xs[-1] - x0)
    nan = s.nan > 0
    return RolloutResult(
        ret=jnp.where(nan, jnp.nan, ret),  # each consumer handles it (scoring.py, evaluation)
        distance_x=dist,
        mean_vx=dist / jnp.maximum(steps * env.config.ctrl_dt, 1e-6),
        fell=(s.done > 0) & ~nan,
        nan=nan,
        steps=steps,
        terms=s.metrics,
        obs=out[0] if keep_obs else None,
        obs_mask=out[1] if keep_obs else None,
    )


def resolve_backend(config, num_devices: int = 1) -> str:
    """ "mjx" or "c" for ``config.backend`` (an EnvConfig, validated there).

    "auto" (the default) is the faster engine that can do the job: MuJoCo C when JAX runs
    on the CPU (4-7x there, docs/benchmarks.md), MJX on an accelerator, and MJX wherever
    only MJX can: SPMD over several devices of one process (``num_devices`` above the
    process count) and ``reward.form='qd_pmtg'`` (the C physics returns sum tau^2 only).
    A run of several processes with one device each is C's: each process simulates its
    share of the worlds on its own cores (docs/scaling.md). An explicit "c" that cannot
    do the job is refused where it is used, with the reason."""
    if config.backend != "auto":
        return config.backend
    if jax.default_backend() != "cpu" or num_devices > jax.process_count():
        return "mjx"
    return "c" if config.reward.form == "tent" else "mjx"


def concrete(config, num_devices: int = 1):
    """``config`` (an EnvConfig) with ``backend`` "auto" replaced by the engine
    ``resolve_backend`` picks for ``num_devices``, and a solver left at 0 by that engine's
    own (config.ENGINE_SOLVER): what an algorithm builds its env with.
    An explicit "c" with several devices in one process is a ValueError: MuJoCo C runs
    on CPU threads, one callback per process, and two devices' callbacks in one process
    deadlock their collectives."""
    procs = jax.process_count()
    if config.backend == "c" and num_devices > procs:
        where = "" if procs == 1 else f" over {procs} processes"
        fix = (
            "use env.backend=mjx or auto for several devices"
            if procs == 1
            else f"use num_devices={procs} (one device a process) or env.backend=mjx"
        )
        raise ValueError(
            f"env.backend=c with num_devices={num_devices}{where}: the C backend runs on "
            f"CPU threads (env.c_threads), one device a process, not on devices; {fix}"
        )
    backend = resolve_backend(config, num_devices)
    return dataclasses.replace(config, backend=backend).with_engine_solver(backend)
