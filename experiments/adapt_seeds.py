"""ITE at equal effort over several seeds' `adapt` studies (docs/adaptation.md, "Results at
equal effort").

    python experiments/adapt_seeds.py OUT.md RUN [RUN ...]

(OUT.md = STUDY/adaptation_seeds.md beside the runs' directories: readme_results.py then
quotes it, with STUDY/NOTE.md, in place of the runs' own adaptation.md.)

Each RUN is a directory where `adapt` wrote adaptation.{npz,json} and transfer.npz (one
seed's repertoire). Writes OUT.md (and OUT with .json): per type,

- every method's % of the hindsight oracle at k = 1, 2, 3, 4, 5, 10 (100 x median over the
  worlds / median hindsight, as adapt's own tables) over the worlds of all seeds, with a
  95 % bootstrap interval over the target worlds (the seeds' repertoires held fixed).
  `adapt` draws its worlds from its own --seed, not the run's, so runs studied with the
  same options meet the same worlds: then a world is resampled once for every seed
  together (it counts once); otherwise worlds are resampled within each seed;
- per seed, ITE's point at k = 1..5, and the mean of the per-seed values with its 95 %
  t-interval over seeds (claims.mean_interval, the project's interval over seeds);
- the prior's top k without the GP (the best of the k elites the prior ranks highest);
- ITE minus random, best-on-average and the prior's top k (paired: the same worlds and
  draws);
- ITE's stop rule (trials to stop, % at stop) over the same worlds;
- why ITE falls short where it does: the prior's error (RMSE, rank correlation over the
  elites, median over worlds, as adapt's prior_error), where the world's best elite ranks
  under the prior, and what the prior's own top 5 hold (the best of the 5 elites the prior
  ranks highest, as % of the oracle: a search that never updates its ranking);
- world by world: the median over worlds of each world's % of its own oracle (the first
  table divides medians: one failed world moves it far when the worlds' oracles differ),
  and the share of worlds where ITE is within 90 % of that world's own oracle by k = 5.
"""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path

import numpy as np

from eetg_jax import claims
from eetg_jax.adapt import compare
from eetg_jax.envs.a1 import terrain
from eetg_jax.utils import machine, machine_name

KS = (1, 2, 3, 4, 5, 10)
B = 4000
TYPES = terrain.ENV_TYPES
LABELS = {
    "ite": "ITE (GP-UCB)",
    "random": "random elite",
    "best_average": "best on average",
    "type_oracle": "type oracle",
    "cell_elite": "cell's own elite",
    "prior_top": "prior's top k (no GP)",
}
CURVES = ("ite", "random", "prior_top", "best_average", "type_oracle", "cell_elite")


def prior_top(table: np.ndarray, prior: np.ndarray, valid: np.ndarray, n: int) -> np.ndarray:
    """[M, n]: the best of the k elites the prior ranks highest (k = 1..n), NaN as the
    lowest return of the table: the search without its GP (ITE's first trial is the
    prior's top elite, so they agree at k = 1)."""
    tb = np.asarray(table, float)
    tb = np.where(np.isfinite(tb), tb, np.nanmin(tb))
    order = np.flatnonzero(valid)[np.argsort(-np.asarray(prior)[valid], kind="stable")]
    return np.maximum.accumulate(tb[:, order[:n]], axis=1)


def load(run: Path) -> dict:
    a = dict(np.load(run / "adaptation.npz"))
    t = dict(np.load(run / "transfer.npz"))
    info = json.loads((run / "adaptation.json").read_text())
    prior = np.asarray(t[f"prior_{info['prior']}"], float)
    valid = np.isfinite(np.asarray(t["fitness"], float)) & np.isfinite(prior)
    return {"a": a, "prior": prior, "valid": valid, "info": info}


def pct(values: np.ndarray, oracle: np.ndarray) -> np.ndarray:
    """100 x median(values over axis -2) / median(oracle over axis -1)."""
    return compare._pct(values, oracle)


def world_draws(sizes: list[int], rng, joint: bool, b: int = B) -> np.ndarray:
    """[b, sum(sizes)] indices into the seeds' worlds concatenated: the worlds resampled
    within each seed; with ``joint`` (every seed met the same worlds, in the same order)
    the same draw for every seed, so a world counts once, not once per seed."""
    offs = np.cumsum([0] + sizes[:-1])
    if joint:
        d = rng.integers(0, sizes[0], (b, sizes[0]))
        return np.concatenate([o + d for o in offs], axis=1)
    return np.concatenate(
        [o + rng.integers(0, n, (b, n)) for o, n in zip(offs, sizes, strict=True)], axis=1
    )


def main(out: Path, runs: list[Path]) -> None:
    data = [load(r) for r in runs]
    n = min(np.asarray(d["a"]["ite"]).shape[1] for d in data)
    ks = [k for k in KS if k <= n]
    rng = np.random.default_rng(0)
    # adapt draws its unseen worlds from its own --seed, not the run's: runs studied with
    # the same adapt seed and options meet the same worlds (paired over repertoires)
    same_worlds = all(
        np.array_equal(d["a"]["cells"], data[0]["a"]["cells"])
        and d["info"].get("seed", 0) == data[0]["info"].get("seed", 0)
        for d in data
    )
    lines = [
        "# ITE at equal effort over seeds",
        "",
        "Runs: "
        + ", ".join(
            f"`{r.name}` ({d['info']['envs']} worlds)" for r, d in zip(runs, data, strict=True)
        )
        + f"; up to {n} trials. % of the hindsight oracle's median (100 x median over the "
        "type's worlds / median of their hindsight oracle), worlds of all seeds together, "
        "95 % bootstrap intervals over the target worlds, "
        + (
            "every seed on the same worlds (each world resampled once for all seeds)"
            if same_worlds
            else "resampled within each seed"
        )
        + " (the seeds' repertoires held fixed: these intervals do not include seed-to-seed "
        "spread; the per-seed table below does).",
    ]
    summary: dict = {
        "runs": [str(r) for r in runs],
        "machine": machine(),  # where this summary ran
        # where each run's adaptation ran (its adaptation.json; older ones name the device only)
        "run_machines": [
            machine_name(d["info"].get("machine", d["info"].get("device"))) for d in data
        ],
        "same_worlds": same_worlds,
        "types": {},
    }
    for t, name in enumerate(TYPES):
        per_seed = []
        for d in data:
            a = d["a"]
            sel = np.flatnonzero(np.asarray(a["cells"]) // terrain.NUM_VARIANTS == t)
            cur = compare.curves({k: np.asarray(v) for k, v in a.items()}, n)
            cur = {m: c[sel, :n] for m, c in cur.items()}
            table = np.asarray(a["world_returns"], float)[sel]
            cur["prior_top"] = prior_top(table, d["prior"], d["valid"], n)
            per_seed.append(
                {
                    "cur": cur,
                    "hind": np.asarray(a["hindsight"], float)[sel],
                    "stop_trials": np.asarray(a["ite_stop_trials"], float)[sel],
                    "at_stop": np.asarray(a["ite_at_stop"], float)[sel],
                    "table": table,
                    "prior": d["prior"],
                    "valid": d["valid"],
                }
            )
        idx = world_draws([s["hind"].size for s in per_seed], rng, same_worlds)
        hind = np.concatenate([s["hind"] for s in per_seed])
        cur = {m: np.concatenate([s["cur"][m] for s in per_seed]) for m in CURVES}
        row: dict = {"worlds": int(hind.size), "hindsight_median": float(np.median(hind))}
        draws = {}
        for m in CURVES:
            point = pct(cur[m], hind)
            draws[m] = pct(cur[m][idx], hind[idx])
            lo, hi = compare._quantiles(draws[m])
            row[m] = {"point": point.tolist(), "lower": lo.tolist(), "upper": hi.tolist()}
        # the same, world by world: the median over worlds of each world's % of its own
        # oracle (worlds whose oracle return is not positive are left out)
        with np.errstate(invalid="ignore", divide="ignore"):
            per_world = {
                m: np.where(hind[:, None] > 0, 100.0 * cur[m] / hind[:, None], np.nan)
                for m in CURVES
            }
        row["per_world_left_out"] = int(np.sum(hind <= 0))
        pw_draws = {}
        for m in CURVES:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                point = np.nanmedian(per_world[m], axis=0)
                pw_draws[m] = np.nanmedian(per_world[m][idx], axis=1)  # [B, n]
            lo, hi = compare._quantiles(pw_draws[m])
            row[f"per_world_{m}"] = {
                "point": point.tolist(),
                "lower": lo.tolist(),
                "upper": hi.tolist(),
            }
        for other in ("random", "best_average", "prior_top"):
            lo, hi = compare._quantiles(pw_draws["ite"] - pw_draws[other])
            a_, b_ = row["per_world_ite"]["point"], row[f"per_world_{other}"]["point"]
            row[f"per_world_ite_minus_{other}"] = {
                "point": (np.array(a_) - np.array(b_)).tolist(),
                "lower": lo.tolist(),
                "upper": hi.tolist(),
            }
        diffs = {}
        for other in ("random", "best_average", "prior_top"):
            lo, hi = compare._quantiles(draws["ite"] - draws[other])
            diffs[other] = {
                "point": (np.array(row["ite"]["point"]) - np.array(row[other]["point"])).tolist(),
                "lower": lo.tolist(),
                "upper": hi.tolist(),
            }
        row["ite_minus"] = diffs
        # per seed, ITE's point at each k and the t-interval of their mean over seeds
        seed_pts = np.stack([pct(s["cur"]["ite"], s["hind"]) for s in per_seed])  # [S, n]
        seed_rand = np.stack([pct(s["cur"]["random"], s["hind"]) for s in per_seed])
        row["ite_per_seed"] = seed_pts.tolist()
        row["random_per_seed"] = seed_rand.tolist()
        with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            seed_pw = np.stack(
                [
                    np.nanmedian(
                        np.where(
                            s["hind"][:, None] > 0,
                            100.0 * s["cur"]["ite"] / s["hind"][:, None],
                            np.nan,
                        ),
                        axis=0,
                    )
                    for s in per_seed
                ]
            )  # [S, n], world by world
        row["ite_per_seed_world_by_world"] = seed_pw.tolist()
        row["ite_seed_mean"] = [_over_seeds(seed_pts[:, k]) for k in range(n)]
        row["ite_seed_mean_world_by_world"] = [_over_seeds(seed_pw[:, k]) for k in range(n)]
        # the stop rule
        st = np.concatenate([s["stop_trials"] for s in per_seed])
        at = np.concatenate([s["at_stop"] for s in per_seed])[:, None]
        st_d = np.median(st[idx], axis=1)
        at_d = pct(at[idx], hind[idx])[:, 0]
        row["stop"] = {
            "trials_median": float(np.median(st)),
            "trials_mean": float(st.mean()),
            "trials_interval": compare._quantiles(st_d[:, None])[:, 0].tolist(),
            "pct": float(pct(at, hind)[0]),
            "pct_interval": compare._quantiles(at_d[:, None])[:, 0].tolist(),
        }
        with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            at_w = np.where(hind > 0, 100.0 * at[:, 0] / hind, np.nan)
            row["stop"]["pct_world_by_world"] = float(np.nanmedian(at_w))
            row["stop"]["pct_world_by_world_interval"] = compare._quantiles(
                np.nanmedian(at_w[idx], axis=1)[:, None]
            )[:, 0].tolist()
        # why: the prior against each world's returns
        rmse, rank, best_rank, top5 = [], [], [], []
        for s in per_seed:
            v = s["valid"]
            pr = s["prior"][v]
            tb = s["table"][:, v]
            with warnings.catch_warnings():  # the other three types: no world here
                warnings.simplefilter("ignore", RuntimeWarning)
                e = compare.prior_error(np.zeros(tb.shape[0], int), tb, pr, np.ones(pr.size, bool))
            rmse.append(e[TYPES[0]]["rmse"])
            rank.append(e[TYPES[0]]["rank_corr"])
            order = np.argsort(-pr)  # the prior's ranking, best first
            floor = np.nanmin(tb)
            tb = np.where(np.isfinite(tb), tb, floor)
            pos = np.empty_like(order)
            pos[order] = np.arange(order.size)
            best_rank.extend((pos[np.argmax(tb, axis=1)] + 1).tolist())
            top5.append(tb[:, order[:5]].max(axis=1))
        top5 = np.concatenate(top5)[:, None]
        row["prior"] = {
            "rmse_per_seed": rmse,
            "rank_corr_per_seed": rank,
            "best_elite_prior_rank_median": float(np.median(best_rank)),
            "best_elite_in_prior_top5": float(np.mean(np.asarray(best_rank) <= 5)),
            "prior_top5_pct": float(pct(top5, hind)[0]),
            "valid_elites": int(per_seed[0]["valid"].sum()),
        }
        k5 = min(compare.GOAL_TRIALS, n) - 1
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = cur["ite"][:, k5] / hind
        row["worlds_ite_90_at_5"] = float(np.mean((hind > 0) & (ratio >= 0.9)))
        summary["types"][name] = row

    # markdown
    for name, row in summary["types"].items():
        lines += [
            "",
            f"**{name}** ({row['worlds']} worlds, hindsight oracle median "
            f"{row['hindsight_median']:.2f})",
            "",
            "| method | " + " | ".join(f"k={k}" for k in ks) + " |",
            "|---|" + "---|" * len(ks),
        ]
        for m in CURVES:
            r = row[m]
            lines.append(f"| {LABELS[m]} | " + _row(r, ks))
        for other in ("random", "best_average", "prior_top"):
            r = row["ite_minus"][other]
            lines.append(f"| ITE - {LABELS[other]} | " + _row(r, ks, sign=True))
    lines += [
        "",
        "World by world: the median over the type's worlds of each world's % of its own "
        "hindsight oracle (the statistic above divides medians, so one world where a method "
        "fails can move it far when the worlds' oracles differ), same intervals:",
        "",
        "| type | method | " + " | ".join(f"k={k}" for k in ks) + " |",
        "|---|---|" + "---|" * len(ks),
    ]
    for name, row in summary["types"].items():
        for m in ("ite", "random", "prior_top", "best_average", "type_oracle"):
            r = row[f"per_world_{m}"]
            lines.append(f"| {name} | {LABELS[m]} | " + _row(r, ks))
        for other in ("random", "best_average", "prior_top"):
            r = row[f"per_world_ite_minus_{other}"]
            lines.append(f"| {name} | ITE - {LABELS[other]} | " + _row(r, ks, sign=True))
    k5 = min(compare.GOAL_TRIALS, n)
    lines += [
        "",
        f"ITE per seed at k = 1..{k5}, as % of that seed's oracle (the ratio of medians, "
        f"then world by world at k={k5}), and the mean of the seeds' values with its 95 % "
        "t-interval over seeds:",
        "",
        "| type | "
        + " | ".join(f"{r.name}" for r in runs)
        + f" | mean over seeds at k={k5} | world by world at k={k5}, per seed | mean |",
        "|---|" + "---|" * (len(runs) + 3),
    ]
    for name, row in summary["types"].items():
        cells = [" / ".join(_fmt(v) for v in s[:k5]) for s in row["ite_per_seed"]]
        m, lo, hi = row["ite_seed_mean"][k5 - 1]
        pw = " / ".join(_fmt(s[k5 - 1]) for s in row["ite_per_seed_world_by_world"])
        wm, wlo, whi = row["ite_seed_mean_world_by_world"][k5 - 1]
        lines.append(
            f"| {name} | "
            + " | ".join(cells)
            + f" | {_band(m, lo, hi)} | {pw} | {_band(wm, wlo, whi)} |"
        )
    lines += [
        "",
        "ITE's stop rule (alpha as in adapt) and what the prior knows, per type:",
        "",
        "| type | trials to stop, median [95 %] (mean) | % of oracle at stop | prior RMSE per seed "
        "| prior rank corr. per seed | world's best elite: median rank under the prior "
        "(share in its top 5) | best of the prior's top 5, % of oracle "
        f"| worlds with ITE >= 90 % of their own oracle by k={k5} |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, row in summary["types"].items():
        s, p = row["stop"], row["prior"]
        lines.append(
            f"| {name} | {s['trials_median']:.1f} [{s['trials_interval'][0]:.1f}, "
            f"{s['trials_interval'][1]:.1f}] ({s['trials_mean']:.2f}) | "
            f"{_band(s['pct'], *s['pct_interval'])}; world by world "
            f"{_band(s['pct_world_by_world'], *s['pct_world_by_world_interval'])} | "
            + " / ".join(f"{v:.2f}" for v in p["rmse_per_seed"])
            + " | "
            + " / ".join(f"{v:+.2f}" for v in p["rank_corr_per_seed"])
            + f" | {p['best_elite_prior_rank_median']:.0f} of {p['valid_elites']} "
            f"({100 * p['best_elite_in_prior_top5']:.0f} %) | {_fmt(p['prior_top5_pct'])} "
            f"| {100 * row['worlds_ite_90_at_5']:.0f} % |"
        )
    lines += _short_worlds(runs, data, k5)
    lines += ["", "Goal (ITE >= 90 % of the hindsight oracle within 5 trials), per type:", ""]
    for name, row in summary["types"].items():
        r = row["ite"]
        p, lo, hi = (r[x][k5 - 1] for x in ("point", "lower", "upper"))
        m, slo, shi = row["ite_seed_mean"][k5 - 1]
        w = row["per_world_ite"]
        wp, wlo, whi = (w[x][k5 - 1] for x in ("point", "lower", "upper"))
        verdict = _verdict(lo, hi)
        row["goal"] = {
            "over_worlds": verdict,
            "over_seeds": _verdict(slo, shi),
            "world_by_world": _verdict(wlo, whi),
        }
        lines.append(
            f"- {name}: {_band(p, lo, hi)} over worlds: {verdict}; mean over seeds "
            f"{_band(m, slo, shi)}: {_verdict(slo, shi)}; world by world "
            f"{_band(wp, wlo, whi)}: {_verdict(wlo, whi)}; "
            f"{100 * row['worlds_ite_90_at_5']:.0f} % of the worlds at >= 90 % of their own."
        )
    out.write_text("\n".join(lines) + "\n")
    out.with_suffix(".json").write_text(json.dumps(summary, indent=1))
    print("\n".join(lines))


def _short_worlds(runs: list[Path], data: list[dict], k5: int) -> list[str]:
    """Every world where ITE holds < 90 % of its own oracle after k5 trials: its first k5
    trials (elite: prior -> return) and the world's best elite with its rank under the
    prior."""
    lines = [
        "",
        f"Worlds where ITE holds < 90 % of the world's own oracle after {k5} trials "
        "(elite of cell i: prior -> this world's return, in the order tried; elites 0-19 "
        "are the slope cells', 20-39 stairs', 40-59 uneven, 60-79 beam):",
        "",
        f"| seed | world's cell | ITE's first {k5} trials | best within {k5} | "
        "world's best elite (prior rank) |",
        "|---|---|---|---|---|",
    ]
    for r, d in zip(runs, data, strict=True):
        a, pr = d["a"], d["prior"]
        w_ret = np.asarray(a["world_returns"], float)
        rank = np.empty(pr.size, int)
        rank[np.argsort(-np.where(d["valid"], pr, -np.inf), kind="stable")] = np.arange(pr.size)
        for w in range(w_ret.shape[0]):
            h, best = float(a["hindsight"][w]), float(a["ite"][w, k5 - 1])
            if not (h > 0 and best / h < compare.GOAL_PCT / 100):
                continue
            row = np.where(np.isfinite(w_ret[w]), w_ret[w], np.nanmin(w_ret))
            tried = np.asarray(a["ite_candidate"][w, :k5])
            trials = ", ".join(f"{c}: {pr[c]:.1f} -> {row[c]:.1f}" for c in tried)
            b = int(np.argmax(np.where(d["valid"], row, -np.inf)))
            cell = int(a["cells"][w])
            lines.append(
                f"| {r.name} | {cell} ({TYPES[cell // terrain.NUM_VARIANTS]}) | {trials} | "
                f"{best:.1f} of {h:.1f} | {b}: {pr[b]:.1f} -> {row[b]:.1f} ({rank[b] + 1}) |"
            )
    return lines


def _over_seeds(v: np.ndarray) -> tuple[float, float, float]:
    """The mean of per-seed values and its t-interval over seeds (NaN with one seed)."""
    v = np.asarray(v, float)
    if v.size < 2 or not np.all(np.isfinite(v)):
        return float(np.mean(v)), np.nan, np.nan
    return claims.mean_interval(v)


def _verdict(lo: float, hi: float) -> str:
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return "undecided"
    if lo >= compare.GOAL_PCT:
        return "met (interval at or above 90)"
    if hi < compare.GOAL_PCT:
        return "not met (interval below 90)"
    return "undecided (interval spans 90)"


def _fmt(x: float) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.0f}"


def _row(r: dict, ks, sign: bool = False) -> str:
    """A table row's cells at each k of ``ks``, from a curve's point / lower / upper lists."""
    return (
        " | ".join(_band(r["point"][k - 1], r["lower"][k - 1], r["upper"][k - 1], sign) for k in ks)
        + " |"
    )


def _band(p: float, lo: float, hi: float, sign: bool = False) -> str:
    f = (lambda x: "n/a" if not np.isfinite(x) else f"{x:+.0f}") if sign else _fmt
    return f"{f(p)} [{f(lo)}, {f(hi)}]"


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    main(Path(sys.argv[1]), [Path(a) for a in sys.argv[2:]])
