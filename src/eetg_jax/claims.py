"""The paper's four Table I claims (Sec. IV-B), decided from evaluation returns.

Every claim compares medians of total reward per environment type, as Table I does.
"Beats" and "within noise" are bootstrap tests over the pooled (cell x replication x
seed) returns of a type: A beats B on a type when the 95 % bootstrap interval of
median(A) - median(B) lies above 0; A is within noise of B when that interval holds 0.
The claims are the paper's sentences made testable; where the paper's own Table I does not
satisfy a literal "on every type" (EETG is under both PMTG variants on the beam), the test
asks for 3 of 4 types and says so.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from eetg_jax.envs.a1 import terrain
from eetg_jax.evaluation import scored_returns

PMTG = ("pmtg_enc", "pmtg_ind")
LEARNT_TG = ("eetg", "cmaes_pmtg_enc", "cmaes_pmtg_ind")
SET_OF_TG = ("eetg", "cmaes_pmtg_ind")  # Table I: "Set, Learnt"
SINGLE_TG = ("pmtg_enc", "cmaes_pmtg_enc")  # Table I: "Single"
PAPER_TOTAL_EPISODES = {"eetg": 4_992_000, "cmaes_pmtg_ind": 24_320_000}


@dataclasses.dataclass(frozen=True)
class Claim:
    key: str
    text: str
    verdict: str  # "agrees", "disagrees" or "untestable"
    detail: str


def type_values(returns: np.ndarray, t: int) -> np.ndarray:
    """All returns of type t (its 20 cells x every replication and seed); a NaN episode
    is a failure scored evaluation.NAN_EPISODE_RETURN, as in Table I's medians."""
    v = np.asarray(returns)[t * terrain.NUM_VARIANTS : (t + 1) * terrain.NUM_VARIANTS].ravel()
    return scored_returns(v)


def median_difference_interval(
    a: np.ndarray, b: np.ndarray, num_resamples: int = 2000, seed: int = 0, level: float = 0.95
) -> tuple[float, float, float]:
    """(median(a) - median(b), lower, upper) with a percentile bootstrap interval."""
    rng = np.random.default_rng(seed)
    ia = rng.integers(0, a.size, (num_resamples, a.size))
    ib = rng.integers(0, b.size, (num_resamples, b.size))
    d = np.median(a[ia], axis=1) - np.median(b[ib], axis=1)
    lo, hi = np.quantile(d, [(1 - level) / 2, (1 + level) / 2])
    return float(np.median(a) - np.median(b)), float(lo), float(hi)


def compare(returns: dict[str, np.ndarray], a: str, b: str) -> list[str]:
    """Per type: "win" (interval above 0), "loss" (below 0) or "tie"."""
    out = []
    for t in range(terrain.NUM_TYPES):
        _, lo, hi = median_difference_interval(
            type_values(returns[a], t), type_values(returns[b], t), seed=t
        )
        out.append("win" if lo > 0 else "loss" if hi < 0 else "tie")
    return out


def _pairs_claim(key, text, returns, winners, losers, min_types=3) -> Claim:
    missing = [n for n in winners + losers if n not in returns]
    if missing:
        return Claim(key, text, "untestable", f"no runs of {', '.join(missing)}")
    parts, ok = [], True
    for w in winners:
        for lo in losers:
            res = compare(returns, w, lo)
            wins = res.count("win")
            ok &= wins >= min_types
            parts.append(f"{w} vs {lo}: {'/'.join(res)} ({wins} wins)")
    return Claim(
        key,
        text,
        "agrees" if ok else "disagrees",
        f"each pair must win on >= {min_types} of 4 types (slope/stairs/uneven/beam): "
        + "; ".join(parts),
    )


def _tally_claim(key, text, returns, winners, losers) -> Claim:
    """The paper's "tend to": over all pairs and types, more significant wins than losses."""
    missing = [n for n in winners + losers if n not in returns]
    if missing:
        return Claim(key, text, "untestable", f"no runs of {', '.join(missing)}")
    res = {(w, lo): compare(returns, w, lo) for w in winners for lo in losers}
    wins = sum(r.count("win") for r in res.values())
    losses = sum(r.count("loss") for r in res.values())
    parts = "; ".join(f"{w} vs {lo}: {'/'.join(r)}" for (w, lo), r in res.items())
    return Claim(
        key,
        text,
        "agrees" if wins > losses else "disagrees",
        f"{wins} wins against {losses} losses over {len(res)} pairs x 4 types "
        f"(must be more wins): {parts}",
    )


def decide(returns: dict[str, np.ndarray], episodes: dict[str, int]) -> list[Claim]:
    """The four claims from returns [80, K] and total training episodes per algorithm."""
    claims = [
        _pairs_claim(
            "a",
            "Both CMAES-PMTG variants and EETG beat both PMTG variants",
            returns,
            list(LEARNT_TG),
            list(PMTG),
        ),
        _tally_claim(
            "b",
            "Set-of-TG methods (EETG, CMAES-PMTG Ind.) tend to beat single-TG methods "
            "(PMTG Enc., CMAES-PMTG Enc.)",
            returns,
            list(SET_OF_TG),
            list(SINGLE_TG),
        ),
    ]
    text_c = (
        "EETG reaches CMAES-PMTG (Ind.) within noise on >= 3 of 4 types "
        "with about a fifth of its episodes"
    )
    if "eetg" in returns and "cmaes_pmtg_ind" in returns:
        res = compare(returns, "eetg", "cmaes_pmtg_ind")
        reached = sum(r != "loss" for r in res)
        ratio = episodes["eetg"] / max(episodes["cmaes_pmtg_ind"], 1)
        ok = reached >= 3 and ratio <= 0.25
        claims.append(
            Claim(
                "c",
                text_c,
                "agrees" if ok else "disagrees",
                f"EETG vs CMAES-PMTG (Ind.): {'/'.join(res)} ({reached} of 4 not worse); "
                f"episodes {episodes['eetg']:,} / {episodes['cmaes_pmtg_ind']:,} = {ratio:.3f} "
                "(must be <= 0.25; the paper's is 0.205)",
            )
        )
    else:
        claims.append(Claim("c", text_c, "untestable", "needs runs of eetg and cmaes_pmtg_ind"))
    text_d = "The balance beam is EETG's lowest type"
    if "eetg" in returns:
        med = [float(np.median(type_values(returns["eetg"], t))) for t in range(terrain.NUM_TYPES)]
        lowest = int(np.argmin(med))
        claims.append(
            Claim(
                "d",
                text_d,
                "agrees" if lowest == terrain.NUM_TYPES - 1 else "disagrees",
                "EETG medians "
                + ", ".join(f"{n} {m:.2f}" for n, m in zip(terrain.ENV_TYPES, med, strict=True)),
            )
        )
    else:
        claims.append(Claim("d", text_d, "untestable", "needs a run of eetg"))
    return claims


def budget_scale(episodes: dict[str, int]) -> float | None:
    """The Table I scale the runs hold at (EETG's episodes over the paper's)."""
    for name, total in PAPER_TOTAL_EPISODES.items():
        if name in episodes:
            return episodes[name] / total
    return None


def to_markdown(
    claims: list[Claim], episodes: dict[str, int], seeds: dict[str, int], device: str | None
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
        "Tests: 95 % bootstrap intervals of median differences per type "
        "over cells x replications x seeds.",
        "",
        "| claim | verdict | detail |",
        "|---|---|---|",
    ]
    lines += [f"| ({c.key}) {c.text} | **{c.verdict}** | {c.detail} |" for c in claims]
    return "\n".join(lines) + "\n"
