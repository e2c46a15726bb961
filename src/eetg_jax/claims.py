"""The paper's four Table I claims (Sec. IV-B), decided from evaluation returns over seeds.

Seeds are the unit of replication: one trained model per seed, so a comparison of two
algorithms is about the spread between seeds, not between the episodes of one model.
Every interval here is a two-level percentile bootstrap (seeds with replacement, then the
20 cells of the type within each drawn seed, each cell with all its replications): the
stratified bootstrap of rliable (Agarwal et al. 2021, "Deep RL at the edge of the
statistical precipice") with seeds as runs and cells as tasks, one type at a time. rliable
itself is not used: it brings arch, pandas and seaborn for what is ~20 lines of numpy here
(docs/choices.md, "Claims").

A comparison with fewer than ``MIN_SEEDS`` seeds on either side is "untestable"; a claim
that needs an untestable comparison (and is not already refuted by a testable one) is
"untestable" too, never "agrees". Per type, A beats B when the 95 % interval of
median(A) - median(B) lies above 0 ("win"), below 0 is a "loss", else a "tie".

A NaN episode (diverged simulation) scores the lowest return seen on its type over every
algorithm of the table (``type_floor``), never 0: returns can be negative.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
from scipy import stats

from eetg_jax import evaluation
from eetg_jax.envs.a1 import terrain

PMTG = ("pmtg_enc", "pmtg_ind")
LEARNT_TG = ("eetg", "cmaes_pmtg_enc", "cmaes_pmtg_ind")
SET_OF_TG = ("eetg", "cmaes_pmtg_ind")  # Table I: "Set, Learnt"
SINGLE_TG = ("pmtg_enc", "cmaes_pmtg_enc")  # Table I: "Single"
MAIN = ("eetg", "pmtg_enc", "pmtg_ind", "cmaes_pmtg_enc", "cmaes_pmtg_ind")
PAPER_TOTAL_EPISODES = {"eetg": 4_992_000, "cmaes_pmtg_ind": 24_320_000}

MIN_SEEDS = 3  # fewer seeds cannot tell two algorithms from two trained models
MIN_TYPES = 3  # of 4: the paper's own Table I has EETG under both PMTGs on the beam
EQUIVALENCE_FRACTION = 0.04  # claim (c): delta = 4 % of the maximum episode return
# Claim (c), "five times less samples": the paper's own budgets give 4,992,000 /
# 24,320,000 = 0.205 (4.9 times), so "a fifth" is read to its rounding, not as 0.200.
MAX_EPISODE_RATIO = 0.21
LEVEL = 0.95
NUM_RESAMPLES = 2000

Statistic = Callable[[np.ndarray], np.ndarray]  # [B, n] -> [B]


@dataclasses.dataclass(frozen=True)
class Claim:
    key: str
    text: str
    verdict: str  # "agrees", "disagrees" or "untestable"
    detail: str


def median(v: np.ndarray) -> np.ndarray:
    return np.median(v, axis=-1)


def iqm(v: np.ndarray) -> np.ndarray:
    """Interquartile mean: the mean of the middle 50 % (rliable's aggregate)."""
    return stats.trim_mean(v, 0.25, axis=-1)


def type_floor(returns: dict[str, np.ndarray]) -> np.ndarray:
    """[4] the lowest finite return of each type over all algorithms (returns [S, 80, R])."""
    cells_first = (np.moveaxis(np.asarray(r, float), 0, 1) for r in returns.values())
    return evaluation.type_floor(*(r.reshape(terrain.NUM_CELLS, -1) for r in cells_first))


def type_values(returns: np.ndarray, t: int, floor: float | None = None) -> np.ndarray:
    """[S, 20, R] returns of type t (seeds x its cells x replications) from [S, 80, R];
    a NaN episode scores ``floor`` (default: the lowest finite return of the type here)."""
    r = np.asarray(returns, float)
    if r.ndim != 3 or r.shape[1] != terrain.NUM_CELLS:
        raise ValueError(
            f"returns must be [seeds, {terrain.NUM_CELLS}, replications], got {r.shape}"
        )
    v = r[:, t * terrain.NUM_VARIANTS : (t + 1) * terrain.NUM_VARIANTS]
    if floor is None:
        finite = v[np.isfinite(v)]
        floor = float(finite.min()) if finite.size else 0.0
    return np.where(np.isnan(v), floor, v)


def resample(
    v: np.ndarray, rng: np.random.Generator, num: int, seeds=None, cells=None
) -> np.ndarray:
    """[num, S x 20 x R] two-level bootstrap draws of v [S, 20, R]: seeds with replacement
    (or the given seed draws [num, S], to pair two types of one algorithm), then cells
    with replacement within each drawn seed (or the given cell draws [num, S, 20])."""
    s, c, _ = v.shape
    si = rng.integers(0, s, (num, s)) if seeds is None else seeds
    ci = rng.integers(0, c, (num, s, c)) if cells is None else cells
    return v[si[:, :, None], ci].reshape(num, -1)


def interval(
    v: np.ndarray, stat: Statistic = median, seed: int = 0, num: int = NUM_RESAMPLES
) -> tuple[float, float, float]:
    """(stat, lower, upper): the statistic of the pooled v [S, 20, R] and its interval."""
    d = stat(resample(v, np.random.default_rng(seed), num))
    lo, hi = np.quantile(d, [(1 - LEVEL) / 2, (1 + LEVEL) / 2])
    return float(stat(v.reshape(1, -1))[0]), float(lo), float(hi)


def difference_interval(
    a: np.ndarray,
    b: np.ndarray,
    stat: Statistic = median,
    seed: int = 0,
    paired: bool = False,
    num: int = NUM_RESAMPLES,
    same_cells: bool = False,
) -> tuple[float, float, float]:
    """(stat(a) - stat(b), lower, upper) for a, b [S, 20, R]. ``paired``: a and b are two
    types of the same seeds, drawn with the same seed indices. ``same_cells``: a and b are
    the same seeds, cells and noise draws (one model with and without its policy), drawn
    with the same seed and cell indices."""
    rng = np.random.default_rng(seed)
    sa = ca = None
    if paired or same_cells:
        if a.shape[0] != b.shape[0]:
            raise ValueError(f"paired needs the same seeds, got {a.shape[0]} and {b.shape[0]}")
        sa = rng.integers(0, a.shape[0], (num, a.shape[0]))
    if same_cells:
        if a.shape != b.shape:
            raise ValueError(f"same_cells needs equal shapes, got {a.shape} and {b.shape}")
        ca = rng.integers(0, a.shape[1], (num, a.shape[0], a.shape[1]))
    d = stat(resample(a, rng, num, sa, ca)) - stat(resample(b, rng, num, sa, ca))
    lo, hi = np.quantile(d, [(1 - LEVEL) / 2, (1 + LEVEL) / 2])
    point = stat(a.reshape(1, -1))[0] - stat(b.reshape(1, -1))[0]
    return float(point), float(lo), float(hi)


def _outcome(lo: float, hi: float) -> str:
    return "win" if lo > 0 else "loss" if hi < 0 else "tie"


def compare(returns: dict[str, np.ndarray], a: str, b: str, floor=None) -> list[str]:
    """Per type: "win", "loss", "tie", or "untestable" (fewer than MIN_SEEDS seeds)."""
    if min(returns[a].shape[0], returns[b].shape[0]) < MIN_SEEDS:
        return ["untestable"] * terrain.NUM_TYPES
    floor = type_floor(returns) if floor is None else floor
    out = []
    for t in range(terrain.NUM_TYPES):
        _, lo, hi = difference_interval(
            type_values(returns[a], t, floor[t]), type_values(returns[b], t, floor[t]), seed=t
        )
        out.append(_outcome(lo, hi))
    return out


def _verdict(parts_ok: list[bool | None]) -> str:
    """A conjunction: refuted by any testable part, else untestable if any part is."""
    if any(p is False for p in parts_ok):
        return "disagrees"
    return "untestable" if any(p is None for p in parts_ok) else "agrees"


def _seeds_txt(returns, names) -> str:
    return ", ".join(f"{n} {returns[n].shape[0]}" for n in names)


def _missing(returns, names) -> list[str]:
    return [n for n in names if n not in returns]


def _pairs_claim(key, text, returns, winners, losers, floor) -> Claim:
    """Every pair (winner, loser) must win on >= MIN_TYPES of the 4 types."""
    missing = _missing(returns, winners + losers)
    if missing:
        return Claim(key, text, "untestable", f"no runs of {', '.join(missing)}")
    parts, oks = [], []
    for w in winners:
        for lo in losers:
            res = compare(returns, w, lo, floor)
            if "untestable" in res:
                oks.append(None)
                parts.append(f"{w} vs {lo}: untestable (seeds {_seeds_txt(returns, (w, lo))})")
                continue
            wins = res.count("win")
            oks.append(wins >= MIN_TYPES)
            parts.append(f"{w} vs {lo}: {'/'.join(res)} ({wins} wins)")
    return Claim(
        key,
        text,
        _verdict(oks),
        f"each pair must win on >= {MIN_TYPES} of 4 types (slope/stairs/uneven/beam), "
        f"each comparison needs >= {MIN_SEEDS} seeds a side: " + "; ".join(parts),
    )


def _equivalence_claim(returns, episodes, floor, delta: float) -> Claim:
    """(c): on every type the interval of median(EETG) - median(CMAES-PMTG Ind.) has its
    lower bound above -delta, with EETG's episodes about a fifth of the other's
    (MAX_EPISODE_RATIO)."""
    text = (
        "EETG is slightly better than or equivalent to CMAES-PMTG (Ind.) on every type "
        "with about a fifth of its episodes"
    )
    a, b = "eetg", "cmaes_pmtg_ind"
    missing = _missing(returns, (a, b))
    if missing:
        return Claim("c", text, "untestable", f"no runs of {', '.join(missing)}")
    ratio = episodes[a] / max(episodes[b], 1)
    budget = (
        f"episodes {episodes[a]:,} / {episodes[b]:,} = {ratio:.3f} "
        f"(must be <= {MAX_EPISODE_RATIO}; the paper's is 0.205)"
    )
    head = f"delta = {delta:.4g} ({EQUIVALENCE_FRACTION:.0%} of the maximum episode return); "
    if min(returns[a].shape[0], returns[b].shape[0]) < MIN_SEEDS:
        oks = [None, ratio <= MAX_EPISODE_RATIO]
        return Claim(
            "c",
            text,
            _verdict(oks),
            head
            + f"untestable (seeds {_seeds_txt(returns, (a, b))}, needs >= {MIN_SEEDS}); "
            + budget,
        )
    lows = []
    for t in range(terrain.NUM_TYPES):
        _, lo, _ = difference_interval(
            type_values(returns[a], t, floor[t]), type_values(returns[b], t, floor[t]), seed=t
        )
        lows.append(lo)
    oks = [lo > -delta for lo in lows] + [ratio <= MAX_EPISODE_RATIO]
    return Claim(
        "c",
        text,
        _verdict(oks),
        head
        + "lower bound of EETG - CMAES-PMTG (Ind.) per type (must be > -delta): "
        + ", ".join(f"{n} {lo:.3g}" for n, lo in zip(terrain.ENV_TYPES, lows, strict=True))
        + "; "
        + budget,
    )


def _beam_claim(returns, floor) -> Claim:
    """(d): for every algorithm, median(type) - median(beam) has its interval above 0 for
    each other type (the two types paired by seed)."""
    text = "All algorithms perform worst on the balance beam"
    names = [n for n in MAIN if n in returns]
    if not names:
        return Claim("d", text, "untestable", "no runs of the Table I algorithms")
    beam = terrain.NUM_TYPES - 1
    parts, oks = [], []
    for n in names:
        if returns[n].shape[0] < MIN_SEEDS:
            oks.append(None)
            parts.append(f"{n}: untestable ({returns[n].shape[0]} seed(s))")
            continue
        b = type_values(returns[n], beam, floor[beam])
        res = []
        for t in range(beam):
            _, lo, hi = difference_interval(
                type_values(returns[n], t, floor[t]), b, seed=t, paired=True
            )
            res.append(_outcome(lo, hi))
        oks.append(all(r == "win" for r in res))
        parts.append(f"{n}: " + "/".join(res))
    return Claim(
        "d",
        text,
        _verdict(oks),
        "per algorithm, slope/stairs/uneven each above the beam (interval of the median "
        "difference above 0): " + "; ".join(parts),
    )


def decide(
    returns: dict[str, np.ndarray], episodes: dict[str, int], max_episode_return: float
) -> list[Claim]:
    """The four claims from returns [seeds, 80, R] per algorithm, total training episodes
    per algorithm and the maximum episode return (claim (c)'s delta)."""
    if not max_episode_return > 0:
        raise ValueError(f"max_episode_return must be > 0, got {max_episode_return!r}")
    floor = type_floor(returns)
    return [
        _pairs_claim(
            "a",
            "Both CMAES-PMTG variants and EETG beat both PMTG variants",
            returns,
            list(LEARNT_TG),
            list(PMTG),
            floor,
        ),
        _pairs_claim(
            "b",
            "Set-of-TG methods (EETG, CMAES-PMTG Ind.) tend to beat single-TG methods "
            "(PMTG Enc., CMAES-PMTG Enc.)",
            returns,
            list(SET_OF_TG),
            list(SINGLE_TG),
            floor,
        ),
        _equivalence_claim(returns, episodes, floor, EQUIVALENCE_FRACTION * max_episode_return),
        _beam_claim(returns, floor),
    ]


def iqm_table(returns: dict[str, np.ndarray]) -> dict[str, dict[str, tuple[float, float, float]]]:
    """Per algorithm and type: (IQM, lower, upper) over the two-level bootstrap."""
    floor = type_floor(returns)
    return {
        n: {
            name: interval(type_values(r, t, floor[t]), iqm, seed=t)
            for t, name in enumerate(terrain.ENV_TYPES)
        }
        for n, r in returns.items()
    }


def performance_profile(
    v: np.ndarray, taus: np.ndarray, seed: int = 0, num: int = 500
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(fraction of episodes with return > tau, lower, upper), each [T], for v [S, 20, R]
    (rliable's run-score profile over episodes, bands from the two-level bootstrap)."""
    draws = np.sort(resample(v, np.random.default_rng(seed), num), axis=1)
    n = draws.shape[1]
    above = 1.0 - np.stack([np.searchsorted(d, taus, side="right") for d in draws]) / n
    lo, hi = np.quantile(above, [(1 - LEVEL) / 2, (1 + LEVEL) / 2], axis=0)
    point = np.mean(v.reshape(-1)[:, None] > taus[None], axis=0)
    return point, lo, hi


def budget_scale(episodes: dict[str, int]) -> float | None:
    """The Table I scale the runs hold at (EETG's episodes over the paper's)."""
    for name, total in PAPER_TOTAL_EPISODES.items():
        if name in episodes:
            return episodes[name] / total
    return None


def to_markdown(
    claims: list[Claim],
    episodes: dict[str, int],
    seeds: dict[str, int],
    device: str | None,
    iqms: dict | None = None,
) -> str:
    scale = budget_scale(episodes)
    head = (
        f"Claims of the paper (Sec. IV-B) decided from these runs: budget Table I x {scale:.4g}"
        if scale is not None
        else "Claims of the paper (Sec. IV-B) decided from these runs"
    )
    seed_txt = ", ".join(f"{k} {v}" for k, v in sorted(seeds.items()))
    lines = [
        head + (f", card {device}" if device else "") + f"; seeds per algorithm: {seed_txt}.",
        f"Tests: {LEVEL:.0%} two-level bootstrap intervals (seeds, then cells within a seed) "
        f"of median differences per type; a comparison needs >= {MIN_SEEDS} seeds a side, "
        "else it is untestable.",
        "",
        "| claim | verdict | detail |",
        "|---|---|---|",
    ]
    lines += [f"| ({c.key}) {c.text} | **{c.verdict}** | {c.detail} |" for c in claims]
    if iqms:
        lines += [
            "",
            f"Interquartile mean of the returns per type ({LEVEL:.0%} two-level bootstrap "
            "interval):",
            "",
            "| algorithm | " + " | ".join(terrain.ENV_TYPES) + " |",
            "|---|" + "---|" * terrain.NUM_TYPES,
        ]
        for n, row in iqms.items():
            lines.append(
                f"| {n} | "
                + " | ".join(f"{m:.2f} [{lo:.2f}, {hi:.2f}]" for m, lo, hi in row.values())
                + " |"
            )
    return "\n".join(lines) + "\n"
