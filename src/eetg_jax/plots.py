"""Matplotlib figures (Agg backend; drivers call these, the library never plots)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from eetg_jax.envs.a1 import terrain


def plot_heightfield(h: np.ndarray, title: str, path: str) -> None:
    """Top view of heights (NX, NY) plus a side profile along y = 0."""
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(8, 6), gridspec_kw={"height_ratios": [2, 1]})
    ext = (terrain.X_MIN, terrain.X_MAX, terrain.Y_MIN, terrain.Y_MAX)
    im = ax0.imshow(h.T, origin="lower", extent=ext, cmap="terrain", aspect="equal")
    ax0.plot(*terrain.START, "r*", ms=12, label="start")
    ax0.set(xlabel="x (m)", ylabel="y (m)", title=title)
    ax0.legend(loc="upper right")
    fig.colorbar(im, ax=ax0, label="height (m)")
    ax1.plot(terrain.XS, h[:, terrain.NY // 2], "k-")
    ax1.set(xlabel="x (m)", ylabel="z at y=0 (m)")
    ax1.set_aspect("equal", adjustable="datalim")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_grid(fitness: np.ndarray, path: str, title: str = "Elite fitness per cell") -> None:
    """The 4 x 20 grid heatmap (rows = environment types); empty cells blank."""
    grid = np.asarray(fitness, dtype=float).reshape(terrain.NUM_TYPES, terrain.NUM_VARIANTS)
    grid = np.where(np.isfinite(grid), grid, np.nan)
    fig, ax = plt.subplots(figsize=(10, 3))
    im = ax.imshow(grid, cmap="viridis", aspect="auto")
    ax.set_yticks(range(terrain.NUM_TYPES), terrain.ENV_TYPES)
    lo, hi = terrain.PARAM_LOW, terrain.PARAM_HIGH
    ax.set_xticks([0, 19], ["low", "high"])
    ax.set_xlabel(
        f"variant (slope {lo[0]:g}..{hi[0]:g} deg, stairs/uneven {lo[1]:g}..{hi[1]:g} m, "
        f"beam {lo[3]:g}..{hi[3]:g} m)"
    )
    ax.set_title(title)
    fig.colorbar(im, ax=ax, label="return")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_curves(xs, ys: dict, xlabel: str, ylabel: str, path: str, title: str = "") -> None:
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, y in ys.items():
        ax.plot(xs, y, label=name)
    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    if len(ys) > 1:
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def finite_points(xs, ys) -> tuple[np.ndarray, np.ndarray]:
    """The (x, y) pairs with a number for y: a line through the chunks that logged it
    (the fixed set after every n-th chunk), not dots broken apart by the others."""
    x, y = np.asarray(xs, float), np.asarray(ys, float)
    ok = np.isfinite(y)
    return x[ok], y[ok]


def plot_learning_curve(
    xs,
    fixed: dict,
    beside: dict,
    xlabel: str,
    ylabel: str,
    path: str,
    title: str = "",
    baseline: dict | None = None,
    note: str = "",
) -> None:
    """A training curve: the fixed-set lines (``fixed``, label -> values) drawn as the
    main lines, the chunks' population statistics (``beside``) thin and dashed beside
    them, ``baseline`` lines dotted (e.g. the TGs alone on the same set), ``note`` (the
    fixed set's cost) under the axes."""
    fig, ax = plt.subplots(figsize=(6.4, 4.4 if note else 4))
    for name, y in fixed.items():
        ax.plot(*finite_points(xs, y), "-o", lw=2.2, ms=3, label=name, zorder=3)
    for name, y in (baseline or {}).items():
        ax.plot(*finite_points(xs, y), ":", lw=1.6, color="0.3", label=name, zorder=2)
    for name, y in beside.items():
        ax.plot(*finite_points(xs, y), "--", lw=0.9, alpha=0.7, label=name, zorder=1)
    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    if note:
        import textwrap

        fig.text(0.01, 0.01, textwrap.fill(note, 110), fontsize=6.5, va="bottom")
    fig.tight_layout(rect=(0, 0.07 if note else 0, 1, 1))
    fig.savefig(path, dpi=100)
    plt.close(fig)
