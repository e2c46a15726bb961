"""``terrain``: draw a cell's heightfield to PNG and/or save it as .npz."""

from __future__ import annotations

import numpy as np

from eetg_jax.cli.common import Parser, add_world_args, check_world_args, out_file, single_world


def main(argv):
    p = Parser(prog="eetg_jax terrain", description="Draw or save the terrain of one environment.")
    add_world_args(p)
    p.add_argument(
        "--png", type=out_file("--png", (".png", ".pdf", ".svg", ".jpg")), help="output PNG path"
    )
    p.add_argument(
        "--npz",
        type=out_file("--npz", (".npz",)),
        help="output .npz path (heights [nx, ny] m, x, y, start)",
    )
    args = p.parse_args(argv)
    if not args.png and not args.npz:
        p.error("give --png and/or --npz")
    check_world_args(args)
    import jax

    from eetg_jax.envs.a1 import terrain

    _, tasks, keys, _ = single_world(args)
    task = jax.tree.map(lambda a: a[0], tasks)
    h = np.asarray(terrain.heights(task, keys[0]))
    if args.npz:
        np.savez(args.npz, heights=h, x=terrain.XS, y=terrain.YS, start=np.array(terrain.START))
        print(f"wrote {args.npz}")
    if args.png:
        from eetg_jax.plots import plot_heightfield

        plot_heightfield(h, f"{args.env} (param {float(task.param):.3f})", args.png)
        print(f"wrote {args.png}")
