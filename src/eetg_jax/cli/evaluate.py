"""``evaluate``: the paper's evaluation protocol on a finished run."""

from __future__ import annotations

import json

from eetg_jax.cli.common import Parser, add_evaluation_args, run_dir_arg


def main(argv):
    p = Parser(prog="eetg_jax evaluate", description="Evaluate a finished run (paper protocol).")
    p.add_argument("run_dir", type=run_dir_arg)
    add_evaluation_args(p, "the run's")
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
