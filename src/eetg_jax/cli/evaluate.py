"""``evaluate``: the paper's evaluation protocol on a finished run."""

from __future__ import annotations

import json

from eetg_jax.cli.common import Parser, add_sim_to_sim_args, int_in, run_dir_arg


def main(argv):
    p = Parser(prog="eetg_jax evaluate", description="Evaluate a finished run (paper protocol).")
    p.add_argument("run_dir", type=run_dir_arg)
    p.add_argument(
        "--replications",
        type=int_in("--replications", 1, 100_000),
        default=None,
        help="default: the run's config (small 2, paper 20)",
    )
    p.add_argument(
        "--num-devices",
        type=int_in("--num-devices", 1, 4096),
        default=None,
        help="local devices to spread it over (default: the run's config)",
    )
    add_sim_to_sim_args(p)
    args = p.parse_args(argv)
    from eetg_jax import driver

    if args.backend or args.set:
        from eetg_jax import sim_to_sim

        print(
            json.dumps(
                sim_to_sim.reevaluate(args.run_dir, args.backend, args.set, args.replications),
                indent=2,
            )
        )
        return

    from eetg_jax.utils import Stages

    with Stages("evaluate") as stages:
        out = driver.evaluate_run(
            args.run_dir, args.replications, num_devices=args.num_devices, status=stages.stage
        )
    print(json.dumps(out, indent=2))
