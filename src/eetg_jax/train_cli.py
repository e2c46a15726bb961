"""Driver of the ``eetg`` command; ``baselines``, ``evaluate`` and ``table`` live in
algorithms/registry.py, whose ``run_algorithm`` trains every algorithm, EETG included."""

from __future__ import annotations

import argparse
import json

import jax

from eetg_jax.algorithms import registry


def eetg_main(argv):
    p = argparse.ArgumentParser(prog="eetg_jax eetg", description="EETG: MAP-Elites over TGs, then ARS on one policy.")
    p.add_argument("--config", default="small", help="preset: small (CPU, minutes) or paper (Table I budgets, GPU)")
    p.add_argument("--budget-scale", type=float, default=None,
                   help="set the budgets to Table I x this factor (ratios between algorithms stay the paper's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--run-dir", default=None, help="output directory (default runs/eetg-<config>-s<seed>)")
    p.add_argument("--resume", action="store_true", help="continue a killed run from its last checkpoint")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override, dotted: env.episode_seconds=3, me.batch_size=32, ars.step_size=0.01")
    p.add_argument("--no-evaluate", action="store_true", help="skip the final evaluation")
    p.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="stop cleanly at the last chunk boundary before this many minutes (checkpointed); "
                        "continue with --resume")
    args = p.parse_args(argv)
    cfg = registry.resolve_config("eetg", args.config, args.seed, args.budget_scale, tuple(args.set))
    run_dir = args.run_dir or f"runs/eetg-{args.config}-s{args.seed}"
    (me_n, me_k), (ars_n, ars_k) = cfg.me_plan(), cfg.ars_plan()
    print(f"EETG ({args.config}) on {jax.devices()[0].device_kind}: MAP-Elites {me_n}x{me_k} steps of "
          f"{cfg.me.batch_size}, ARS {ars_n}x{ars_k} iterations of {2 * cfg.ars.num_directions} rollouts -> {run_dir}")
    s = registry.run_algorithm("eetg", cfg, run_dir, resume=args.resume, progress=not args.no_progress,
                               evaluate=not args.no_evaluate, max_minutes=args.max_minutes)
    if "stopped_after" in s:
        print(json.dumps({"run_dir": run_dir, "stopped_after_chunks": s["stopped_after"],
                          "continue_with": "--resume"}, indent=2))
        return
    me = s.get("map_elites", {})
    print(json.dumps({"run_dir": run_dir, "wall_seconds": s["wall_seconds"], "episodes": s["episodes"],
                      "coverage": me.get("coverage"), "qd_score": me.get("qd_score"),
                      "final_ars_mean_return": s["final"].get("mean_return"), **s.get("evaluation", {})}, indent=2))
