"""adaptation.{md,csv,png} and transfer.png (driver side: all file output of adapt/)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from eetg_jax.adapt.compare import FIXED, SEARCHES, trials_to
from eetg_jax.envs.a1 import terrain

LABELS = {
    "ite": "ITE (GP-UCB)",
    "random": "random elite",
    "oracle": "cell oracle",
    "type_oracle": "type oracle",
    "best_average": "best on average",
}


def _fmt(x) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.0f}"


def write_csv(pct: dict, path: Path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["type", "method", "trials", "pct_of_oracle", "oracle_median"])
        for name, row in pct.items():
            for method in SEARCHES:
                for k, v in enumerate(row[method], 1):
                    w.writerow([name, method, k, f"{v:.2f}", f"{row['oracle_median']:.4f}"])
            for method in FIXED:
                w.writerow(
                    [name, method, 1, f"{float(row[method]):.2f}", f"{row['oracle_median']:.4f}"]
                )


def _worlds(info: dict) -> str:
    if info.get("map_cells", terrain.NUM_CELLS) == terrain.NUM_CELLS:
        return f"{info['envs'] // terrain.NUM_CELLS} per cell"
    return f"in {info['env_cells']} random cells, {info['env_cells'] // terrain.NUM_TYPES} per type"


def markdown(pct: dict, info: dict, ks=(1, 2, 3, 5, 10)) -> str:
    """The summary table: % of the oracle's median return per type, and trials to 90 %."""
    n = len(next(iter(pct.values()))["ite"])
    ks = [k for k in ks if k <= n]
    lines = [
        f"# Trial and error on unseen environments ({info['run']})",
        "",
        f"{info['envs']} unseen worlds ({_worlds(info)}, noisy parameter, fresh "
        f"terrain), up to {n} trials (one episode each); prior `{info['prior']}`, "
        f"transfer map over {info.get('map_cells', terrain.NUM_CELLS)} cells "
        f"with {info['replications']} replication(s); "
        f"{info['device']}.",
        "",
        "% of the cell oracle's median return, per type (ITE and random: best after k trials).",
        "",
        "| type | oracle median | "
        + " | ".join(f"ITE k={k}" for k in ks)
        + " | ITE trials to 90 % | "
        + " | ".join(f"random k={k}" for k in (1, 5) if k <= n)
        + " | type oracle | best on average |",
        "|" + "---|" * (4 + len(ks) + len([k for k in (1, 5) if k <= n]) + 1),
    ]
    for name, row in pct.items():
        t90 = trials_to(row["ite"])
        lines.append(
            f"| {name} | {row['oracle_median']:.3f} | "
            + " | ".join(_fmt(row["ite"][k - 1]) for k in ks)
            + f" | {t90 if t90 else f'> {n}'} | "
            + " | ".join(_fmt(row["random"][k - 1]) for k in (1, 5) if k <= n)
            + f" | {_fmt(float(row['type_oracle']))} | {_fmt(float(row['best_average']))} |"
        )
    if n >= 5:
        goal = (
            "met"
            if all(np.isfinite(r["ite"][4]) and r["ite"][4] >= 90 for r in pct.values())
            else "not met"
        )
    else:
        goal = f"not measured (needs --trials >= 5, ran {n})"
    lines += [
        "",
        f"Goal (>= 90 % of the oracle's median within 5 trials on every type): {goal}. "
        f"Mean trials run by ITE before it stopped: {info['mean_trials']:.1f}.",
    ]
    return "\n".join(lines) + "\n"


def plot_adaptation(pct: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(pct), figsize=(4 * len(pct), 3.2), sharey=True)
    for ax, (name, row) in zip(axes, pct.items(), strict=True):
        k = np.arange(1, len(row["ite"]) + 1)
        for method, style in (("ite", "o-"), ("random", "s--")):
            ax.plot(k, row[method], style, label=LABELS[method])
        for method, style in (("type_oracle", ":"), ("best_average", "-.")):
            ax.axhline(
                float(row[method]),
                ls=style,
                color="gray" if method == "type_oracle" else "k",
                label=LABELS[method],
            )
        ax.axhline(90, color="r", lw=0.8, label="90 % of oracle")
        ax.set(title=name, xlabel="trials k", xticks=k)
    axes[0].set_ylabel("% of oracle median return")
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
