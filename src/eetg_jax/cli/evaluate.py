"""``evaluate``: the paper's evaluation protocol on a finished run."""

from __future__ import annotations

import argparse
import json

from eetg_jax.cli.common import (
    Parser,
    add_distributed_args,
    add_evaluation_args,
    run_dir_arg,
    start_processes,
)


def main(argv):
    p = Parser(prog="eetg_jax evaluate", description="Evaluate a finished run (paper protocol).")
    # Checked after joining the processes: only process 0 needs the run directory.
    p.add_argument("run_dir", help="a run directory written by eetg or baselines")
    add_evaluation_args(p, "the run's")
    add_distributed_args(p)
    args = p.parse_args(argv)
    processes = start_processes(args)  # before any other JAX call
    from eetg_jax import driver, multihost

    def check_run_dir():
        try:
            run_dir_arg(args.run_dir)
        except argparse.ArgumentTypeError as e:
            raise ValueError(str(e)) from None

    try:
        multihost.lead_value(check_run_dir)
    except ValueError as e:
        p.error(f"argument run_dir: {e}")

    if args.backend or args.set:
        if processes > 1:
            raise ValueError(
                f"evaluate --backend/--set (sim-to-sim re-scoring) runs in one process, "
                f"not {processes}; start it once, without --num-processes"
            )
        from eetg_jax import sim_to_sim

        print(
            json.dumps(
                sim_to_sim.reevaluate(args.run_dir, args.backend, args.set, args.replications),
                indent=2,
            )
        )
        return

    from eetg_jax.utils import Stages

    num_devices = args.num_devices
    if num_devices is None and processes > 1:  # every device of every process
        import jax

        num_devices = jax.device_count()
    with Stages("evaluate") as stages:
        out = driver.evaluate_run(
            args.run_dir, args.replications, num_devices=num_devices, status=stages.stage
        )
    print(json.dumps(out, indent=2))
