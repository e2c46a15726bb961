"""Which interval keeps its error rate at 3 and 5 seeds (issue 30, docs/choices.md,
"Claims"): the candidates for "A beats B on a type", run on simulated types with a known
answer, printed as the rate of decided types (win or loss).

    python experiments/interval_calibration.py [datasets]   # default 1000 per condition

A simulated type: 20 cells x R = 2 replications per seed, the same 20 cells for both
algorithms (a cell effect, SD ``CELL_SD``, shared), a seed effect (SD 2: one trained model
each), a cell-by-seed effect (SD 0.5) and episode noise (SD 0.5). Null: A and B the same
distribution; power: A above B by twice the seed SD. A decision is a 95 % interval of the
difference of medians that excludes 0.

Candidates (each returns (lower, upper)):
- ``percentile``: the two-level percentile bootstrap claims.py used before issue 30 (seeds
  with replacement, then cells within each drawn seed, drawn apart for A and B).
- ``percentile_paired_cells``: the same with the cells drawn alike for A and B.
- ``expanded``: the paired-cells bootstrap with Hesterberg's small-sample correction
  (the percentile level widened to 2 Phi(-sqrt(n / (n - 1)) t_{n-1}), n seeds a side).
- ``studentized``: a bootstrap-t over the per-seed medians (each side resampled, the
  difference studentized by its Welch standard error).
- ``welch``: Welch's t-interval over the per-seed medians (claims.difference_interval).
- ``paired_t``: a paired t-interval over seed index (seed s of A beside seed s of B: the
  same noise draws), n - 1 degrees of freedom.
"""

from __future__ import annotations

import sys

import numpy as np
from scipy import stats

from eetg_jax import claims

SEED_SD, CELL_SEED_SD, NOISE_SD, CELL_SD = 2.0, 0.5, 0.5, 1.0
CELLS, REPS, LEVEL, NUM = 20, 2, 0.95, 2000


def simulate(rng, seeds: int, gap: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(a, b), each [seeds, 20, 2]: one simulated type of two algorithms."""
    cell = CELL_SD * rng.standard_normal((1, CELLS, 1))  # the same cells for both

    def one():
        seed = SEED_SD * rng.standard_normal((seeds, 1, 1))
        cs = CELL_SEED_SD * rng.standard_normal((seeds, CELLS, 1))
        return cell + seed + cs + NOISE_SD * rng.standard_normal((seeds, CELLS, REPS))

    return one() + gap, one()


def _bootstrap(a, b, rng, paired_cells: bool) -> np.ndarray:
    s = a.shape[0]
    si, sj = rng.integers(0, s, (NUM, s)), rng.integers(0, s, (NUM, s))
    ci = rng.integers(0, CELLS, (NUM, s, CELLS))
    cj = ci if paired_cells else rng.integers(0, CELLS, (NUM, s, CELLS))
    da = np.median(a[si[:, :, None], ci].reshape(NUM, -1), axis=1)
    return da - np.median(b[sj[:, :, None], cj].reshape(NUM, -1), axis=1)


def percentile(a, b, rng):
    return tuple(np.quantile(_bootstrap(a, b, rng, False), [0.025, 0.975]))


def percentile_paired_cells(a, b, rng):
    return tuple(np.quantile(_bootstrap(a, b, rng, True), [0.025, 0.975]))


def expanded(a, b, rng):
    n = a.shape[0]
    alpha = 2 * stats.norm.cdf(-np.sqrt(n / (n - 1)) * stats.t.ppf(0.975, n - 1))
    return tuple(np.quantile(_bootstrap(a, b, rng, True), [alpha / 2, 1 - alpha / 2]))


def studentized(a, b, rng):
    ma, mb = claims.seed_statistics(a), claims.seed_statistics(b)
    n, m = ma.size, mb.size
    se = np.sqrt(ma.var(ddof=1) / n + mb.var(ddof=1) / m)
    ra, rb = ma[rng.integers(0, n, (NUM, n))], mb[rng.integers(0, m, (NUM, m))]
    se_b = np.sqrt(ra.var(axis=1, ddof=1) / n + rb.var(axis=1, ddof=1) / m)
    d = ma.mean() - mb.mean()
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ra.mean(axis=1) - rb.mean(axis=1) - d) / se_b
    t = t[np.isfinite(t)]  # a draw of one seed repeated has no spread
    q_lo, q_hi = np.quantile(t, [0.025, 0.975])
    return d - q_hi * se, d - q_lo * se


def welch(a, b, rng):
    return claims.difference_interval(a, b)[1:]


def paired_t(a, b, rng):
    return claims.difference_interval(a, b, paired=True)[1:]


CANDIDATES = {
    f.__name__: f
    for f in (percentile, percentile_paired_cells, expanded, studentized, welch, paired_t)
}


def decided_rate(method, seeds: int, gap: float, datasets: int, seed: int = 0) -> float:
    """The fraction of simulated types on which ``method``'s interval excludes 0."""
    rng = np.random.default_rng(seed)
    hits = 0
    for _ in range(datasets):
        lo, hi = method(*simulate(rng, seeds, gap), rng)
        hits += lo > 0 or hi < 0
    return hits / datasets


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
    print(f"{n} simulated types per condition; gap for power = {2 * SEED_SD:g}")
    print("| method | null, 3 seeds | null, 5 seeds | power, 3 seeds | power, 5 seeds |")
    print("|---|---:|---:|---:|---:|")
    for name, f in CANDIDATES.items():
        rates = [
            decided_rate(f, s, g, n, seed=10 * s + int(g))
            for g in (0.0, 2 * SEED_SD)
            for s in (3, 5)
        ]
        print(f"| {name} | " + " | ".join(f"{r:.1%}" for r in rates) + " |", flush=True)
