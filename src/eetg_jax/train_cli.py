"""Drivers for ``eetg``, ``baselines``, ``evaluate`` and ``table`` (all file I/O here)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax
import numpy as np

from eetg_jax import config as cfgmod
from eetg_jax import terrain
from eetg_jax.algorithms import eetg
from eetg_jax.evaluation import Deployment, per_type_medians
from eetg_jax.run_io import RunDir, run_phases


def _common_args(p: argparse.ArgumentParser, default_config: str = "small"):
    p.add_argument("--config", default=default_config, help="preset: small (CPU, minutes) or paper (Table I budgets, GPU)")
    p.add_argument("--budget-scale", type=float, default=None,
                   help="set the budgets to Table I x this factor (ratios between algorithms stay the paper's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--run-dir", default=None, help="output directory (default runs/<algo>-<config>-s<seed>)")
    p.add_argument("--resume", action="store_true", help="continue a killed run from its last checkpoint")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override, dotted: env.episode_seconds=3, me.batch_size=32, ars.step_size=0.01")
    p.add_argument("--no-progress", action="store_true", help="no progress line on stderr")


def resolve_eetg_config(args) -> eetg.EETGConfig:
    presets = eetg.presets()
    if args.config not in presets:
        raise ValueError(f"unknown config {args.config!r}; allowed: {', '.join(presets)}")
    cfg = dataclasses.replace(presets[args.config], seed=args.seed)
    if args.budget_scale is not None:
        cfg = eetg.scale_budget(cfg, args.budget_scale)
    return cfgmod.apply_overrides(cfg, args.set)


def run_eetg(cfg: eetg.EETGConfig, run_dir: str, resume: bool = False, progress: bool = True,
             stop_after: int | None = None, evaluate: bool = True, pieces: eetg.Pieces | None = None) -> dict:
    """Trains EETG into run_dir and returns the summary (also written as summary.json)."""
    run = RunDir(run_dir, resume=resume)
    if resume and (run.path / "config.json").exists():
        saved = json.loads((run.path / "config.json").read_text())
        saved.pop("algorithm", None)
        if saved != json.loads(json.dumps(cfgmod.to_dict(cfg))):
            raise ValueError(f"--resume with a different configuration than {run.path / 'config.json'}")
    run.write_json("config.json", {"algorithm": "eetg", **cfgmod.to_dict(cfg)})
    t0 = time.time()
    pieces = pieces or eetg.build(cfg)
    phases = eetg.make_phases(cfg, pieces)
    carry, rows = run_phases(run, phases, eetg.initial_carry(cfg, pieces), cfg.seed, resume, progress, stop_after)
    if stop_after is not None and len(rows) < sum(p.num_chunks for p in phases):
        return {"stopped_after": len(rows), "carry": carry}
    summary = _summarise(cfg, pieces, carry, rows, time.time() - t0, run, evaluate)
    run.write_json("summary.json", summary)
    return {**summary, "carry": carry}


def _summarise(cfg, pieces, carry, rows, seconds, run, evaluate):
    from eetg_jax import plots

    rep = carry["me"].repertoire
    fitness = np.asarray(rep.fitnesses)
    plots.plot_grid(fitness, str(run.path / "grid.png"), "EETG elite fitness per cell")
    me_rows = [r for r in rows if r["phase"] == "map_elites"]
    ars_rows = [r for r in rows if r["phase"] == "ars"]
    if me_rows:
        ev = [r["evaluations"] for r in me_rows]
        plots.plot_curves(ev, {"QD score": [r["qd_score"] for r in me_rows]}, "episodes", "QD score", str(run.path / "qd_score.png"))
        plots.plot_curves(ev, {"coverage": [r["coverage"] for r in me_rows]}, "episodes", "coverage", str(run.path / "coverage.png"))
    if ars_rows:
        plots.plot_curves([r["evaluations"] for r in ars_rows], {"mean return": [r["mean_return"] for r in ars_rows],
                          "max return": [r["max_return"] for r in ars_rows]}, "episodes", "ARS return", str(run.path / "ars_return.png"))
    tg_spent = me_rows[-1]["evaluations"] if me_rows else cfg.me.num_init_cells
    total = rows[-1]["evaluations"] if rows else 0
    summary = {
        "algorithm": "eetg",
        "device": jax.devices()[0].device_kind,
        "wall_seconds": round(seconds, 1),
        "episodes": {"tg_optimisation": int(tg_spent), "policy_optimisation": int(total - tg_spent), "total": int(total),
                     "budget_tg": cfg.tg_episodes, "budget_policy": cfg.policy_episodes},
        "episodes_per_second": round(total / max(seconds, 1e-9), 1),
        "final": {k: v for k, v in rows[-1].items()} if rows else {},
        "map_elites": me_rows[-1] if me_rows else {},
        "elite_fitness": [None if not np.isfinite(f) else float(f) for f in fitness],
    }
    if evaluate:
        summary["evaluation"] = evaluate_eetg(cfg, pieces, carry, run)
    return summary


def evaluate_eetg(cfg, pieces, carry, run, replications: int | None = None) -> dict:
    """Paper protocol on the final grid: elite TG + policy vs the elite TG alone."""
    reps = replications or cfg.eval_replications
    dep = Deployment(pieces.env, pieces.net, replications=reps, batch_size=cfg.eval_batch)
    rep = carry["me"].repertoire
    # An empty cell (no elite) is deployed with the best elite of its type, else of the grid.
    genotypes = fill_empty(np.asarray(rep.genotypes), np.asarray(rep.fitnesses))
    key = jax.random.key(cfg.seed + 10_000)
    with_policy = dep.evaluate(key, genotypes, (carry["ars"].policy_params, carry["ars"].normalizer))
    tg_only = dep.evaluate(key, genotypes)
    np.savez(run.path / "evaluation.npz", policy=with_policy, tg_only=tg_only)
    return {"replications": reps, "median_return_policy": per_type_medians(with_policy),
            "median_return_tg_only": per_type_medians(tg_only)}


def fill_empty(genotypes: np.ndarray, fitnesses: np.ndarray) -> np.ndarray:
    out = genotypes.copy()
    ok = np.isfinite(fitnesses)
    if not ok.any():
        return out
    for c in np.where(~ok)[0]:
        t = c // terrain.NUM_VARIANTS
        same = [i for i in range(t * 20, t * 20 + 20) if ok[i]]
        pool = same or list(np.where(ok)[0])
        out[c] = genotypes[max(pool, key=lambda i: fitnesses[i])]
    return out


def eetg_main(argv):
    p = argparse.ArgumentParser(prog="eetg_jax eetg", description="EETG: MAP-Elites over TGs, then ARS on one policy.")
    _common_args(p)
    args = p.parse_args(argv)
    cfg = resolve_eetg_config(args)
    run_dir = args.run_dir or f"runs/eetg-{args.config}-s{args.seed}"
    (me_n, me_k), (ars_n, ars_k) = cfg.me_plan(), cfg.ars_plan()
    print(f"EETG ({args.config}) on {jax.devices()[0].device_kind}: MAP-Elites {me_n}x{me_k} steps of "
          f"{cfg.me.batch_size}, ARS {ars_n}x{ars_k} iterations of {2 * cfg.ars.num_directions} rollouts -> {run_dir}")
    summary = run_eetg(cfg, run_dir, resume=args.resume, progress=not args.no_progress)
    ev = summary.get("evaluation", {})
    print(json.dumps({"run_dir": run_dir, "wall_seconds": summary["wall_seconds"], "episodes": summary["episodes"],
                      "coverage": summary["map_elites"].get("coverage"), "qd_score": summary["map_elites"].get("qd_score"),
                      **ev}, indent=2))


def baselines_main(argv):
    from eetg_jax.algorithms import registry

    registry.baselines_main(argv)


def evaluate_main(argv):
    from eetg_jax.algorithms import registry

    registry.evaluate_main(argv)


def table_main(argv):
    from eetg_jax.algorithms import registry

    registry.table_main(argv)
