"""``eetg``: MAP-Elites over TGs, then ARS on one policy, into one run directory."""

from __future__ import annotations

import json
from pathlib import Path

from eetg_jax.cli.common import (
    Parser,
    add_distributed_args,
    add_training_args,
    check_run_dir,
    start_processes,
    with_all_devices,
)


def default_run_dir(config: str, seed: int, budget_scale: float | None = None) -> str:
    """runs/eetg-<config>-s<seed>, or runs/eetg-<config>-x<scale>-s<seed> with --budget-scale
    (the directory `baselines` gives EETG at that scale: driver.run_name)."""
    from eetg_jax.driver import run_name

    return f"runs/{run_name('eetg', config, seed, budget_scale)}"


def reuse(run_dir: str, cfg) -> str:
    """What ``--reuse`` does with ``run_dir``: "new" (empty or absent: train), "finished"
    (this configuration's finished run: nothing to train), "resume" (this configuration's
    killed run). A run of another configuration is a ValueError naming what differs."""
    from eetg_jax import driver

    try:
        return driver.existing_run(run_dir, "eetg", cfg, option="--reuse")
    except ValueError as e:
        raise ValueError(
            f"{e}; start another run with another --seed or --run-dir "
            '(make eetg ARGS="--seed 1" or EETG_RUN=runs/NAME)'
        ) from None


def main(argv):
    p = Parser(
        prog="eetg_jax eetg", description="EETG: MAP-Elites over TGs, then ARS on one policy."
    )
    add_training_args(
        p, "set the budgets to Table I x this factor (ratios between algorithms stay the paper's)"
    )
    p.add_argument(
        "--run-dir",
        default=None,
        help="output directory (default runs/eetg-<config>-s<seed>; "
        "runs/eetg-<config>-x<scale>-s<seed> with --budget-scale)",
    )
    p.add_argument(
        "--reuse",
        action="store_true",
        help="a finished run of the same configuration in --run-dir is kept (nothing trained), "
        "a killed one resumes, any other is an error (make eetg passes it)",
    )
    p.add_argument(
        "--print-run-dir",
        action="store_true",
        help="print the run directory these options name and exit (make eetg uses it)",
    )
    add_distributed_args(p)
    args = p.parse_args(argv)
    run_dir = args.run_dir or default_run_dir(args.config, args.seed, args.budget_scale)
    if args.print_run_dir:
        print(run_dir)
        return
    processes = start_processes(args)  # before any other JAX call
    args.set = with_all_devices(args.set, processes)
    from eetg_jax import driver

    cfg = driver.resolve_config("eetg", args.config, args.seed, args.budget_scale, tuple(args.set))
    if args.reuse:
        found = reuse(run_dir, cfg)
        if found == "finished":
            print(f"{run_dir}: the finished run of this configuration, reused (nothing to train)")
            return
        args.resume = args.resume or found == "resume"
    check_run_dir(run_dir, args.resume, "--run-dir")
    import jax

    (me_n, me_k), (ars_n, ars_k) = cfg.me_plan(), cfg.ars_plan()
    print(
        f"EETG ({args.config}) on {jax.devices()[0].device_kind}{over_processes(processes)}: "
        f"MAP-Elites {me_n}x{me_k} steps of {cfg.me.batch_size}, "
        f"ARS {ars_n}x{ars_k} iterations of {2 * cfg.ars.num_directions} rollouts -> {run_dir}"
    )
    from eetg_jax.algorithms import base

    if (rule := base.rule_report(cfg, args.config)) is not None:
        print(rule)
    s = driver.run_algorithm(
        "eetg",
        cfg,
        run_dir,
        resume=args.resume,
        progress=not args.no_progress,
        evaluate=not args.no_evaluate,
        max_minutes=args.max_minutes,
    )
    from eetg_jax import multihost

    if not multihost.is_lead():
        return  # process 0 speaks for the run and alone reads its directory (docs/scaling.md)
    if "stopped_after" in s:
        print(
            json.dumps(
                {
                    "run_dir": run_dir,
                    "stopped_after_chunks": s["stopped_after"],
                    "continue_with": "--resume",
                },
                indent=2,
            )
        )
        return
    me = s.get("map_elites", {})
    print(
        json.dumps(
            {
                "run_dir": run_dir,
                "wall_seconds": s["wall_seconds"],
                "episodes": s["episodes"],
                "coverage": me.get("qd/coverage"),
                "qd_score": me.get("qd/qd_score"),
                "final_ars_mean_return": s["final"].get("ars/mean_return"),
                # the mean policy and its TGs alone on the fixed evaluation set
                "final_fixed_eval_mean_return": s["final"].get("fixed_eval/mean_return"),
                "final_fixed_eval_tg_mean_return": s["final"].get("fixed_eval/tg_mean_return"),
                **s.get("evaluation", {}),
            },
            indent=2,
        )
    )
    print_figures(run_dir)


def over_processes(processes: int) -> str:
    """ " x 4 devices of 2 processes" for a run of several processes, else ""."""
    if processes == 1:
        return ""
    import jax

    return f" x {jax.device_count()} devices of {processes} processes"


def figures_line(s: dict, gain: dict | None = None) -> str:
    """The elite walk check's figures of a grid run's summary, then (``gain``:
    claims.one_seed_gain) the policy against its TGs alone per type, as one seed."""
    w = s["elite_walk"]
    line = (
        f"Elites rolled out {w['seconds']:g} s in their own cells: "
        f"{w['walking_non_beam']}/{w['non_beam']} non-beam cells walk >= {w['min_distance']} m "
        f"(target 40), {w['beams_stayed_on']}/{w['beams']} beams stayed on (target 10)."
    )
    if gain is None:
        return line
    parts = ", ".join(f"{t} {m:+.2f} [{lo:+.2f}, {hi:+.2f}]" for t, (m, lo, hi) in gain.items())
    return (
        f"{line} Policy minus its TGs alone, mean over each type's 20 cells [95 % interval "
        f"over the cells]: {parts}. One seed: the intervals say how much this run's cells "
        f'differ, not what another seed would give (docs/choices.md, "Claims").'
    )


def print_figures(run_dir) -> None:
    """Prints figures_line of a finished run (the last line of `make eetg`)."""
    import numpy as np

    from eetg_jax import claims
    from eetg_jax.run_io import read_summary

    s = read_summary(run_dir)
    if "elite_walk" not in s:
        return
    ev = Path(run_dir) / "evaluation.npz"
    gain = None
    if ev.is_file():
        with np.load(ev) as z:
            if "tg_only" in z:
                gain = claims.one_seed_gain(z["returns"], z["tg_only"])
    print(figures_line(s, gain))
