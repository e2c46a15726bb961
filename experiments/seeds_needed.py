"""How many seeds each comparison needs (docs/choices.md, "Claims"): from
the seed spread of the committed runs, the number of seeds a side at which each observed
difference would be decided by claims.py's intervals (``claims.seeds_needed``: the
observed difference and per-seed spread held, the interval's width shrunk with n).

    python experiments/seeds_needed.py [results]

Prints, as markdown:
- Table I at the small CPU budget (``results/table1_small_cpu_10x20``, today's solver, then
  ``results/table1_small_cpu`` at 3 / 6): every comparison of the four claims, the same
  table as its claims.md (``claims.seeds_table``);
- the small preset's policy minus its elite TGs alone (``results/eetg-small-s*``, paired:
  one model with and without its policy on the same noise draws);
- each ARS setting of ``results/ars_small_sweep`` (per-seed medians), policy minus TG alone
  and the setting minus the preset, both paired by seed (the same repertoire and draws).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from eetg_jax import claims, driver
from eetg_jax.envs.a1 import terrain

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ars_small_sweep_table import rows as sweep_rows  # noqa: E402

TYPES = terrain.ENV_TYPES


def _need(d: float, n: int | None) -> str:
    return f"{d:+.2f}: {n if n is not None else f'> {claims.MAX_SEEDS}'}"


def _row(name: str, a: np.ndarray, b: np.ndarray) -> str:
    """One paired comparison, a and b [S, 4] per-seed statistics per type."""
    cells = [
        _need(float(np.mean(a[:, t] - b[:, t])), claims.seeds_needed(a[:, t], b[:, t], True))
        for t in range(len(TYPES))
    ]
    return f"| {name} | {a.shape[0]} | " + " | ".join(cells) + " |"


def _head(first: str) -> list[str]:
    return [
        f"| {first} | seeds | " + " | ".join(TYPES) + " |",
        "|---|---:|" + "---|" * len(TYPES),
    ]


def table1(root: Path) -> list[str]:
    results = driver.collect(root)
    returns = {n: r["seed_returns"] for n, r in results.items() if "seed_returns" in r}
    delta = claims.NON_INFERIORITY_FRACTION * next(
        r["max_episode_return"] for r in results.values()
    )
    return claims.seeds_markdown(claims.seeds_table(returns, delta))


def policy_vs_tg(runs: list[Path]) -> list[str]:
    evs = [np.load(r / "evaluation.npz") for r in runs]
    pol = np.stack([e["returns"] for e in evs])
    alone = np.stack([e["tg_only"] for e in evs])
    floor = claims.type_floor({"policy": pol, "alone": alone})
    a, b = (
        np.stack([claims.seed_statistics(claims.type_values(x, t, floor[t])) for t in range(4)], 1)
        for x in (pol, alone)
    )
    return _head("comparison") + [_row("policy - TG alone", a, b)]


def ars_sweep(sweep_dir: Path, results: Path) -> list[str]:
    """Per ARS setting with >= 2 seeds: policy - TG alone, and the setting - the preset."""
    data = sweep_rows(sweep_dir)
    out = _head("ARS setting: comparison")
    for variant in ["preset"] + sorted(k for k in data if k != "preset"):
        seeds = sorted(data[variant])
        if len(seeds) < 2:
            continue

        def per_type(key, v=variant, s=seeds):
            return np.array([[data[v][i][key][t] for t in TYPES] for i in s])

        out.append(_row(f"`{variant}`: policy - TG alone", per_type("policy"), per_type("alone")))
        common = [s for s in seeds if s in data["preset"]]
        if variant != "preset" and len(common) >= 2:
            base = np.array([[data["preset"][i]["policy"][t] for t in TYPES] for i in common])
            out.append(_row(f"`{variant}` - preset", per_type("policy", s=common), base))
    return out


def report(results: Path) -> str:
    small = sorted(results.glob("eetg-small-s*"), key=lambda r: int(r.name.rsplit("-s", 1)[1]))
    blocks = [
        "Observed difference: seeds a side at which it would be decided (paired by seed "
        "except between algorithms; (c) against -delta).",
    ]
    for name, solver in (("table1_small_cpu_10x20", "10 / 20"), ("table1_small_cpu", "3 / 6")):
        if (results / name).is_dir():
            blocks.append(
                f"**Table I, small CPU budget, solver {solver}** (`results/{name}`):\n\n"
                + "\n".join(table1(results / name)[2:])
            )
    if small:
        blocks.append(
            "**The small preset's policy** (`results/eetg-small-s*`):\n\n"
            + "\n".join(policy_vs_tg(small))
        )
    if (results / "ars_small_sweep").is_dir():
        blocks.append(
            "**ARS settings** (`results/ars_small_sweep`):\n\n"
            + "\n".join(ars_sweep(results / "ars_small_sweep", results))
        )
    return "\n\n".join(blocks)


if __name__ == "__main__":
    print(report(Path(sys.argv[1] if len(sys.argv) > 1 else "results")))
