"""What several commands share: the ``--set`` option, the one-world options
(``--env``/``--tg``/...), and the training options of ``eetg`` and ``baselines``."""

from __future__ import annotations

import argparse

DEFAULT_TG = "swing=0.08,turn=0,lift=0.05,y=0,gait=trot"


def add_set(p: argparse.ArgumentParser, what: str = "config override, dotted, e.g. env.episode_seconds=3") -> None:
    """The repeatable ``--set KEY=VALUE`` option (config.apply_overrides parses it)."""
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=f"{what} (repeatable)")


def add_world_args(p: argparse.ArgumentParser, seconds: float = 5.0) -> None:
    """--env, --tg, --seconds, --noise, --seed and --set (EnvConfig) of one world."""
    p.add_argument("--env", default="slope:10", help="TYPE:INDEX (stairs:19) or TYPE=VALUE (slope=-5.0, beam=0.4)")
    p.add_argument("--tg", default=DEFAULT_TG, help="TG spec, e.g. swing=0.05,turn=0,lift=0.08,y=0,gait=trot")
    p.add_argument("--seconds", type=float, default=seconds, help="episode length (s)")
    p.add_argument("--noise", action="store_true", help="add the training/evaluation noise on the environment parameter")
    p.add_argument("--seed", type=int, default=0)
    add_set(p, "EnvConfig override, e.g. reward.target_vx=0.4")


def env_from_args(args, **overrides):
    """The A1Env of --seconds and --set."""
    from eetg_jax.config import EnvConfig, apply_overrides
    from eetg_jax.env import A1Env

    cfg = apply_overrides(EnvConfig(episode_seconds=args.seconds, **overrides), args.set)
    return A1Env(cfg)


def single_world(args):
    """(genotype (1,5), tasks, keys, cells) for --env/--tg/--noise/--seed."""
    import jax
    import jax.numpy as jnp

    from eetg_jax import terrain, tg

    x = jnp.asarray(tg.parse_tg(args.tg))[None]
    k_noise, k_terrain = jax.random.split(jax.random.key(args.seed))
    task, nominal = terrain.spec_task(args.env, k_noise, noise=args.noise)
    tasks = jax.tree.map(lambda a: jnp.asarray(a)[None], task)
    return x, tasks, k_terrain[None], jnp.array([nominal], jnp.int32)


def add_training_args(p: argparse.ArgumentParser, budget_help: str) -> None:
    """Options of a training command (eetg, baselines)."""
    p.add_argument("--config", default="small", help="preset: small (CPU, minutes) or paper (Table I budgets, GPU)")
    p.add_argument("--budget-scale", type=float, default=None, help=budget_help)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", action="store_true", help="continue a killed run from its last checkpoint")
    add_set(p, "config override, dotted: env.episode_seconds=3, me.batch_size=32, ars.step_size=0.01")
    p.add_argument("--no-evaluate", action="store_true", help="skip the final evaluation")
    p.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="stop cleanly at the last chunk boundary before this many minutes (checkpointed); "
                        "continue with --resume")


def add_sim_to_sim_args(p: argparse.ArgumentParser) -> None:
    """--backend / --set of evaluate and table: re-score runs under other physics."""
    p.add_argument("--backend", choices=("mjx", "c"), default=None,
                   help="re-score under this physics backend (sim-to-sim; with --set, e.g. "
                   "--backend c --set env.solver_iterations=50), beside the run's own evaluation")
    add_set(p, "run-config override for the re-scoring, e.g. env.solver_iterations=50")
