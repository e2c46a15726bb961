"""Contact fidelity table (issue 21): the project's terrain against exact geometry.

    python experiments/contact_fidelity.py --backends c,mjx --solvers training,converged \\
        --json results/contact_fidelity.json

Prints one markdown row per (world, TG, engine, solver) as it goes, then the MJX-vs-C
gaps; ``--json`` keeps every row (src/eetg_jax/fidelity.py says what each world is).
"""

from __future__ import annotations

import argparse
import json
import platform
import time

from eetg_jax import fidelity as F


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backends", default="c,mjx")
    p.add_argument("--solvers", default="training,converged")
    p.add_argument("--starts", type=int, default=12)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--worlds", default="", help="comma list of world names (default: all)")
    p.add_argument("--json", default="")
    p.add_argument(
        "--cells",
        type=int,
        default=0,
        help="also the 80-cell MJX-vs-C medians with this many replications",
    )
    p.add_argument("--no-pairs", action="store_true", help="skip the paired worlds")
    a = p.parse_args()
    pairs = F.PAIRS
    if a.worlds:
        names = a.worlds.split(",")
        pairs = tuple(pr for pr in F.PAIRS if pr[0].name in names)
        if not pairs:
            raise SystemExit(
                f"error: no world named {a.worlds!r}; known: {[pr[0].name for pr in F.PAIRS]}"
            )
    t0 = time.time()
    rows, cells = [], None
    if not a.no_pairs:
        print(F.TABLE_HEAD, flush=True)
        rows = F.check(
            backends=tuple(a.backends.split(",")),
            solvers=tuple(a.solvers.split(",")),
            starts=a.starts,
            seconds=a.seconds,
            pairs=pairs,
            log=lambda r: print(r, flush=True),
        )
    if a.cells:
        cells = F.cells_gap(backends=tuple(a.backends.split(",")), replications=a.cells)
        print(json.dumps(cells, indent=1), flush=True)
    gaps = F.engine_gaps(rows)
    if gaps:
        print("\n| world | TG | solver | MJX median x | C median x | MJX - C |")
        print("|---|---|---|---|---|---|")
        print("\n".join(gaps))
    print(f"\n{time.time() - t0:.0f} s on {platform.node()}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(
                {
                    "rows": rows,
                    "cells": cells,
                    "starts": a.starts,
                    "seconds": a.seconds,
                    "wall_seconds": time.time() - t0,
                    "machine": platform.platform(),
                },
                f,
                indent=1,
            )


if __name__ == "__main__":
    main()
