"""``baselines``: train the algorithms of Table I, each into its own run directory."""

from __future__ import annotations

import json
from pathlib import Path

from eetg_jax.algorithms.registry import ALGORITHMS
from eetg_jax.cli.common import Parser, add_training_args


def main(argv):
    from eetg_jax import driver

    small = driver.SMALL_BUDGET_SCALE
    p = Parser(
        prog="eetg_jax baselines",
        description=(
            "Train the algorithms of Table I "
            "(each into <runs-root>/<algo>-<config>-s<seed>/), resumable. "
            f"Small default: --budget-scale {small} (5 s episodes, as every preset; "
            "PMTG/CMAES-PMTG Ind. use "
            "per-cell ARS with N=4, b=2 and CMA-ES (Ind.) 3 candidates per cell)."
        ),
    )
    p.add_argument(
        "--algos", default=",".join(ALGORITHMS), help=f"comma list of {', '.join(ALGORITHMS)}"
    )
    add_training_args(p, f"Table I budgets x this factor (default {small} for small, 1 for paper)")
    p.add_argument("--runs-root", default="runs")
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
    scale = (
        args.budget_scale
        if args.budget_scale is not None
        else (small if args.config == "small" else None)
    )
    configs = {
        n: driver.resolve_config(n, args.config, args.seed, scale, tuple(args.set)) for n in names
    }
    for name in names:  # every config checked before the first run starts
        cfg = configs[name]
        run_dir = Path(args.runs_root) / f"{name}-{args.config}-s{args.seed}"
        if (run_dir / "summary.json").exists():
            print(f"{name}: finished run in {run_dir}, skipped")
            continue
        resume = args.resume and (run_dir / "checkpoints").exists()
        print(
            f"{name} ({args.config}, TG {cfg.tg_episodes} + policy {cfg.policy_episodes} "
            f"episodes) -> {run_dir}"
        )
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
