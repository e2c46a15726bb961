"""``baselines``: train the algorithms of Table I, each into its own run directory."""

from __future__ import annotations

import json
from pathlib import Path

from eetg_jax.algorithms import base
from eetg_jax.algorithms.registry import ALGORITHMS, TABLE_I
from eetg_jax.cli.common import (
    Parser,
    add_distributed_args,
    add_training_args,
    check_run_dir,
    start_processes,
    with_all_devices,
)


def main(argv):
    from eetg_jax import driver

    small = driver.SMALL_BUDGET_SCALE
    p = Parser(
        prog="eetg_jax baselines",
        description=(
            "Train the algorithms of Table I "
            "(each into <runs-root>/<algo>-<config>-x<scale>-s<seed>/, "
            "<algo>-<config>-s<seed>/ at the preset's budgets), resumable; "
            "a finished run of the same configuration is reused, another is an error. "
            f"Small default: --budget-scale {small} (5 s episodes, as every preset). "
            "ARS's directions (per cell for Ind.) and CMA-ES's candidates come from the "
            "budget rule at each run's budget (docs/choices.md); each run prints them."
        ),
    )
    p.add_argument(
        "--algos",
        default=",".join(TABLE_I),
        help=f"comma list of {', '.join(ALGORITHMS)} (default: the seven of Table I; "
        "ppo_pmtg, PMTG (Enc.) trained by brax's PPO, by name)",
    )
    add_training_args(p, f"Table I budgets x this factor (default {small} for small, 1 for paper)")
    p.add_argument("--runs-root", default="runs")
    add_distributed_args(p)
    args = p.parse_args(argv)
    names = [n.strip() for n in args.algos.split(",") if n.strip()]
    bad = [n for n in names if n not in ALGORITHMS]
    if bad:
        p.error(f"unknown algorithm(s) {', '.join(bad)}; allowed: {', '.join(ALGORITHMS)}")
    if not names:
        p.error(f"--algos {args.algos!r} names no algorithm; allowed: {', '.join(ALGORITHMS)}")
    if len(set(names)) != len(names):
        p.error(f"--algos {args.algos!r} names an algorithm twice")
    if Path(args.runs_root).exists() and not Path(args.runs_root).is_dir():
        p.error(f"--runs-root {args.runs_root!r} is a file, not a directory")
    args.set = with_all_devices(args.set, start_processes(args))  # before any other JAX call
    from eetg_jax import multihost

    scale = (
        args.budget_scale
        if args.budget_scale is not None
        else (small if args.config == "small" else None)
    )
    configs = {
        n: driver.resolve_config(n, args.config, args.seed, scale, tuple(args.set)) for n in names
    }
    plan = {}  # every run directory checked before the first run starts
    for name in names:
        cfg = configs[name]
        run_dir = Path(  # process 0 looks at the runs root, for every process
            multihost.lead_value(
                lambda name=name, cfg=cfg: str(
                    run_dir_for(Path(args.runs_root), name, args.config, args.seed, scale, cfg)
                )
            )
        )
        try:
            found = driver.existing_run(run_dir, name, cfg, option=f"--algos {name}")
        except ValueError as e:
            raise ValueError(
                f"{e}; train it with another --seed or --runs-root, or remove {run_dir}"
            ) from None
        if found != "finished":
            check_run_dir(str(run_dir), args.resume and found == "resume", "run directory")
        plan[name] = run_dir, found
    for name in names:
        cfg = configs[name]
        run_dir, found = plan[name]
        if found == "finished":
            print(f"{name}: the finished run of this configuration in {run_dir}, reused")
            continue
        resume = found == "resume"  # check_run_dir refused it without --resume
        print(
            f"{name} ({args.config}, TG {cfg.tg_episodes} + policy {cfg.policy_episodes} "
            f"episodes) -> {run_dir}"
        )
        if (rule := base.rule_report(cfg, args.config)) is not None:
            for line in rule.splitlines():  # ARS's sizing, then CMA-ES's
                print(f"{name}: {line}")
        s = driver.run_algorithm(
            name,
            cfg,
            str(run_dir),
            resume=resume,
            progress=not args.no_progress,
            evaluate=not args.no_evaluate,
            max_minutes=args.max_minutes,
        )
        if "stopped_after" in s:
            print(
                f"{name}: stopped after {s['stopped_after']} chunks (--max-minutes); "
                "continue with --resume"
            )
            continue
        print(
            json.dumps(
                {
                    "algorithm": name,
                    "wall_seconds": s["wall_seconds"],
                    "episodes": s["episodes"],
                    **s.get("evaluation", {}),
                },
                indent=2,
            )
        )


def run_dir_for(runs_root: Path, name: str, preset: str, seed: int, scale, cfg) -> Path:
    """``runs_root/driver.run_name(...)``; a run written before the name held the scale
    (``<algo>-<preset>-s<seed>``, e.g. results/table1_small_cpu) is used instead when it
    holds this very configuration, so that it is reused or resumed, not trained again."""
    from eetg_jax import driver

    run_dir = runs_root / driver.run_name(name, preset, seed, scale)
    older = runs_root / driver.run_name(name, preset, seed)
    if run_dir.exists() or older == run_dir:
        return run_dir
    try:
        same = driver.existing_run(older, name, cfg) != "new"
    except ValueError:  # another configuration (e.g. make eetg's preset): not this run
        same = False
    return older if same else run_dir
