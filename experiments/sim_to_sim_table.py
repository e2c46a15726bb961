"""Prints the sim-to-sim table of a run (summary.json's "sim_to_sim" entries) as markdown,
for the README: python experiments/sim_to_sim_table.py results/eetg-cpu5s"""

import json
import sys
from pathlib import Path

TYPES = ("slope", "stairs", "uneven", "beam")
OWN = " (0: the engine's own solver)"  # sim_to_sim.settings' spelling of it


def table(run: Path, label: str | None = None) -> str:
    s = json.loads((run / "summary.json").read_text())
    ep = s["episodes"]
    lines = [
        f"`{label or run}` ({s['algorithm']}, {ep['total']:,} episodes on {s['device']}, "
        f"{json.loads((run / 'config.json').read_text())['env']['episode_seconds']:g} s episodes):",
        "",
        "| re-scored under | deployed | " + " | ".join(TYPES) + " |",
        "|---|---|" + "---:|" * len(TYPES),
    ]
    for r in s.get("sim_to_sim", {}).values():
        for what, suffix in (("TG + policy", ""), ("TG alone", "_tg_only")):
            if f"median_return{suffix}" not in r:
                continue
            cells = [
                f"{r[f'median_return{suffix}'][t]:.2f} -> "
                f"{r[f'median_return{suffix}_reevaluated'][t]:.2f} "
                f"({r[f'gap{suffix}'][t]:+.2f})"
                for t in TYPES
            ]
            own = OWN if any(o.endswith("_iterations=0") for o in r["settings"]) else ""
            lines.append(
                f"| `{' '.join(r['settings'])}`{own} | {what} | " + " | ".join(cells) + " |"
            )
    return "\n".join(lines)


if __name__ == "__main__":
    print(table(Path(sys.argv[1])))
