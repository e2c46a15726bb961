"""EETG (paper Sec. III): multi-task MAP-Elites over TGs, then ARS on one residual policy
conditioned on the TG parameters.

``train(config, run_dir)`` is the driver-facing entry point; ``make_phases`` exposes the
same pieces (jitted chunks over pytree state) for research scripts that compose them
differently (see experiments/).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp

from eetg_jax import qd, sharding
from eetg_jax.algorithms import common
from eetg_jax.config import EnvConfig
from eetg_jax.env import A1Env
from eetg_jax.es import ars
from eetg_jax.run_io import Phase


@dataclasses.dataclass(frozen=True)
class EETGConfig:
    """Everything a run needs; saved as config.json.

    Budgets are in episodes; MAP-Elites runs ``me_chunk`` steps per jitted chunk (one
    history row) and ARS ``ars_chunk`` iterations.
    """

    env: EnvConfig = EnvConfig(episode_seconds=2.0)
    me: qd.MEConfig = qd.MEConfig(batch_size=64, qd_offset=-100.0)
    ars: ars.ARSConfig = common.SMALL_ARS
    policy: common.PolicySpec = common.PolicySpec()
    tg_episodes: int = 1_032  # 8 random + 16 x 64 offspring
    policy_episodes: int = 1_536  # 48 iterations x 32 rollouts
    me_chunk: int = 4
    ars_chunk: int = 4
    me_noise: bool = False  # MAP-Elites evaluates TGs at the cell's nominal parameter
    ars_noise: bool = True  # ARS adds one cell width of noise (paper Sec. III-B)
    num_devices: int = 1  # > 1: MAP-Elites offspring and ARS rollouts spread over local devices
    eval_replications: int = 2  # paper: 20 (the paper preset)
    eval_batch: int = 160
    seed: int = 0

    def me_plan(self) -> tuple[int, int]:
        """(chunks, steps per chunk) of MAP-Elites inside the TG budget."""
        steps = max(0, (self.tg_episodes - self.me.num_init_cells) // self.me.batch_size)
        return chunk_plan(steps, self.me_chunk)

    def ars_plan(self) -> tuple[int, int]:
        """(chunks, iterations per chunk) of ARS inside the policy budget."""
        return chunk_plan(self.policy_episodes // (2 * self.ars.num_directions), self.ars_chunk)


def chunk_plan(steps: int, chunk: int) -> tuple[int, int]:
    """Splits ``steps`` into whole chunks of at most ``chunk``: never over budget, and
    the shortfall is less than one chunk."""
    size = max(1, min(chunk, steps))
    return steps // size, size


def presets() -> dict[str, EETGConfig]:
    """Named configurations: ``small`` (CPU, minutes) and ``paper`` (Table I budgets)."""
    small = EETGConfig()
    paper = EETGConfig(
        env=EnvConfig(episode_seconds=5.0),
        me=qd.MEConfig(batch_size=4096, qd_offset=-100.0),
        # 8192 rollouts per ARS iteration: the H100 measured 1.4M physics steps/s at 2048
        # worlds and 3.3M at 16384 (docs/benchmarks.md), so the policy phase needs the width.
        ars=common.PAPER_ARS,
        tg_episodes=384_000,
        policy_episodes=4_608_000,
        me_chunk=4,
        ars_chunk=25,
        eval_replications=20,
        eval_batch=1600,
    )
    return {"small": small, "paper": paper}


def scale_budget(config: EETGConfig, scale: float, algo: str = "eetg") -> EETGConfig:
    """Sets both budgets to Table I times ``scale`` (paper configuration) ."""
    tg_eps, pol_eps = common.scaled_budget(algo, scale)
    return dataclasses.replace(config, tg_episodes=tg_eps, policy_episodes=pol_eps)


@dataclasses.dataclass
class Pieces:
    """The jitted building blocks of one configuration (reusable across runs)."""

    env: A1Env
    net: Any
    scoring_fn: Any
    evaluate_fn: Any
    me_start: Any
    me_chunk: Any
    ars_chunk: Any
    mesh: Any = None  # the population mesh (None for one device)


def device_mesh(config: EETGConfig):
    """The population mesh over ``config.num_devices`` local devices (None for one)."""
    sizes = {"me.batch_size": config.me.batch_size, "random init cells": config.me.num_init_cells,
             "2 x ars.num_directions": 2 * config.ars.num_directions}
    return sharding.device_mesh(config.num_devices, sizes)


def build(config: EETGConfig) -> Pieces:
    env = A1Env(config.env)
    net = config.policy.network(env)
    mesh = device_mesh(config)
    scoring_fn = common.make_tg_scoring_fn(env, noise=config.me_noise, mesh=mesh)
    evaluate_fn = common.make_ars_evaluate_fn(env, net, noise=config.ars_noise, mesh=mesh)
    me_start = jax.jit(functools.partial(qd.me_init, scoring_fn=scoring_fn, config=config.me))
    me_chunk = jax.jit(functools.partial(qd.me_scan, scoring_fn=scoring_fn, config=config.me, num_steps=config.me_plan()[1]))
    ars_chunk = jax.jit(functools.partial(ars_scan, evaluate_fn=evaluate_fn, config=config.ars, num_steps=config.ars_plan()[1]))
    return Pieces(env, net, scoring_fn, evaluate_fn, me_start, me_chunk, ars_chunk, mesh)


def ars_iteration(key, state: ars.ARSState, repertoire: qd.Repertoire, evaluate_fn, config: ars.ARSConfig):
    """One ARS iteration over the grid: each direction in a uniformly drawn filled cell
    with that cell's elite TG (and parameter noise inside evaluate_fn)."""
    k_cells, k_step = jax.random.split(key)
    cells = common.sample_cells(k_cells, repertoire.filled, config.num_directions)
    genotypes = repertoire.genotypes[cells]
    ev = lambda k, p, norm: evaluate_fn(k, p, norm, cells, genotypes)
    return ars.ars_step(k_step, state, ev, config)


def ars_scan(key, state: ars.ARSState, repertoire: qd.Repertoire, evaluate_fn, config, num_steps: int):
    """num_steps ARS iterations in one lax.scan; returns (state, last metrics)."""

    def body(s, k):
        s, m = ars_iteration(k, s, repertoire, evaluate_fn, config)
        return s, m

    state, metrics = jax.lax.scan(body, state, jax.random.split(key, num_steps))
    last = jax.tree.map(lambda a: a[-1], metrics)
    last["evaluations"] = jnp.sum(metrics["evaluations"])
    return state, last


def initial_carry(config: EETGConfig, pieces: Pieces) -> dict:
    """The full state template (both phases), also the state before anything ran."""
    me_state = qd.MEState(qd.init_repertoire(), jnp.int32(0), jnp.int32(0))
    ars_state = ars.ars_init(jax.random.key(0), pieces.env.observation_size, pieces.net.num_params, config.ars,
                             init_params=jnp.zeros(pieces.net.num_params))
    return {"me": me_state, "ars": ars_state}


def make_phases(config: EETGConfig, pieces: Pieces) -> list[Phase]:
    """MAP-Elites then ARS, as resumable phases for run_io.run_phases."""

    def me_start(key, carry):
        state, _ = pieces.me_start(key)
        return {**carry, "me": state}

    def me_chunk(key, carry):
        state, m = pieces.me_chunk(key, carry["me"])
        row = {k: v[-1] for k, v in m.items() if k != "type_mean" and jnp.ndim(v) == 1}
        row["evaluations"] = jnp.sum(m["evaluations"])
        row.update({f"type_mean_{i}": m["type_mean"][-1, i] for i in range(4)})
        return {**carry, "me": state}, row

    def ars_start(key, carry):
        state = ars.ars_init(key, pieces.env.observation_size, pieces.net.num_params, config.ars,
                             init_params=pieces.net.init(key))
        return {**carry, "ars": state}

    def ars_chunk(key, carry):
        state, m = pieces.ars_chunk(key, carry["ars"], carry["me"].repertoire)
        return {**carry, "ars": state}, m

    (me_n, me_k), (ars_n, ars_k) = config.me_plan(), config.ars_plan()
    return [
        Phase("map_elites", me_n, me_start, me_chunk, me_k * config.me.batch_size,
              start_evaluations=config.me.num_init_cells),
        Phase("ars", ars_n, ars_start, ars_chunk, ars_k * 2 * config.ars.num_directions),
    ]
