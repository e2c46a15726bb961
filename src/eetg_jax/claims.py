"""The paper's four Table I claims (Sec. IV-B), decided from evaluation returns over seeds.

Seeds are the unit of replication: one trained model per seed, so a comparison of two
algorithms is about the spread between seeds, not between the episodes of one model. The
statistic of one seed is the median (or IQM) of its 20 cells x R replications of a type
(``seed_statistics``); an algorithm's value is the mean of its seeds' statistics, and every
interval is a 95 % t-interval over seeds (docs/choices.md, "Claims"):
- two algorithms (``difference_interval``): Welch's interval over the two sets of per-seed
  statistics. Every algorithm is evaluated on the same 80 cells, so the cells are paired:
  they are held fixed, never resampled, and their spread does not enter the interval;
- two types of one model, or one model with and without its policy (``paired=True`` /
  ``same_cells=True``: the same seeds, and the same cells and noise draws): a paired
  t-interval over the per-seed differences, n - 1 degrees of freedom.
On simulated types with no difference, the percentile bootstrap used before decided 15 % at
3 seeds at a nominal 5 %; Welch's interval decides 3 % at 3 seeds and 5 % at 5, and finds a
gap of twice the seed SD on 76 % at 5 seeds (experiments/interval_calibration.py, which
measures the other candidates; tests/test_claims.py reruns Welch's figures).

A comparison with fewer than ``MIN_SEEDS`` seeds on either side is "untestable". A claim
"agrees" when its intervals show it, "contradicts" when they show its opposite, is
"undecided" when they show neither, and "untestable" when a comparison it needs is (unless
a testable part already contradicts it). Per type, A beats B when the interval of the
difference lies above 0 ("win"), below 0 is a "loss", else a "tie". ``seeds_needed`` gives
the number of seeds at which an observed difference, with the observed seed spread, would
be decided.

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
NON_INFERIORITY_FRACTION = 0.04  # claim (c): margin delta = 4 % of the maximum episode return
# Claim (c), "five times less samples": the paper's own budgets give 4,992,000 /
# 24,320,000 = 0.205 (4.9 times), so "a fifth" is read to its rounding, not as 0.200.
MAX_EPISODE_RATIO = 0.21
LEVEL = 0.95
MAX_SEEDS = 100  # seeds_needed looks no further
VERDICTS = ("agrees", "contradicts", "undecided", "untestable")

Statistic = Callable[[np.ndarray], np.ndarray]  # [S, n] -> [S]


@dataclasses.dataclass(frozen=True)
class Claim:
    key: str
    text: str
    verdict: str  # one of VERDICTS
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


def seed_statistics(v: np.ndarray, stat: Statistic = median) -> np.ndarray:
    """[S] the statistic of each seed's cells x replications, v [S, cells, R]."""
    v = np.asarray(v, float)
    if v.ndim != 3:
        raise ValueError(f"values must be [seeds, cells, replications], got shape {v.shape}")
    return stat(v.reshape(v.shape[0], -1))


def _check_seeds(n: int, what: str) -> None:
    if n < 2:
        raise ValueError(f"{what} has {n} seed(s): an interval over seeds needs >= 2")


def _t_interval(point: float, se: float, df: float) -> tuple[float, float, float]:
    half = float(stats.t.ppf((1 + LEVEL) / 2, df)) * se
    return float(point), float(point - half), float(point + half)


def mean_interval(m: np.ndarray) -> tuple[float, float, float]:
    """(mean, lower, upper): the t-interval of the mean of per-seed statistics m [S]."""
    m = np.asarray(m, float)
    _check_seeds(m.size, "the statistic")
    return _t_interval(m.mean(), m.std(ddof=1) / np.sqrt(m.size), m.size - 1)


def welch_df(var_a: float, var_b: float, n: int, m: int) -> float:
    """Welch-Satterthwaite degrees of freedom of the two sample variances (n, m seeds)."""
    qa, qb = var_a / n, var_b / m
    if qa + qb == 0:
        return float(n + m - 2)
    return (qa + qb) ** 2 / (qa**2 / (n - 1) + qb**2 / (m - 1))


def welch_interval(ma: np.ndarray, mb: np.ndarray) -> tuple[float, float, float]:
    """(mean(ma) - mean(mb), lower, upper): Welch's t-interval, ma [n], mb [m]."""
    ma, mb = np.asarray(ma, float), np.asarray(mb, float)
    _check_seeds(ma.size, "the first side")
    _check_seeds(mb.size, "the second side")
    va, vb = ma.var(ddof=1), mb.var(ddof=1)
    se = np.sqrt(va / ma.size + vb / mb.size)
    return _t_interval(ma.mean() - mb.mean(), se, welch_df(va, vb, ma.size, mb.size))


def interval(v: np.ndarray, stat: Statistic = median) -> tuple[float, float, float]:
    """(stat, lower, upper) of v [S, 20, R]: the mean of the per-seed statistics and its
    t-interval over seeds (needs >= 2 seeds)."""
    return mean_interval(seed_statistics(v, stat))


def difference_interval(
    a: np.ndarray,
    b: np.ndarray,
    stat: Statistic = median,
    paired: bool = False,
    same_cells: bool = False,
) -> tuple[float, float, float]:
    """(stat(a) - stat(b), lower, upper) for a, b [S, 20, R], each the mean of its per-seed
    statistics. Unpaired: Welch's interval over seeds (the cells are the same for both and
    held fixed). ``paired``: a and b are two types of the same seeds; ``same_cells``: the
    same seeds, cells and noise draws (one model with and without its policy); either is a
    paired t-interval over the per-seed differences. Both need the same cells."""
    if a.ndim != 3 or a.shape[1] != b.shape[1]:
        raise ValueError(
            f"a and b must be [seeds, cells, replications] of the same cells, got shapes "
            f"{a.shape} and {b.shape}"
        )
    if paired or same_cells:
        if a.shape[0] != b.shape[0]:
            raise ValueError(f"paired needs the same seeds, got {a.shape[0]} and {b.shape[0]}")
        if same_cells and a.shape != b.shape:
            raise ValueError(f"same_cells needs equal shapes, got {a.shape} and {b.shape}")
        return mean_interval(seed_statistics(a, stat) - seed_statistics(b, stat))
    return welch_interval(seed_statistics(a, stat), seed_statistics(b, stat))


def seeds_needed(
    ma: np.ndarray, mb: np.ndarray, paired: bool = False, margin: float = 0.0
) -> int | None:
    """The fewest seeds a side (>= MIN_SEEDS) at which the observed difference of the
    per-seed statistics ma, mb [S], with their observed spread, would be decided: its
    interval clear of ``-margin`` (0 for a win or loss; claim (c)'s -delta). None when
    not within MAX_SEEDS (a difference of 0 never is)."""
    ma, mb = np.asarray(ma, float), np.asarray(mb, float)
    _check_seeds(min(ma.size, mb.size), "seeds_needed's input")
    if paired:
        d = ma - mb
        va, vb = d.var(ddof=1), 0.0
    else:
        d = ma.mean() - mb.mean()
        va, vb = ma.var(ddof=1), mb.var(ddof=1)
    dist, var = abs(np.mean(d) + margin), va + vb
    for n in range(MIN_SEEDS, MAX_SEEDS + 1):
        df = n - 1 if paired else welch_df(va, vb, n, n)
        if stats.t.ppf((1 + LEVEL) / 2, df) * np.sqrt(var / n) < dist:
            return n
    return None


def one_seed_gain(policy: np.ndarray, alone: np.ndarray) -> dict[str, tuple[float, float, float]]:
    """Per type, what one run can say of its policy against its TGs alone (policy, alone
    [80, R], the same cells and noise draws): the mean over the type's 20 cells of the
    per-cell difference of mean returns (NaN episodes scored as in the evaluation), with
    the t-interval over those cells. The cells are not seeds: the interval says how much
    the cells disagree within this run, nothing about another seed's policy."""
    a = evaluation.scored_returns(policy).mean(axis=1)
    b = evaluation.scored_returns(alone).mean(axis=1)
    d = (a - b).reshape(terrain.NUM_TYPES, -1)
    out = {}
    for i, t in enumerate(terrain.ENV_TYPES):
        n = d[i].size
        out[t] = _t_interval(d[i].mean(), d[i].std(ddof=1) / np.sqrt(n), n - 1)
    return out


def policy_gain(policy: np.ndarray, alone: np.ndarray) -> list[dict]:
    """Per type, one model with and without its policy over seeds (policy, alone [S, 80,
    R], the same cells and noise draws): the mean over seeds of the per-seed difference of
    medians, its 95 % paired t-interval, the outcome ("win", "loss", "tie") and the seeds
    at which that difference with its observed spread would be decided (None: not within
    MAX_SEEDS). NaN episodes score the lowest return of their type (``type_floor``)."""
    _check_seeds(policy.shape[0], "policy_gain's runs")
    floor = type_floor({"policy": policy, "alone": alone})
    out = []
    for t, name in enumerate(terrain.ENV_TYPES):
        a, b = type_values(policy, t, floor[t]), type_values(alone, t, floor[t])
        d, lo, hi = difference_interval(a, b, same_cells=True)
        need = seeds_needed(seed_statistics(a), seed_statistics(b), paired=True)
        out.append(
            {
                "type": name,
                "gain": d,
                "lo": lo,
                "hi": hi,
                "outcome": outcome(lo, hi),
                "seeds": int(policy.shape[0]),
                "seeds_needed": need,
            }
        )
    return out


def outcome(lo: float, hi: float) -> str:
    """The outcome of an interval of A - B: "win" above 0, "loss" below, else "tie"."""
    return "win" if lo > 0 else "loss" if hi < 0 else "tie"


def compare(returns: dict[str, np.ndarray], a: str, b: str, floor=None) -> list[str]:
    """Per type: "win", "loss", "tie", or "untestable" (fewer than MIN_SEEDS seeds)."""
    if min(returns[a].shape[0], returns[b].shape[0]) < MIN_SEEDS:
        return ["untestable"] * terrain.NUM_TYPES
    floor = type_floor(returns) if floor is None else floor
    out = []
    for t in range(terrain.NUM_TYPES):
        _, lo, hi = difference_interval(
            type_values(returns[a], t, floor[t]), type_values(returns[b], t, floor[t])
        )
        out.append(outcome(lo, hi))
    return out


def combine(parts: list[str]) -> str:
    """A conjunction of verdicts: contradicted by any part; else untestable if any part
    is, else undecided if any part is, else agrees."""
    bad = sorted(set(parts) - set(VERDICTS))
    if bad:
        raise ValueError(f"unknown verdict(s) {bad}: allowed are {', '.join(VERDICTS)}")
    for v in ("contradicts", "untestable", "undecided"):
        if v in parts:
            return v
    return "agrees"


def pair_verdict(outcomes: list[str]) -> str:
    """ "A beats B on >= MIN_TYPES of 4 types": agrees with that many wins, contradicts
    with more losses than the other types can spare, else undecided."""
    if "untestable" in outcomes:
        return "untestable"
    if outcomes.count("win") >= MIN_TYPES:
        return "agrees"
    return "contradicts" if outcomes.count("loss") > len(outcomes) - MIN_TYPES else "undecided"


def _seeds_txt(returns, names) -> str:
    return ", ".join(f"{n} {returns[n].shape[0]}" for n in names)


def _missing(returns, names) -> list[str]:
    return [n for n in names if n not in returns]


def _pairs_claim(key, text, returns, winners, losers, floor) -> Claim:
    """Every pair (winner, loser) must win on >= MIN_TYPES of the 4 types."""
    missing = _missing(returns, winners + losers)
    if missing:
        return Claim(key, text, "untestable", f"no runs of {', '.join(missing)}")
    parts, verdicts = [], []
    for w in winners:
        for lo in losers:
            res = compare(returns, w, lo, floor)
            verdicts.append(pair_verdict(res))
            if "untestable" in res:
                parts.append(f"{w} vs {lo}: untestable (seeds {_seeds_txt(returns, (w, lo))})")
            else:
                parts.append(f"{w} vs {lo}: {'/'.join(res)} ({verdicts[-1]})")
    return Claim(
        key,
        text,
        combine(verdicts),
        f"each pair must win on >= {MIN_TYPES} of 4 types (slope/stairs/uneven/beam), "
        f"contradicted by >= {terrain.NUM_TYPES - MIN_TYPES + 1} losses; each comparison "
        f"needs >= {MIN_SEEDS} seeds a side: " + "; ".join(parts),
    )


def non_inferiority_verdict(lo: float, hi: float, delta: float) -> str:
    """A non-inferiority test with margin delta: agrees when the interval of A - B lies
    above -delta, contradicts when it lies below -delta, else undecided. A tie at 0 with
    an interval wider than delta is undecided, however good A's point estimate."""
    return "agrees" if lo > -delta else "contradicts" if hi < -delta else "undecided"


def _non_inferiority_claim(returns, episodes, floor, delta: float) -> Claim:
    """(c) as a non-inferiority test: on every type the interval of median(EETG) -
    median(CMAES-PMTG Ind.) lies above -delta (``non_inferiority_verdict``), with EETG's
    episodes about a fifth of the other's (MAX_EPISODE_RATIO)."""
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
    head = (
        f"non-inferiority test, margin delta = {delta:.4g} ({NON_INFERIORITY_FRACTION:.0%} of "
        "the maximum episode return); "
    )
    ratio_ok = "agrees" if ratio <= MAX_EPISODE_RATIO else "contradicts"
    if min(returns[a].shape[0], returns[b].shape[0]) < MIN_SEEDS:
        return Claim(
            "c",
            text,
            combine(["untestable", ratio_ok]),
            head
            + f"untestable (seeds {_seeds_txt(returns, (a, b))}, needs >= {MIN_SEEDS}); "
            + budget,
        )
    ivs = [
        difference_interval(
            type_values(returns[a], t, floor[t]), type_values(returns[b], t, floor[t])
        )
        for t in range(terrain.NUM_TYPES)
    ]
    verdicts = [non_inferiority_verdict(lo, hi, delta) for _, lo, hi in ivs]
    return Claim(
        "c",
        text,
        combine(verdicts + [ratio_ok]),
        head + "interval of EETG - CMAES-PMTG (Ind.) per type (agrees above -delta, contradicts "
        "below): "
        + ", ".join(
            f"{n} [{lo:.3g}, {hi:.3g}] ({v})"
            for n, (_, lo, hi), v in zip(terrain.ENV_TYPES, ivs, verdicts, strict=True)
        )
        + "; "
        + budget,
    )


def _beam_claim(returns, floor) -> Claim:
    """(d): for every Table I algorithm (all of MAIN, else untestable), median(type) -
    median(beam) has its interval above 0 for each other type (paired by seed)."""
    text = "All algorithms perform worst on the balance beam"
    missing = _missing(returns, MAIN)
    if missing:
        return Claim("d", text, "untestable", f"no runs of {', '.join(missing)}")
    beam = terrain.NUM_TYPES - 1
    parts, verdicts = [], []
    for n in MAIN:
        if returns[n].shape[0] < MIN_SEEDS:
            verdicts.append("untestable")
            parts.append(f"{n}: untestable ({returns[n].shape[0]} seed(s))")
            continue
        b = type_values(returns[n], beam, floor[beam])
        res = [
            outcome(*difference_interval(type_values(returns[n], t, floor[t]), b, paired=True)[1:])
            for t in range(beam)
        ]
        wins = res.count("win") == beam
        verdicts.append("agrees" if wins else "contradicts" if "loss" in res else "undecided")
        parts.append(f"{n}: " + "/".join(res))
    return Claim(
        "d",
        text,
        combine(verdicts),
        "per algorithm, slope/stairs/uneven each above the beam (interval of the median "
        "difference above 0; a type below the beam contradicts): " + "; ".join(parts),
    )


def decide(
    returns: dict[str, np.ndarray], episodes: dict[str, int], max_episode_return: float
) -> list[Claim]:
    """The four claims from returns [seeds, 80, R] per algorithm, total training episodes
    per algorithm and the maximum episode return (claim (c)'s margin)."""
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
        _non_inferiority_claim(
            returns, episodes, floor, NON_INFERIORITY_FRACTION * max_episode_return
        ),
        _beam_claim(returns, floor),
    ]


def comparisons(returns: dict[str, np.ndarray]) -> list[tuple[str, str, str, bool]]:
    """(claim key, a, b, paired) of every comparison the claims make that the runs hold:
    algorithm pairs of (a), (b), (c), and each main algorithm's type-minus-beam of (d)
    (a "beam" b, paired by seed)."""
    pairs = [("a", w, lo) for w in LEARNT_TG for lo in PMTG]
    pairs += [("b", w, lo) for w in SET_OF_TG for lo in SINGLE_TG]
    pairs += [("c", "eetg", "cmaes_pmtg_ind")]
    out = [(k, a, b, False) for k, a, b in pairs if a in returns and b in returns]
    return out + [("d", n, "beam", True) for n in MAIN if n in returns]


def seeds_table(
    returns: dict[str, np.ndarray], delta: float
) -> list[tuple[str, str, list[tuple[float, int | None]]]]:
    """Per comparison of ``comparisons``: (claim key, "a - b", [(observed difference,
    seeds_needed)] per type; for (d) the three non-beam types). (c) is decided against
    -delta (non-inferiority), the others against 0. A comparison with fewer than 2 seeds
    on a side is left out (no spread to plan from)."""
    floor = type_floor(returns)
    beam = terrain.NUM_TYPES - 1

    def stat(name, t):
        return seed_statistics(type_values(returns[name], t, float(floor[t])))

    rows = []
    for key, a, b, paired in comparisons(returns):
        if min(returns[a].shape[0], returns[a if paired else b].shape[0]) < 2:
            continue
        margin = delta if key == "c" else 0.0
        cells = []
        for t in range(beam if paired else terrain.NUM_TYPES):
            ma, mb = stat(a, t), stat(a, beam) if paired else stat(b, t)
            cells.append((float(ma.mean() - mb.mean()), seeds_needed(ma, mb, paired, margin)))
        rows.append((key, f"{a} - {b}", cells))
    return rows


def iqm_table(returns: dict[str, np.ndarray]) -> dict[str, dict[str, tuple[float, float, float]]]:
    """Per algorithm and type: (IQM, lower, upper), the mean of the per-seed IQMs and its
    t-interval over seeds (NaN bounds with one seed)."""
    floor = type_floor(returns)
    out = {}
    for n, r in returns.items():
        row = {}
        for t, name in enumerate(terrain.ENV_TYPES):
            v = type_values(r, t, floor[t])
            one = (float(iqm(v.ravel())), np.nan, np.nan)
            row[name] = interval(v, iqm) if r.shape[0] >= 2 else one
        out[n] = row
    return out


def performance_profile(
    v: np.ndarray, taus: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(fraction of episodes with return > tau, lower, upper), each [T], for v [S, 20, R]:
    rliable's run-score profile, the mean over seeds of each seed's fraction, with its
    t-interval over seeds clipped to [0, 1] (NaN bands with one seed)."""
    flat = np.asarray(v, float).reshape(v.shape[0], -1)
    above = np.mean(flat[:, :, None] > np.asarray(taus)[None, None], axis=1)  # [S, T]
    point = above.mean(axis=0)
    if above.shape[0] < 2:
        return point, np.full_like(point, np.nan), np.full_like(point, np.nan)
    half = stats.t.ppf((1 + LEVEL) / 2, above.shape[0] - 1) * above.std(axis=0, ddof=1)
    half = half / np.sqrt(above.shape[0])
    return point, np.clip(point - half, 0, 1), np.clip(point + half, 0, 1)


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
    needed: list | None = None,
) -> str:
    """claims.md: the verdicts, the IQM table and ``seeds_table``'s rows (``needed``)."""
    scale = budget_scale(episodes)
    head = (
        f"Claims of the paper (Sec. IV-B) decided from these runs: budget Table I x {scale:.4g}"
        if scale is not None
        else "Claims of the paper (Sec. IV-B) decided from these runs"
    )
    seed_txt = ", ".join(f"{k} {v}" for k, v in sorted(seeds.items()))
    lines = [
        head + (f", card {device}" if device else "") + f"; seeds per algorithm: {seed_txt}.",
        f"Tests: {LEVEL:.0%} t-intervals over seeds of the difference of per-seed medians per "
        "type (Welch's between algorithms, the cells held fixed: every algorithm sees the same "
        f"80; paired by seed between two types of one algorithm); a comparison needs >= "
        f"{MIN_SEEDS} seeds a side, else it is untestable. Verdicts: agrees (the intervals show "
        "the claim), contradicts (they show its opposite), undecided (neither), untestable.",
        "",
        "| claim | verdict | detail |",
        "|---|---|---|",
    ]
    lines += [f"| ({c.key}) {c.text} | **{c.verdict}** | {c.detail} |" for c in claims]
    if iqms:
        lines += [
            "",
            f"Interquartile mean of the returns per type, the mean of the per-seed IQMs "
            f"({LEVEL:.0%} t-interval over seeds):",
            "",
            "| algorithm | " + " | ".join(terrain.ENV_TYPES) + " |",
            "|---|" + "---|" * terrain.NUM_TYPES,
        ]
        for n, row in iqms.items():
            lines.append(f"| {n} | " + " | ".join(_iqm_txt(*v) for v in row.values()) + " |")
    if needed:
        lines += ["", *seeds_markdown(needed)]
    return "\n".join(lines) + "\n"


def _iqm_txt(m: float, lo: float, hi: float) -> str:
    return f"{m:.2f} (1 seed)" if np.isnan(lo) else f"{m:.2f} [{lo:.2f}, {hi:.2f}]"


def _needed_txt(d: float, n: int | None) -> str:
    return f"{d:+.2f}: {n if n is not None else f'> {MAX_SEEDS}'}"


def seeds_markdown(needed: list) -> list[str]:
    """``seeds_table``'s rows as a markdown table."""
    return [
        "Seeds a side at which each observed difference, with the observed seed spread, "
        "would be decided (`claims.seeds_needed`; (c) against -delta, the rest against 0; "
        "(d) is each type minus the beam, paired by seed): observed difference: seeds.",
        "",
        "| claim | comparison | " + " | ".join(terrain.ENV_TYPES) + " |",
        "|---|---|" + "---|" * terrain.NUM_TYPES,
        *(
            f"| ({k}) | {name} | "
            + " | ".join(
                [_needed_txt(d, n) for d, n in cells] + ["-"] * (terrain.NUM_TYPES - len(cells))
            )
            + " |"
            for k, name, cells in needed
        ),
    ]
