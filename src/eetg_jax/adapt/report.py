"""adaptation.{md,csv,png} and transfer.png (driver side: all file output of adapt/)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from eetg_jax.adapt.compare import GOAL_PCT, GOAL_TRIALS, METHODS, goal
from eetg_jax.envs.a1 import terrain

LABELS = {
    "ite": "ITE (GP-UCB)",
    "random": "random elite",
    "cell_elite": "cell's own elite",
    "type_oracle": "type oracle",
    "best_average": "best on average",
}
KS = (1, 2, 3, 5, 10)


def _fmt(x) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.0f}"


def _cell(band, k) -> str:
    point, lo, hi = band  # per k: the point estimate and its interval
    return f"{_fmt(point[k - 1])} [{_fmt(lo[k - 1])}, {_fmt(hi[k - 1])}]"


def write_csv(pct: dict, path: Path) -> None:
    """One row per type, method and k: % of the hindsight oracle with its interval."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            ["type", "method", "trials", "pct_of_hindsight", "lower", "upper", "hindsight_median"]
        )
        for name, row in pct.items():
            for method in METHODS:
                point, lo, hi = row[method]
                for k in range(1, len(point) + 1):
                    w.writerow(
                        [name, method, k]
                        + [f"{v[k - 1]:.2f}" for v in (point, lo, hi)]
                        + [f"{row['hindsight_median']:.4f}"]
                    )


def _worlds(info: dict) -> str:
    if info.get("map_cells", terrain.NUM_CELLS) == terrain.NUM_CELLS:
        return f"{info['envs'] // terrain.NUM_CELLS} per cell"
    return f"in {info['env_cells']} random cells, {info['env_cells'] // terrain.NUM_TYPES} per type"


def _stop_lines(stops: dict, errors: dict | None) -> list[str]:
    """ITE's stop rule per type (compare.stop_rule), and the prior's prediction error."""
    lines = [
        "",
        "ITE's stop rule, per type (95 % bootstrap intervals over the type's worlds)"
        + (", and how well the transfer map's prior predicts the worlds' returns" if errors else "")
        + ":",
        "",
        "| type | trials to stop | % of oracle at stop |"
        + (" prior RMSE | prior rank correlation |" if errors else ""),
        "|---|---|---|" + ("---|---|" if errors else ""),
    ]
    for name, r in stops.items():
        t, q = r["trials"], r["pct"]
        pct = f"{_fmt(q[0])} [{_fmt(q[1])}, {_fmt(q[2])}]"
        row = f"| {name} | {t[0]:.1f} [{t[1]:.1f}, {t[2]:.1f}] | {pct} |"
        if errors:
            row += f" {errors[name]['rmse']:.2f} | {errors[name]['rank_corr']:+.2f} |"
        lines.append(row)
    return lines


def markdown(pct: dict, info: dict, ks=KS, stops=None, errors=None) -> str:
    """Per type, every method at the same k: % of the hindsight oracle's median return
    with its 95 % interval over worlds; ITE's stop rule and the prior's error (``stops``,
    ``errors``: compare.stop_rule / prior_error); then the goal, decided against that
    oracle."""
    n = len(next(iter(pct.values()))["ite"][0])
    ks = [k for k in ks if k <= n]
    lines = [
        f"# Trial and error on unseen environments ({info['run']})",
        "",
        f"{info['envs']} unseen worlds ({_worlds(info)}, noisy parameter, fresh "
        f"terrain), up to {n} trials (one episode each, never the same elite twice); "
        f"prior `{info['prior']}`, transfer map over "
        f"{info.get('map_cells', terrain.NUM_CELLS)} cells with {info['replications']} "
        f"replications (GP noise {info['noise']:.3g} measured from them); {info['device']}.",
        "",
        "% of the hindsight oracle's median return (the best elite of the map on each world, "
        "the same episode), per type, with 95 % bootstrap intervals over the type's worlds. "
        "ITE and random: the best within k trials, each having run k episodes (ITE without "
        "its stop rule: equal effort); the fixed choices are the same at every k.",
    ]
    for name, row in pct.items():
        lines += [
            "",
            f"**{name}** (hindsight oracle median {row['hindsight_median']:.3f})",
            "",
            "| method | " + " | ".join(f"k={k}" for k in ks) + " |",
            "|---|" + "---|" * len(ks),
        ]
        for method in METHODS:
            lines.append(
                f"| {LABELS[method]} | " + " | ".join(_cell(row[method], k) for k in ks) + " |"
            )
    if stops:
        lines += _stop_lines(stops, errors)
    g = goal(pct)
    verdict = {True: "met", False: "not met", None: "not measured"}[g["met"]]
    lines += [
        "",
        f"Goal (against the hindsight oracle: ITE >= {GOAL_PCT:.0f} % within {GOAL_TRIALS} "
        "trials on every type, and above best-on-average and random at every k <= "
        f"{GOAL_TRIALS} with intervals that say so): **{verdict}**"
        + (": " + "; ".join(g["reasons"]) if g["reasons"] else "")
        + ".",
        f"With its stop rule ITE ran {info['mean_trials']:.1f} distinct episodes per world on "
        f"average before it stopped (alpha {info['alpha']:g}; at most {n}).",
    ]
    return "\n".join(lines) + "\n"


def plot_adaptation(pct: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(pct), figsize=(4 * len(pct), 3.2), sharey=True)
    for ax, (name, row) in zip(axes, pct.items(), strict=True):
        k = np.arange(1, len(row["ite"][0]) + 1)
        for method, style in zip(METHODS, ("o-", "s--", "^:", "v:", "-."), strict=True):
            point, lo, hi = row[method]
            (line,) = ax.plot(k, point, style, label=LABELS[method])
            ax.fill_between(k, lo, hi, color=line.get_color(), alpha=0.15, lw=0)
        ax.axhline(GOAL_PCT, color="r", lw=0.8, label=f"{GOAL_PCT:.0f} % of hindsight")
        ax.set(title=name, xlabel="trials k", xticks=k)
    axes[0].set_ylabel("% of hindsight oracle median")
    axes[-1].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_transfer(maps: dict[str, np.ndarray], path: Path) -> None:
    """Heatmaps of the mean return of elite i (rows) in cell c (columns)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from eetg_jax.adapt.transfer import mean_map

    fig, axes = plt.subplots(1, len(maps), figsize=(6 * len(maps), 5.2), squeeze=False)
    ticks = [terrain.NUM_VARIANTS * (k + 0.5) for k in range(terrain.NUM_TYPES)]
    for ax, (title, t) in zip(axes[0], maps.items(), strict=True):
        im = ax.imshow(mean_map(t), cmap="viridis", aspect="equal")
        for b in range(1, terrain.NUM_TYPES):
            ax.axhline(b * terrain.NUM_VARIANTS - 0.5, color="w", lw=0.6)
            ax.axvline(b * terrain.NUM_VARIANTS - 0.5, color="w", lw=0.6)
        ax.set_xticks(ticks, terrain.ENV_TYPES)
        ax.set_yticks(ticks, terrain.ENV_TYPES)
        ax.set(xlabel="cell deployed in", ylabel="elite of cell", title=title)
        fig.colorbar(im, ax=ax, shrink=0.8, label="mean return")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
