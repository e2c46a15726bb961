"""Name -> algorithm table of Table I, and the drivers ``baselines``, ``evaluate``,
``table`` (all file I/O of the baselines is here).

Every algorithm exposes the same five functions over its own frozen config:
``build(cfg) -> pieces``, ``initial_carry(cfg, pieces)``, ``make_phases(cfg, pieces) ->
[run_io.Phase]`` and ``deploy(cfg, pieces, carry, replications) -> returns [80, R]``
(the paper's protocol through evaluation.Deployment), plus ``presets()``. Phases whose
name starts with "ars" are policy optimisation, the others TG optimisation.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from eetg_jax import config as cfgmod
from eetg_jax import sim_to_sim, terrain
from eetg_jax.algorithms import cmaes_pmtg, common, eetg, eetg_itr, pmtg
from eetg_jax.evaluation import per_type_medians
from eetg_jax.run_io import RunDir, run_phases


@dataclasses.dataclass(frozen=True)
class Algorithm:
    name: str
    label: str  # as in the paper's Table I / figures
    config_cls: type
    presets: Callable[[], dict]
    build: Callable
    initial_carry: Callable
    make_phases: Callable
    deploy: Callable


def _eetg_deploy(cfg, pieces, carry, replications, with_policy=True):
    return eetg_itr.deploy_grid_policy(cfg, pieces, carry, replications, with_policy)


ALGORITHMS: dict[str, Algorithm] = {
    "eetg": Algorithm("eetg", "EETG", eetg.EETGConfig, eetg.presets, eetg.build, eetg.initial_carry,
                      eetg.make_phases, _eetg_deploy),
    "pmtg_enc": Algorithm("pmtg_enc", "PMTG (Enc.)", pmtg.PMTGConfig, lambda: pmtg.presets(False), pmtg.build,
                          pmtg.initial_carry, pmtg.make_phases, pmtg.deploy),
    "pmtg_ind": Algorithm("pmtg_ind", "PMTG (Ind.)", pmtg.PMTGConfig, lambda: pmtg.presets(True), pmtg.build,
                          pmtg.initial_carry, pmtg.make_phases, pmtg.deploy),
    "cmaes_pmtg_enc": Algorithm("cmaes_pmtg_enc", "CMAES-PMTG (Enc.)", cmaes_pmtg.CMAESPMTGConfig,
                                lambda: cmaes_pmtg.presets(False), cmaes_pmtg.build, cmaes_pmtg.initial_carry,
                                cmaes_pmtg.make_phases, cmaes_pmtg.deploy),
    "cmaes_pmtg_ind": Algorithm("cmaes_pmtg_ind", "CMAES-PMTG (Ind.)", cmaes_pmtg.CMAESPMTGConfig,
                                lambda: cmaes_pmtg.presets(True), cmaes_pmtg.build, cmaes_pmtg.initial_carry,
                                cmaes_pmtg.make_phases, cmaes_pmtg.deploy),
    "eetg_itr": Algorithm("eetg_itr", "EETG Itr.", eetg_itr.ItrConfig, lambda: eetg_itr.presets(False),
                          eetg_itr.build, eetg_itr.initial_carry, eetg_itr.make_phases, eetg_itr.deploy),
    "eetg_itr_policy": Algorithm("eetg_itr_policy", "EETG Itr.+Policy", eetg_itr.ItrConfig,
                                 lambda: eetg_itr.presets(True), eetg_itr.build, eetg_itr.initial_carry,
                                 eetg_itr.make_phases, eetg_itr.deploy),
}
assert set(ALGORITHMS) == set(common.PAPER_BUDGETS)
MAIN = ["eetg", "pmtg_enc", "pmtg_ind", "cmaes_pmtg_enc", "cmaes_pmtg_ind"]  # Fig. 3
ABLATION = ["eetg", "eetg_itr", "eetg_itr_policy"]  # Fig. 4
SMALL_BUDGET_SCALE = 2e-4


def resolve_config(name: str, preset: str, seed: int = 0, budget_scale: float | None = None,
                   overrides: tuple[str, ...] = ()):
    """Preset -> seed -> Table I budgets x scale -> dotted overrides."""
    presets = ALGORITHMS[name].presets()
    if preset not in presets:
        raise ValueError(f"unknown config {preset!r}; allowed: {', '.join(presets)}")
    cfg = dataclasses.replace(presets[preset], seed=seed)
    if budget_scale is not None:
        tg_eps, pol_eps = common.scaled_budget(name, budget_scale)
        cfg = dataclasses.replace(cfg, tg_episodes=tg_eps, policy_episodes=pol_eps)
    return cfgmod.apply_overrides(cfg, list(overrides))


def planned_episodes(phases) -> dict[str, int]:
    """Episodes the phases will spend, by kind."""
    out = {"tg_optimisation": 0, "policy_optimisation": 0}
    for p in phases:
        kind = "policy_optimisation" if p.name.startswith("ars") else "tg_optimisation"
        out[kind] += p.start_evaluations + p.num_chunks * p.chunk_evaluations
    return out


def spent_episodes(rows: list[dict], phases) -> dict[str, int]:
    """Episodes actually counted by the chunks (history rows), by kind; the random ME
    initialisation is added to the TG count (it runs in a phase start)."""
    out = {"tg_optimisation": 0, "policy_optimisation": 0}
    prev = 0
    for r in rows:
        kind = "policy_optimisation" if str(r["phase"]).startswith("ars") else "tg_optimisation"
        out[kind] += int(r["evaluations"]) - prev
        prev = int(r["evaluations"])
    return out


def run_algorithm(name: str, cfg, run_dir: str, resume: bool = False, progress: bool = True,
                  stop_after: int | None = None, evaluate: bool = True, pieces: Any = None,
                  max_minutes: float | None = None) -> dict:
    """Trains one algorithm into run_dir (resumable) and writes summary.json and plots.

    Returns the summary plus "carry" (the final state pytree); a run stopped early by
    ``stop_after`` or ``max_minutes`` returns {"stopped_after": chunks, "carry": ...}.
    """
    algo = ALGORITHMS[name]
    run = RunDir(run_dir, resume=resume)
    cfg_dict = json.loads(json.dumps(cfgmod.to_dict(cfg)))
    saved_path = run.path / "config.json"
    if resume and saved_path.exists():
        saved = json.loads(saved_path.read_text())
        if saved.pop("algorithm", name) != name:
            raise ValueError(f"--resume with algorithm {name!r}, but {saved_path} is a different algorithm")
        # Keys added since the run started (e.g. env.backend) take their defaults.
        saved = json.loads(json.dumps(cfgmod.to_dict(cfgmod.from_dict(algo.config_cls, saved))))
        # The device count may change between sessions: results agree up to SPMD rounding.
        diff = sorted(k for k in set(saved) | set(cfg_dict)
                      if k != "num_devices" and saved.get(k) != cfg_dict.get(k))
        if diff:
            raise ValueError(f"--resume with a configuration that differs from {saved_path} in: {', '.join(diff)}")
    run.write_json("config.json", {"algorithm": name, **cfg_dict})
    t0 = time.time()
    pieces = pieces or algo.build(cfg)
    phases = algo.make_phases(cfg, pieces)
    if max_minutes is not None and not max_minutes > 0:
        raise ValueError(f"--max-minutes must be > 0, got {max_minutes}")
    carry, rows = run_phases(run, phases, algo.initial_carry(cfg, pieces), cfg.seed, resume, progress, stop_after,
                             None if max_minutes is None else 60.0 * max_minutes)
    if len(rows) < sum(p.num_chunks for p in phases):
        return {"stopped_after": len(rows), "carry": carry}
    write_plots(run.path, rows, carry)
    spent = spent_episodes(rows, phases)
    summary = {
        "algorithm": name,
        "device": jax.devices()[0].device_kind,
        "wall_seconds": round(time.time() - t0, 1),
        "episodes": {**spent, "total": sum(spent.values()), "planned": planned_episodes(phases),
                     "budget_tg": cfg.tg_episodes, "budget_policy": cfg.policy_episodes},
        "episodes_per_second": round(sum(spent.values()) / max(time.time() - t0, 1e-9), 1),
        "final": rows[-1] if rows else {},
    }
    if "me" in carry:
        fitness = np.asarray(carry["me"].repertoire.fitnesses)
        summary["elite_fitness"] = [float(f) if np.isfinite(f) else None for f in fitness]
        summary["map_elites"] = [r for r in rows if r.get("qd_score", "") != ""][-1]
    if evaluate:
        summary["evaluation"] = evaluate_run(run.path, cfg=cfg, pieces=pieces, carry=carry)
    run.write_json("summary.json", summary)
    return {**summary, "carry": carry}


def write_plots(path: Path, rows: list[dict], carry: Any) -> None:
    """grid.png (elite fitness) for grid algorithms; QD score, coverage and ARS return
    against episodes from the history rows."""
    from eetg_jax import plots

    path = Path(path)
    if "me" in carry:
        plots.plot_grid(np.asarray(carry["me"].repertoire.fitnesses), str(path / "grid.png"))
    me = [r for r in rows if r.get("qd_score", "") != ""]
    if me:
        ev = [r["evaluations"] for r in me]
        plots.plot_curves(ev, {"QD score": [r["qd_score"] for r in me]}, "episodes", "QD score", str(path / "qd_score.png"))
        plots.plot_curves(ev, {"coverage": [r["coverage"] for r in me]}, "episodes", "coverage", str(path / "coverage.png"))
    pol = [r for r in rows if str(r["phase"]).startswith("ars") and r.get("mean_return", "") != ""]
    if pol:
        plots.plot_curves([r["evaluations"] for r in pol], {"mean return": [r["mean_return"] for r in pol],
                          "max return": [r.get("max_return", np.nan) for r in pol]}, "episodes", "ARS return",
                          str(path / "ars_return.png"))


def _load(run_path: Path):
    saved = json.loads((run_path / "config.json").read_text())
    name = saved.pop("algorithm")
    return name, cfgmod.from_dict(ALGORITHMS[name].config_cls, saved)


def evaluate_run(run_path, replications: int | None = None, cfg=None, pieces=None, carry: Any = None,
                 num_devices: int | None = None, tag: str = "") -> dict:
    """Deploys a run's final TG(s)/policy(ies) (80 cells, noise, R replications);
    writes evaluation{tag}.npz (returns [80, R]) and evaluation{tag}.json into the run.
    ``num_devices`` overrides the run's own (e.g. a run trained on 8 GPUs evaluated on 1);
    a ``cfg`` with other env settings re-scores it (sim_to_sim.py, with a tag)."""
    run_path = Path(run_path)
    name, saved_cfg = _load(run_path)
    cfg = cfg or saved_cfg
    if num_devices is not None:
        cfg = dataclasses.replace(cfg, num_devices=num_devices)
    algo = ALGORITHMS[name]
    pieces = pieces or algo.build(cfg)
    if carry is None:
        restored = RunDir(run_path, resume=True).restore(algo.initial_carry(cfg, pieces))
        if restored is None:
            raise FileNotFoundError(f"no checkpoint in {run_path / 'checkpoints'}")
        carry = restored[0]
    reps = replications or cfg.eval_replications
    returns = np.asarray(algo.deploy(cfg, pieces, carry, reps))
    arrays = {"returns": returns}
    if name in ABLATION:  # EETG variants: the elite TGs alone on the same noise draws
        arrays["tg_only"] = np.asarray(algo.deploy(cfg, pieces, carry, reps, with_policy=False))
    np.savez(run_path / f"evaluation{tag}.npz", **arrays)
    out = {"algorithm": name, "replications": reps, "median_return": per_type_medians(returns),
           "mean_return_per_cell": returns.mean(axis=1).tolist()}
    if "tg_only" in arrays:
        out["median_return_tg_only"] = per_type_medians(arrays["tg_only"])
    (run_path / f"evaluation{tag}.json").write_text(json.dumps(out, indent=2))
    return {k: out[k] for k in ("replications", "median_return", "median_return_tg_only") if k in out}


# ------------------------------------------------------------------ CLI
def baselines_main(argv):
    p = argparse.ArgumentParser(prog="eetg_jax baselines", description=(
        "Train the algorithms of Table I (each into <runs-root>/<algo>-<config>-s<seed>/), resumable. "
        f"Small default: --budget-scale {SMALL_BUDGET_SCALE} (2 s episodes; PMTG/CMAES-PMTG Ind. use "
        "per-cell ARS with N=2, b=1 and CMA-ES (Ind.) 3 candidates per cell)."))
    p.add_argument("--algos", default=",".join(ALGORITHMS), help=f"comma list of {', '.join(ALGORITHMS)}")
    p.add_argument("--config", default="small", help="preset: small (CPU) or paper (Table I budgets)")
    p.add_argument("--budget-scale", type=float, default=None,
                   help=f"Table I budgets x this factor (default {SMALL_BUDGET_SCALE} for small, 1 for paper)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--runs-root", default="runs")
    p.add_argument("--resume", action="store_true", help="continue killed runs; finished runs are skipped anyway")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="dotted config override")
    p.add_argument("--no-evaluate", action="store_true", help="skip the final evaluation (table does it later)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="stop each run cleanly at the last chunk boundary before this many minutes; continue with --resume")
    args = p.parse_args(argv)
    names = [n.strip() for n in args.algos.split(",") if n.strip()]
    bad = [n for n in names if n not in ALGORITHMS]
    if bad:
        p.error(f"unknown algorithm(s) {', '.join(bad)}; allowed: {', '.join(ALGORITHMS)}")
    scale = args.budget_scale if args.budget_scale is not None else (SMALL_BUDGET_SCALE if args.config == "small" else None)
    for name in names:
        cfg = resolve_config(name, args.config, args.seed, scale, tuple(args.set))
        run_dir = Path(args.runs_root) / f"{name}-{args.config}-s{args.seed}"
        if (run_dir / "summary.json").exists():
            print(f"{name}: finished run in {run_dir}, skipped")
            continue
        resume = args.resume and (run_dir / "checkpoints").exists()
        print(f"{name} ({args.config}, TG {cfg.tg_episodes} + policy {cfg.policy_episodes} episodes) -> {run_dir}")
        s = run_algorithm(name, cfg, str(run_dir), resume=resume, progress=not args.no_progress,
                          evaluate=not args.no_evaluate, max_minutes=args.max_minutes)
        if "stopped_after" in s:
            print(f"{name}: stopped after {s['stopped_after']} chunks (--max-minutes); continue with --resume")
            continue
        print(json.dumps({"algorithm": name, "wall_seconds": s["wall_seconds"], "episodes": s["episodes"],
                          **s.get("evaluation", {})}, indent=2))


def evaluate_main(argv):
    p = argparse.ArgumentParser(prog="eetg_jax evaluate", description="Evaluate a finished run (paper protocol).")
    p.add_argument("run_dir")
    p.add_argument("--replications", type=int, default=None, help="default: the run's config (small 2, paper 20)")
    p.add_argument("--num-devices", type=int, default=None, help="local devices to spread it over (default: the run's config)")
    _add_sim_to_sim_args(p)
    args = p.parse_args(argv)
    if args.backend or args.set:
        print(json.dumps(sim_to_sim.reevaluate(args.run_dir, args.backend, args.set, args.replications), indent=2))
        return
    print(json.dumps(evaluate_run(args.run_dir, args.replications, num_devices=args.num_devices), indent=2))


def _add_sim_to_sim_args(p):
    p.add_argument("--backend", choices=("mjx", "c"), default=None,
                   help="re-score under this physics backend (sim-to-sim; with --set, e.g. "
                   "--backend c --set env.solver_iterations=50), beside the run's own evaluation")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="run-config override for the re-scoring, e.g. env.solver_iterations=50 (repeatable)")


def collect(runs_root: Path, replications: int | None = None, num_devices: int | None = None) -> dict[str, dict]:
    """Per algorithm: returns [80, R x seeds] and the episodes of its (first) run;
    finished runs without an evaluation are evaluated first."""
    out: dict[str, dict] = {}
    for run in sorted(p for p in Path(runs_root).glob("*") if (p / "summary.json").exists()):
        summary = json.loads((run / "summary.json").read_text())
        name = summary.get("algorithm")
        if name not in ALGORITHMS:
            continue
        if not (run / "evaluation.npz").exists():
            print(f"evaluating {run}")
            evaluate_run(run, replications, num_devices=num_devices)
        data = np.load(run / "evaluation.npz")
        returns = data["returns"] if "returns" in data else data["policy"]
        entry = out.setdefault(name, {"returns": [], "episodes": summary["episodes"]})
        entry["returns"].append(returns)
    return {k: {**v, "returns": np.concatenate(v["returns"], axis=1)} for k, v in out.items()}


def write_table(results: dict[str, dict], out_dir: Path, reeval: dict[str, dict] | None = None) -> None:
    """results/table1.md and table1.csv; with ``reeval`` (name -> sim_to_sim.reevaluate
    output) also each type's re-scored median and its gap, side by side."""
    types = list(terrain.ENV_TYPES)
    header = ["algorithm", "tg_opt_episodes", "policy_opt_episodes", "total_episodes"] + [f"median_{t}" for t in types]
    extra = [f"{k}_{t}" for k in ("reevaluated", "gap") for t in types] if reeval else []
    lines = [",".join(header + extra)]
    md = ["| Algorithm | TG Opt. | Policy Opt. | Total | " + " | ".join(types + extra) + " |",
          "|" + "---|" * (4 + len(types) + len(extra))]
    for name, algo in ALGORITHMS.items():
        if name not in results:
            continue
        ep = results[name]["episodes"]
        med = per_type_medians(results[name]["returns"])
        vals = [ep["tg_optimisation"], ep["policy_optimisation"], ep["total"]]
        cols = [med[t] for t in types]
        if reeval:
            r = reeval.get(name, {})
            cols += [r.get("median_return_reevaluated", {}).get(t, np.nan) for t in types]
            cols += [r.get("gap", {}).get(t, np.nan) for t in types]
        lines.append(",".join([algo.label] + [str(v) for v in vals] + [f"{c:.2f}" for c in cols]))
        md.append(f"| {algo.label} | " + " | ".join(f"{v:,}" for v in vals) + " | "
                  + " | ".join(f"{c:.2f}" for c in cols) + " |")
    (out_dir / "table1.csv").write_text("\n".join(lines) + "\n")
    (out_dir / "table1.md").write_text("\n".join(md) + "\n")


def box_plot(results: dict[str, dict], names: list[str], path: Path, title: str) -> None:
    """Box plots of the returns per env type, one box per algorithm (Fig. 3 / Fig. 4)."""
    # plots selects the Agg backend, so it comes before pyplot
    # isort: off
    from eetg_jax import plots  # noqa: F401
    import matplotlib.pyplot as plt
    # isort: on

    names = [n for n in names if n in results]
    fig, axes = plt.subplots(1, terrain.NUM_TYPES, figsize=(3.2 * terrain.NUM_TYPES, 3.6), sharey=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for t, ax in enumerate(axes):
        data = [results[n]["returns"][t * terrain.NUM_VARIANTS:(t + 1) * terrain.NUM_VARIANTS].ravel() for n in names]
        if data:
            box = ax.boxplot(data, patch_artist=True, showfliers=False)
            for patch, c in zip(box["boxes"], colors):
                patch.set_facecolor(c)
        ax.set_title(terrain.ENV_TYPES[t])
        ax.set_xticks(range(1, len(names) + 1), [ALGORITHMS[n].label for n in names], rotation=60, fontsize=7)
    axes[0].set_ylabel("total reward")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def table_main(argv):
    p = argparse.ArgumentParser(prog="eetg_jax table", description=(
        "Evaluate every finished run under --runs-root lacking an evaluation, then write "
        "results/table1.{md,csv}, results/fig3.png and results/fig4.png."))
    p.add_argument("--runs-root", default="runs")
    p.add_argument("--results", default="results")
    p.add_argument("--replications", type=int, default=None, help="default: each run's config (small 2, paper 20)")
    p.add_argument("--num-devices", type=int, default=None, help="local devices for those evaluations (default: each run's config)")
    _add_sim_to_sim_args(p)
    args = p.parse_args(argv)
    results = collect(Path(args.runs_root), args.replications, args.num_devices)
    if not results:
        raise SystemExit(f"no finished runs (summary.json) under {args.runs_root}")
    out = Path(args.results)
    out.mkdir(parents=True, exist_ok=True)
    reeval = None
    if args.backend or args.set:  # the first finished run of each algorithm, re-scored
        reeval = {}
        for run in sorted(p for p in Path(args.runs_root).glob("*") if (p / "summary.json").exists()):
            name = json.loads((run / "summary.json").read_text()).get("algorithm")
            if name in ALGORITHMS and name not in reeval:
                reeval[name] = sim_to_sim.reevaluate(run, args.backend, args.set, args.replications)
    write_table(results, out, reeval)
    box_plot(results, MAIN, out / "fig3.png", "EETG and baselines (Fig. 3)")
    box_plot(results, ABLATION, out / "fig4.png", "EETG ablations (Fig. 4)")
    print((out / "table1.md").read_text())
