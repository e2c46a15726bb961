"""Command line: ``python -m eetg_jax <command> --help``.

The library returns arrays and metrics; this module does all printing and file I/O.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

COMMANDS = {}


def command(name, help_):
    def deco(fn):
        COMMANDS[name] = (fn, help_)
        return fn

    return deco


def _env_from_args(args, **overrides):
    from eetg_jax.config import EnvConfig, apply_overrides
    from eetg_jax.env import A1Env

    cfg = EnvConfig(episode_seconds=args.seconds, **overrides)
    cfg = apply_overrides(cfg, getattr(args, "set", None) or [])
    return A1Env(cfg)


def _single_world(args):
    """(genotype (1,5), tasks, keys, cells) for --env/--tg/--noise/--seed."""
    import jax
    import jax.numpy as jnp

    from eetg_jax import terrain, tg

    env_type, param, cell = terrain.parse_env(args.env)
    x = jnp.asarray(tg.parse_tg(args.tg))[None]
    key = jax.random.key(args.seed)
    k_noise, k_terrain = jax.random.split(key)
    nominal = cell if cell is not None else env_type * terrain.NUM_VARIANTS
    if cell is not None:
        task = terrain.cell_task(jnp.int32(cell), k_noise, noise=args.noise)
    else:
        task = terrain.EnvTask(jnp.int32(env_type), jnp.float32(param))
        if args.noise:
            task = task._replace(param=task.param + jax.random.normal(k_noise) * terrain.CELL_WIDTH[env_type])
    tasks = jax.tree.map(lambda a: jnp.asarray(a)[None], task)
    return x, tasks, k_terrain[None], jnp.array([nominal], jnp.int32)


def _add_world_args(p, seconds=5.0):
    p.add_argument("--env", default="slope:10", help="TYPE:INDEX (stairs:19) or TYPE=VALUE (slope=-5.0, beam=0.4)")
    p.add_argument("--tg", default="swing=0.08,turn=0,lift=0.05,y=0,gait=trot", help="TG spec, e.g. swing=0.05,turn=0,lift=0.08,y=0,gait=trot")
    p.add_argument("--seconds", type=float, default=seconds, help="episode length (s)")
    p.add_argument("--noise", action="store_true", help="add the training/evaluation noise on the environment parameter")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="EnvConfig override, e.g. reward.target_vx=0.4 (repeatable)")


@command("rollout", "run one TG (optionally with a policy checkpoint) in one environment")
def cmd_rollout(argv):
    p = argparse.ArgumentParser(prog="eetg_jax rollout", description="Run one open-loop TG episode.")
    _add_world_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    import jax

    from eetg_jax import rollout as R

    x, tasks, keys, cells = _single_world(args)
    env = _env_from_args(args)
    t0 = time.time()
    res = jax.tree.map(np.asarray, R.make_rollout(env)(x, tasks, keys, cells))
    out = {
        "env": args.env,
        "param": float(tasks.param[0]),
        "tg": args.tg,
        "return": float(res.ret[0]),
        "distance_x": float(res.distance_x[0]),
        "mean_vx": float(res.mean_vx[0]),
        "fell": bool(res.fell[0]),
        "nan": bool(res.nan[0]),
        "steps": int(res.steps[0]),
        "seconds": float(res.steps[0] * env.config.ctrl_dt),
        "reward_terms": {k: float(v[0]) for k, v in res.terms.items()},
        "wall_seconds": round(time.time() - t0, 3),
    }
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:>14}: {v}")


@command("terrain", "draw a cell's heightfield to PNG and/or save it as .npz")
def cmd_terrain(argv):
    p = argparse.ArgumentParser(prog="eetg_jax terrain", description="Draw or save the terrain of one environment.")
    _add_world_args(p)
    p.add_argument("--png", help="output PNG path")
    p.add_argument("--npz", help="output .npz path (heights [nx, ny] m, x, y, start)")
    args = p.parse_args(argv)
    if not args.png and not args.npz:
        p.error("give --png and/or --npz")
    from eetg_jax import terrain

    _, tasks, keys, _ = _single_world(args)
    import jax

    task = jax.tree.map(lambda a: a[0], tasks)
    h = np.asarray(terrain.heights(task, keys[0]))
    if args.npz:
        np.savez(args.npz, heights=h, x=terrain.XS, y=terrain.YS, start=np.array(terrain.START))
        print(f"wrote {args.npz}")
    if args.png:
        from eetg_jax.plots import plot_heightfield

        plot_heightfield(h, f"{args.env} (param {float(task.param):.3f})", args.png)
        print(f"wrote {args.png}")


@command("render", "render a rollout to MP4/GIF with MuJoCo's renderer")
def cmd_render(argv):
    p = argparse.ArgumentParser(prog="eetg_jax render", description="Render one episode.")
    _add_world_args(p)
    p.add_argument("--out", default="rollout.mp4", help="output .mp4 or .gif")
    p.add_argument("--fps", type=int, default=30)
    p.add_argument("--width", type=int, default=480)
    p.add_argument("--height", type=int, default=360)
    args = p.parse_args(argv)
    from eetg_jax.render import render_rollout

    x, tasks, keys, cells = _single_world(args)
    env = _env_from_args(args)
    info = render_rollout(env, x[0], tasks, keys[0], cells[0], args.out, fps=args.fps, width=args.width, height=args.height)
    print(json.dumps(info))


@command("bench", "physics steps/s and episodes/s against batch size (MJX vs MuJoCo C)")
def cmd_bench(argv):
    from eetg_jax.bench import main as bench_main

    bench_main(argv)


@command("eetg", "run EETG: MAP-Elites over TGs, then ARS on one policy")
def cmd_eetg(argv):
    from eetg_jax.train_cli import eetg_main

    eetg_main(argv)


@command("baselines", "run the baselines and ablations of Table I")
def cmd_baselines(argv):
    from eetg_jax.algorithms.registry import baselines_main

    baselines_main(argv)


@command("evaluate", "evaluate a finished run with the paper's protocol")
def cmd_evaluate(argv):
    from eetg_jax.algorithms.registry import evaluate_main

    evaluate_main(argv)


@command("table", "evaluate every finished run and write results/table1.{md,csv} and figures")
def cmd_table(argv):
    from eetg_jax.algorithms.registry import table_main

    table_main(argv)


# Issue 15 (adapt/): trial and error over a finished run's repertoire.
@command("adapt", "transfer map + Intelligent Trial and Error of a finished EETG run (adaptation.{md,csv,png})")
def cmd_adapt(argv):
    from eetg_jax.adapt.driver import adapt_main

    adapt_main(argv)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: python -m eetg_jax <command> [options]\n\ncommands:")
        for name, (_, h) in COMMANDS.items():
            print(f"  {name:<10} {h}")
        return 0
    name = argv[0]
    if name not in COMMANDS:
        print(f"error: unknown command {name!r}; choose from: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    from eetg_jax.utils import enable_compile_cache

    enable_compile_cache()
    try:
        COMMANDS[name][0](argv[1:])
    except (ValueError, KeyError, FileNotFoundError, FileExistsError) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else e
        print(f"error: {msg}", file=sys.stderr)
        return 2
    return 0
