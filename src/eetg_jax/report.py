"""Tables and figures of runs (driver side): a run's own plots, Table I, Fig. 3 / 4."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from eetg_jax import plots
from eetg_jax.algorithms import fixed_eval
from eetg_jax.algorithms.base import GridPolicyState
from eetg_jax.algorithms.registry import ALGORITHMS
from eetg_jax.envs.a1 import terrain
from eetg_jax.evaluation import per_type_medians, scored_returns, type_floor
from eetg_jax.run_io import POLICY_OPTIMISATION


def write_run_plots(path: Path, rows: list[dict], state: Any, phases) -> None:
    """grid.png (elite fitness) for grid algorithms; QD score, coverage, and the return
    curves (ars_return.png; tg_return.png for a TG phase) against episodes from the
    history rows: the controller on the fixed set as the main line, the chunks'
    population statistics beside it (report._learning_plot)."""
    path = Path(path)
    if isinstance(state, GridPolicyState):
        plots.plot_grid(np.asarray(state.me.repertoire.fitnesses), str(path / "grid.png"))
    me = [r for r in rows if r.get("qd/qd_score", "") != ""]
    if me:
        ev = [r["evaluations"] for r in me]
        plots.plot_curves(
            ev,
            {"QD score": [r["qd/qd_score"] for r in me]},
            "episodes",
            "QD score",
            str(path / "qd_score.png"),
        )
        plots.plot_curves(
            ev,
            {"coverage": [r["qd/coverage"] for r in me]},
            "episodes",
            "coverage",
            str(path / "coverage.png"),
        )
    policy_phases = {p.name for p in phases if p.kind == POLICY_OPTIMISATION}
    pol = [r for r in rows if r["phase"] in policy_phases and r.get("ars/mean_return", "") != ""]
    if pol:
        _learning_plot(rows, pol, "ARS return", path / "ars_return.png")
    ppo = [r for r in rows if r["phase"] in policy_phases and r.get(PPO_RETURN, "") != ""]
    if ppo:  # PPO-PMTG (algorithms/ppo_pmtg.py)
        _learning_plot(rows, ppo, "PPO return", path / "ppo_return.png")
    tgs = [r for r in rows if r["phase"] not in policy_phases]
    tgs = [r for r in tgs if np.isfinite(_value(r, fixed_eval.MEAN))]
    if tgs:
        _learning_plot(rows, tgs, "TG return", path / "tg_return.png")


# (column, label) of the population statistics a chunk logs, drawn beside the fixed set
POPULATION = (
    ("ars/mean_return", "population mean, this chunk's cells"),
    ("ars/max_return", "population max, this chunk's cells"),
    ("cma/mean_return", "CMA-ES population mean, this chunk's cells"),
    ("qd/mean_fitness", "elites' mean fitness, as inserted (nominal cells)"),
    ("ppo/mean_episode_return", "PPO's episodes that ended this chunk, mean"),
)
PPO_RETURN = "ppo/mean_episode_return"


def _value(row: dict, key: str) -> float:
    v = row.get(key, "")
    return np.nan if v in ("", None) else float(v)


def _learning_plot(rows: list[dict], sel: list[dict], ylabel: str, path: Path) -> None:
    """The fixed-set curve of rows ``sel`` (the controller on the fixed set; in policy
    phases the TGs alone dotted beside it) and the population statistics they log;
    runs written before the fixed set draw the population statistics alone."""
    label = fixed_eval.fixed_label(rows)
    policy = any(np.isfinite(_value(r, fixed_eval.TG_MEAN)) for r in sel)
    main = f"{fixed_eval.controller_label(str(sel[0]['phase']), policy)}, {label}"
    fixed = {main: [_value(r, fixed_eval.MEAN) for r in sel]} if label else {}
    baseline = {f"TGs alone, {label}": [_value(r, fixed_eval.TG_MEAN) for r in sel]}
    beside = {
        name: [_value(r, k) for r in sel]
        for k, name in POPULATION
        if any(np.isfinite(_value(r, k)) for r in sel)
    }
    note = fixed_eval.cost_note(fixed_eval.cost(rows)) or (
        "Population statistics only: this run was written before the fixed evaluation set."
    )
    plots.plot_learning_curve(
        [r["evaluations"] for r in sel],
        fixed,
        beside,
        "training episodes",
        ylabel,
        str(path),
        baseline=baseline if policy and label else None,
        note=note,
    )


def write_table(
    results: dict[str, dict], out_dir: Path, reeval: dict[str, dict] | None = None
) -> None:
    """results/table1.md and table1.csv; with ``reeval`` (name -> sim_to_sim.reevaluate
    output) also each type's re-scored median and its gap, side by side."""
    types = list(terrain.ENV_TYPES)
    header = ["algorithm", "tg_opt_episodes", "policy_opt_episodes", "total_episodes"] + [
        f"median_{t}" for t in types
    ]
    extra = [f"{k}_{t}" for k in ("reevaluated", "gap") for t in types] if reeval else []
    lines = [",".join(header + extra)]
    md = [
        "| Algorithm | TG Opt. | Policy Opt. | Total | " + " | ".join(types + extra) + " |",
        "|" + "---|" * (4 + len(types) + len(extra)),
    ]
    floor = _table_floor(results)
    for name, algo in ALGORITHMS.items():
        if name not in results:
            continue
        ep = results[name]["episodes"]
        med = per_type_medians(results[name]["returns"], floor)
        vals = [ep["tg_optimisation"], ep["policy_optimisation"], ep["total"]]
        cols = [med[t] for t in types]
        if reeval:
            r = reeval.get(name, {})
            cols += [r.get("median_return_reevaluated", {}).get(t, np.nan) for t in types]
            cols += [r.get("gap", {}).get(t, np.nan) for t in types]
        lines.append(",".join([algo.label] + [str(v) for v in vals] + [f"{c:.2f}" for c in cols]))
        md.append(
            f"| {algo.label} | "
            + " | ".join(f"{v:,}" for v in vals)
            + " | "
            + " | ".join(f"{c:.2f}" for c in cols)
            + " |"
        )
    nan = {n: int(np.isnan(r["returns"]).sum()) for n, r in results.items() if n in ALGORITHMS}
    if any(nan.values()):  # failures, scored in the medians above: said, not hidden
        md.append(
            "\nNaN episodes (the simulation diverged; each counted as a failure with the "
            "lowest return of its type in this table, "
            + ", ".join(f"{t} {f:.2f}" for t, f in zip(types, floor, strict=True))
            + "): "
            + ", ".join(f"{ALGORITHMS[n].label} {k}" for n, k in nan.items() if k)
        )
    (out_dir / "table1.csv").write_text("\n".join(lines) + "\n")
    (out_dir / "table1.md").write_text("\n".join(md) + "\n")


def _table_floor(results: dict[str, dict]) -> np.ndarray:
    """What a NaN episode scores per type: the lowest return of the type over every
    algorithm of the table (evaluation.type_floor)."""
    return type_floor(*(r["returns"] for n, r in results.items() if n in ALGORITHMS))


def box_plot(results: dict[str, dict], names: list[str], path: Path, title: str) -> None:
    """Box plots of the returns per env type, one box per algorithm (Fig. 3 / Fig. 4)."""
    import matplotlib.pyplot as plt  # plots (imported above) selected the Agg backend

    names = [n for n in names if n in results]
    fig, axes = plt.subplots(
        1, terrain.NUM_TYPES, figsize=(3.2 * terrain.NUM_TYPES, 3.6), sharey=True
    )
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    floor = _table_floor(results)
    for t, ax in enumerate(axes):
        rows = slice(t * terrain.NUM_VARIANTS, (t + 1) * terrain.NUM_VARIANTS)
        data = [scored_returns(results[n]["returns"], floor)[rows].ravel() for n in names]
        if data:
            box = ax.boxplot(data, patch_artist=True, showfliers=False)
            # colors is the whole colour cycle (10 by default), longer than the boxes.
            for patch, c in zip(box["boxes"], colors, strict=False):
                patch.set_facecolor(c)
        ax.set_title(terrain.ENV_TYPES[t])
        ax.set_xticks(
            range(1, len(names) + 1), [ALGORITHMS[n].label for n in names], rotation=60, fontsize=7
        )
    axes[0].set_ylabel("total reward")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _seed_returns(results: dict[str, dict]) -> dict[str, np.ndarray]:
    """Per algorithm returns [seeds, 80, R] (driver.collect's ``seed_returns``; a result
    without it is one seed)."""
    return {
        n: np.asarray(r["seed_returns"] if "seed_returns" in r else np.asarray(r["returns"])[None])
        for n, r in results.items()
        if n in ALGORITHMS
    }


def write_claims(results: dict[str, dict], out_dir: Path) -> str:
    """results/claims.{md,json}: the paper's four Table I claims decided over seeds
    (claims.py), the IQM per type with its interval, the seeds each comparison's observed
    difference would need to be decided, the budget scale and the card. Returns the
    markdown."""
    import json

    from eetg_jax import claims

    returns = _seed_returns(results)
    episodes = {n: int(r["episodes"]["total"]) for n, r in results.items() if n in ALGORITHMS}
    seeds = {n: int(r.shape[0]) for n, r in returns.items()}
    devices = sorted({d for r in results.values() for d in r.get("devices", [])})
    max_return = {
        float(r["max_episode_return"]) for r in results.values() if "max_episode_return" in r
    }
    if len(max_return) > 1:
        raise ValueError(f"runs differ in their maximum episode return: {sorted(max_return)}")
    if not max_return:
        raise ValueError("results carry no max_episode_return (driver.collect sets it)")
    max_return = max_return.pop()
    decided = claims.decide(returns, episodes, max_return)
    iqms = claims.iqm_table(returns)
    needed = claims.seeds_table(returns, claims.NON_INFERIORITY_FRACTION * max_return)
    md = claims.to_markdown(decided, episodes, seeds, ", ".join(devices) or None, iqms, needed)
    (out_dir / "claims.md").write_text(md)
    (out_dir / "claims.json").write_text(
        json.dumps(
            {
                "budget_scale": claims.budget_scale(episodes),
                "devices": devices,
                "seeds": seeds,
                "episodes": episodes,
                "min_seeds": claims.MIN_SEEDS,
                "claims": [dataclasses.asdict(c) for c in decided],
                "iqm": {  # one seed: no interval (null bounds)
                    n: {t: [None if np.isnan(x) else x for x in v] for t, v in row.items()}
                    for n, row in iqms.items()
                },
                "seeds_needed": [
                    {
                        "claim": k,
                        "comparison": name,
                        "types": list(terrain.ENV_TYPES[: len(cells)]),
                        "difference": [d for d, _ in cells],
                        "seeds": [n for _, n in cells],
                    }
                    for k, name, cells in needed
                ],
            },
            indent=2,
        )
    )
    return md


def profile_figure(results: dict[str, dict], path: Path, num_taus: int = 60) -> None:
    """results/fig_profiles.png: per type, the fraction of episodes with a return above
    tau for each algorithm (rliable's performance profile), with 95 % t-interval bands over
    seeds (none with one seed)."""
    import matplotlib.pyplot as plt

    from eetg_jax import claims

    returns = _seed_returns(results)
    floor = claims.type_floor(returns)
    fig, axes = plt.subplots(1, terrain.NUM_TYPES, figsize=(3.6 * terrain.NUM_TYPES, 3.4))
    for t, ax in enumerate(axes):
        vals = {n: claims.type_values(r, t, floor[t]) for n, r in returns.items()}
        every = np.concatenate([v.ravel() for v in vals.values()])
        taus = np.linspace(every.min(), every.max(), num_taus)
        for n, v in vals.items():
            point, lo, hi = claims.performance_profile(v, taus)
            (line,) = ax.plot(taus, point, label=ALGORITHMS[n].label)
            ax.fill_between(taus, lo, hi, color=line.get_color(), alpha=0.2, lw=0)
        ax.set(title=terrain.ENV_TYPES[t], xlabel="return threshold tau", ylim=(0, 1.02))
    axes[0].set_ylabel("fraction of episodes > tau")
    axes[-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def walk_figure(results: dict[str, dict], path: Path) -> None:
    """results/fig_walk.png: per algorithm, the 4 x 20 grid of the median distance walked
    (m along +x, over replications and seeds) and of the fall rate under evaluation."""
    import matplotlib.pyplot as plt

    names = [n for n in ALGORITHMS if n in results]
    fig, axes = plt.subplots(len(names), 2, figsize=(11, 1.5 * len(names) + 0.6), squeeze=False)
    for row, name in zip(axes, names, strict=True):
        dist = np.median(results[name]["distance_x"], axis=1).reshape(
            terrain.NUM_TYPES, terrain.NUM_VARIANTS
        )
        fall = np.mean(results[name]["fell"], axis=1).reshape(
            terrain.NUM_TYPES, terrain.NUM_VARIANTS
        )
        for ax, data, cmap, vmin, vmax, label in (
            (row[0], dist, "viridis", 0.0, 1.5, "distance (m)"),
            (row[1], fall, "Reds", 0.0, 1.0, "fall rate"),
        ):
            im = ax.imshow(data, cmap=cmap, vmin=vmin, vmax=vmax, aspect="auto")
            ax.set_yticks(range(terrain.NUM_TYPES), terrain.ENV_TYPES, fontsize=7)
            ax.set_xticks([0, 9, 19], ["0", "9", "19"], fontsize=7)
            ax.set_title(f"{ALGORITHMS[name].label}: {label}", fontsize=8)
            fig.colorbar(im, ax=ax, fraction=0.03)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
