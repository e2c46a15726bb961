"""The ARS sweep of 2026-12-17 (commit 98a71fe) on the small preset's three repertoires as a
markdown table (docs/choices.md, "ARS settings at the small budget, corrected contact"): per
variant and seed, the per-type medians of the policy / the elite TGs alone, the beam fall rates, and
how many types the policy is above the TGs alone; then, per variant, in how many seeds it
is above on every type.

    python experiments/ars_small_sweep_table.py results/ars_small_sweep

Reads the JSON lines `experiments/ars_small_sweep.py` printed (one file per seed, named
`*_s<seed>.jsonl`; its `tg_alone` line gives the TGs' beam fall rate). The preset's row is
the sweep's own `base` variant (the preset's ARS rerun on the same repertoire), not today's
`results/eetg-small-s<seed>`: those were re-made later under the ARS budget rule, on other
repertoires, so they are no baseline for these variants; a seed whose sweep has no `base`
line has no preset row.
"""

from __future__ import annotations

import json
import re
import sys
from collections import defaultdict
from pathlib import Path

TYPES = ("slope", "stairs", "uneven", "beam")


def rows(sweep_dir: Path) -> dict[str, dict[int, dict]]:
    out: dict[str, dict[int, dict]] = defaultdict(dict)
    for f in sorted(sweep_dir.glob("*_s*.jsonl")):
        m = re.search(r"_s(\d+)\.jsonl$", f.name)
        assert m, f
        seed = int(m.group(1))
        lines = [json.loads(ln) for ln in f.read_text().splitlines() if ln.strip()]
        alone = next(d for d in lines if d["variant"] == "tg_alone")
        for d in lines:
            if d["variant"] == "tg_alone":
                continue
            out[d["sets"] or "preset"][seed] = {
                "policy": d["median"],
                "alone": d["tg_alone"],
                "beam_fall": d["fall_rate"]["beam"],
                "beam_fall_alone": alone["fall_rate"]["beam"],
            }
    return out


def table(data: dict[str, dict[int, dict]]) -> str:
    head = (
        "| variant (over the preset) | seed | slope | stairs | uneven | beam | beam fall rate "
        "| types above |\n|---|---|---|---|---|---|---|---|"
    )
    lines, summary = [head], []
    order = ["preset"] + sorted(k for k in data if k != "preset")
    for variant in order:
        all_four = 0
        for seed, r in sorted(data[variant].items()):
            above = sum(r["policy"][t] > r["alone"][t] for t in TYPES)
            all_four += above == len(TYPES)
            cells = " | ".join(f"{r['policy'][t]:.2f} / {r['alone'][t]:.2f}" for t in TYPES)
            fall = f"{r['beam_fall']:.2f} / {r['beam_fall_alone']:.2f}"
            lines.append(f"| `{variant}` | {seed} | {cells} | {fall} | {above}/4 |")
        per_type = {
            t: sum(r["policy"][t] > r["alone"][t] for r in data[variant].values()) for t in TYPES
        }
        n = len(data[variant])
        types = ", ".join(f"{t} {per_type[t]}/{n}" for t in TYPES)
        summary.append(f"- `{variant}`: every type in {all_four} of {n} seeds ({types})")
    return "\n".join(lines) + "\n\n" + "\n".join(summary)


if __name__ == "__main__":
    sweep = Path(sys.argv[1] if len(sys.argv) > 1 else "results/ars_small_sweep")
    print(table(rows(sweep)))
