"""``render``: one episode to MP4/GIF with MuJoCo's renderer."""

from __future__ import annotations

import argparse
import json

from eetg_jax.cli.common import add_world_args, env_from_args, single_world



def main(argv):
    p = argparse.ArgumentParser(prog="eetg_jax render", description="Render one episode.")
    add_world_args(p)
    p.add_argument("--out", default="rollout.mp4", help="output .mp4 or .gif")
    p.add_argument("--fps", type=int, default=30)
    p.add_argument("--width", type=int, default=480)
    p.add_argument("--height", type=int, default=360)
    args = p.parse_args(argv)
    from eetg_jax.render import render_rollout

    x, tasks, keys, cells = single_world(args)
    env = env_from_args(args)
    info = render_rollout(env, x[0], tasks, keys[0], cells[0], args.out, fps=args.fps, width=args.width,
                          height=args.height)
    print(json.dumps(info))
