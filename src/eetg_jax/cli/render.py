"""``render``: one episode to MP4/GIF with MuJoCo's renderer; ``--run`` renders what a
trained run deploys in that cell (its TG with its policy, or ``--no-policy`` the TG alone)."""

from __future__ import annotations

import dataclasses
import json

from eetg_jax.cli.common import (
    Parser,
    add_world_args,
    check_world_args,
    env_from_args,
    int_in,
    out_file,
    run_dir_arg,
    single_world,
)


def main(argv):
    from eetg_jax.render import MAX_SIDE, VIDEO_FORMATS, render_rollout

    p = Parser(prog="eetg_jax render", description="Render one episode.")
    add_world_args(p)
    p.add_argument(
        "--run",
        default=None,
        metavar="RUN_DIR",
        type=run_dir_arg,
        help="render the run's TG (and policy) for --env's cell instead of --tg",
    )
    p.add_argument(
        "--no-policy", action="store_true", help="with --run: the TG alone, without the policy"
    )
    p.add_argument(
        "--out",
        default="rollout.mp4",
        type=out_file("--out", VIDEO_FORMATS),
        help="output .mp4 or .gif",
    )
    p.add_argument("--fps", type=int_in("--fps", 1, 240), default=30)
    p.add_argument(
        "--width", type=int_in("--width", 16, MAX_SIDE), default=480, help=f"pixels, 16..{MAX_SIDE}"
    )
    p.add_argument(
        "--height",
        type=int_in("--height", 16, MAX_SIDE),
        default=360,
        help=f"pixels, 16..{MAX_SIDE}",
    )
    args = p.parse_args(argv)
    if args.no_policy and not args.run:
        p.error("--no-policy needs --run RUN_DIR")
    check_world_args(args)
    from eetg_jax._setup import require_gl

    require_gl()  # before any compile

    x, tasks, keys, cells = single_world(args)
    policy_fn = params = None
    if args.run:
        from eetg_jax import driver, scoring
        from eetg_jax.config import apply_overrides
        from eetg_jax.envs.a1.env import A1Env

        cfg, genotype, params, net = driver.cell_controller(args.run, int(cells[0]))
        base = dataclasses.replace(cfg.env, episode_seconds=args.seconds)  # the run's engine
        env = A1Env(apply_overrides(base, args.set))
        x = genotype[None]
        if args.no_policy:
            params = None
        else:
            policy_fn = scoring.policy_fn(net)
    else:
        env = env_from_args(args)
    info = render_rollout(
        env,
        x[0],
        tasks,
        keys[0],
        cells[0],
        args.out,
        fps=args.fps,
        width=args.width,
        height=args.height,
        policy_fn=policy_fn,
        policy_params=params,
    )
    if args.run:
        from eetg_jax import tg

        info.update(run=args.run, tg=tg.format_tg(x[0]), policy=not args.no_policy)
    print(json.dumps(info))
