"""``table``: evaluate every finished run, then write Table I and Figs. 3 and 4."""

from __future__ import annotations

from pathlib import Path

from eetg_jax.cli.common import Parser, add_evaluation_args


def main(argv):
    p = Parser(
        prog="eetg_jax table",
        description=(
            "Evaluate every finished run under --runs-root lacking an evaluation, then write "
            "results/table1.{md,csv}, results/claims.{md,json} "
            "(the paper's four claims decided over seeds, each agrees, contradicts, undecided "
            "or untestable: a comparison needs >= 3 seeds a side; interquartile means with "
            "intervals; the seeds at which each comparison's observed difference would be "
            "decided), "
            "results/fig3.png, results/fig4.png, results/fig_profiles.png (fraction of "
            "episodes above a return, per algorithm and type, with bands over seeds) and "
            "results/fig_walk.png (distance walked and fall rate per cell under evaluation, "
            "per algorithm). Runs of different episode length or reward, and "
            "two runs of one algorithm and seed, are refused; of runs at several budget "
            "scales, the scale of the most algorithms makes the table (the others are named)."
        ),
    )
    p.add_argument("--runs-root", default="runs")
    p.add_argument("--results", default="results")
    add_evaluation_args(p, "each run's")
    args = p.parse_args(argv)
    if not Path(args.runs_root).is_dir():
        p.error(f"--runs-root {args.runs_root!r} is not a directory")
    if Path(args.results).exists() and not Path(args.results).is_dir():
        p.error(f"--results {args.results!r} is a file, not a directory")
    if args.set:
        from eetg_jax.algorithms.eetg import EETGConfig
        from eetg_jax.config import apply_overrides

        apply_overrides(EETGConfig(), args.set)  # a bad key or value fails before any evaluation
    from eetg_jax import driver, report
    from eetg_jax.algorithms.registry import ABLATION, MAIN
    from eetg_jax.utils import Stages

    runs, note = driver.select_runs(Path(args.runs_root))  # every check before any evaluation
    if note:
        print(note)
    with Stages("table") as stages:
        results = driver.collect(
            Path(args.runs_root),
            args.replications,
            args.num_devices,
            status=stages.stage,
            runs=runs,
        )
    if not results:
        raise ValueError(f"no finished runs (summary.json) under {args.runs_root}")
    out = Path(args.results)
    out.mkdir(parents=True, exist_ok=True)
    reeval = None
    if args.backend or args.set:  # the first finished run of each algorithm, re-scored
        import json

        from eetg_jax import sim_to_sim
        from eetg_jax.algorithms.registry import ALGORITHMS

        reeval = {}
        for run in runs:
            name = json.loads((run / "summary.json").read_text()).get("algorithm")
            if name in ALGORITHMS and name not in reeval:
                reeval[name] = sim_to_sim.reevaluate(run, args.backend, args.set, args.replications)
    report.write_table(results, out, reeval)
    report.box_plot(results, MAIN, out / "fig3.png", "EETG and baselines (Fig. 3)")
    report.box_plot(results, ABLATION, out / "fig4.png", "EETG ablations (Fig. 4)")
    report.profile_figure(results, out / "fig_profiles.png")
    report.walk_figure(results, out / "fig_walk.png")
    print((out / "table1.md").read_text())
    print(report.write_claims(results, out))
