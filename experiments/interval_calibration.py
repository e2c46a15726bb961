"""Which interval keeps its error rate at 3 and 5 seeds (docs/choices.md, "Claims"): the
candidates for "A beats B on a type", run on simulated types with a known answer, printed as
the rate of decided types (win or loss).

    python experiments/interval_calibration.py [datasets]   # default 1000 per condition
    python experiments/interval_calibration.py --committed [ROOT]  # the spread of a Table I
                                      # (default results/table1_small_cpu_10x20)

A simulated type: 20 cells x R = 2 replications per seed, the same 20 cells for both
algorithms (a cell effect, SD ``CELL_SD``, shared), a seed effect (SD 2: one trained model
each), a cell-by-seed effect (SD 0.5) and episode noise (SD 0.5). Null: A and B the same
distribution; power: A above B by twice the seed SD. A decision is a 95 % interval of the
difference of medians that excludes 0.

Candidates (each returns (lower, upper)):
- ``percentile``: the two-level percentile bootstrap claims.py used before the t-intervals
  over seeds (2026-12-17; seeds with replacement, then cells within each drawn seed, drawn
  apart for A and B).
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
from pathlib import Path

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


def committed(root: Path = Path("results/table1_small_cpu_10x20")) -> str:
    """On the committed CPU Table I: the width of the seed-index-paired interval over
    Welch's, the correlation of two algorithms' per-seed medians at one seed index, and the
    within-seed (cell bootstrap) variance of a seed's median over the between-seed variance
    of the per-seed medians."""
    from eetg_jax import driver

    returns = {n: r["seed_returns"] for n, r in driver.collect(root).items()}
    returns = {n: r for n, r in returns.items() if n in claims.MAIN}
    floor = claims.type_floor(returns)
    rng = np.random.default_rng(0)
    ratio, corr, share = [], [], []
    for _, a, b, paired in claims.comparisons(returns):
        for t in range(0 if paired else 4):
            ma, mb = (
                claims.seed_statistics(claims.type_values(returns[x], t, floor[t])) for x in (a, b)
            )
            _, lo_w, hi_w = claims.welch_interval(ma, mb)
            _, lo_p, hi_p = claims.mean_interval(ma - mb)
            ratio.append((hi_p - lo_p) / (hi_w - lo_w))
            corr.append(np.corrcoef(ma, mb)[0, 1])
    for r in returns.values():
        for t in range(4):
            v = claims.type_values(r, t, floor[t])
            idx = rng.integers(0, CELLS, (500, CELLS))
            within = np.mean([np.median(s[idx].reshape(500, -1), axis=1).var() for s in v])
            share.append(within / claims.seed_statistics(v).var(ddof=1))
    return (
        f"paired-by-seed-index width / Welch's: median {np.median(ratio):.2f}, wider in "
        f"{sum(x > 1 for x in ratio)} of {len(ratio)}; per-seed medians at one seed index "
        f"correlate at {np.median(corr):+.2f} (median); within-seed over between-seed "
        f"variance of a median: {np.median(share):.1f} (median)"
    )


if __name__ == "__main__":
    if "--committed" in sys.argv[1:]:
        rest = sys.argv[sys.argv.index("--committed") + 1 :]
        print(committed(Path(rest[0])) if rest else committed())
        sys.exit()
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
