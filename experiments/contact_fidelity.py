"""Contact fidelity table (issue 21): the project's terrain against exact geometry.

    python experiments/contact_fidelity.py --backends c,mjx --solvers training,converged \\
        --json results/contact_fidelity.json

Prints one markdown row per (world, TG, engine, solver) as it goes, then the MJX-vs-C
gaps; ``--json`` keeps every row (src/eetg_jax/fidelity.py says what each world is).

Episode parity TG by TG (issue 29), each engine in its own process, then a compare step:

    python experiments/contact_fidelity.py --parity --backends c --solver 3/6,30/30 \
        --json c.json
    python experiments/contact_fidelity.py --parity --backends mjx --solver 3/6,30/30 \
        --batch 16384 --json mjx.json
    python experiments/contact_fidelity.py --compare c.json mjx.json --md parity.md

63 TGs (fidelity.parity_tgs: named, random over every gait and lift, a committed run's
elites) x the 80 noisy cells x ``--replications``; the worlds come from ``--seed``, and
each JSON carries the TG list and the worlds' fingerprint, which the compare step checks.
A setting is ``ITERS/LS[:tol=X][:ls_tol=X][:impratio=X][:cone=elliptic][@N]`` (``@N``:
on N of the TGs only). The compare step pairs C with MJX at each setting and each
engine's settings with its ``--reference`` (default 30/30) and prints PASS / FAIL.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax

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
    q = p.add_argument_group("episode parity TG by TG (issue 29)")
    q.add_argument("--parity", action="store_true", help="run the parity episodes")
    q.add_argument("--solver", default="3/6,30/30", help="comma list of settings")
    q.add_argument("--replications", type=int, default=4)
    q.add_argument("--seed", type=int, default=0, help="the worlds' key")
    q.add_argument("--random-tgs", type=int, default=48)
    q.add_argument("--elites", type=int, default=10)
    q.add_argument(
        "--tgs-from",
        default="",
        metavar="JSON",
        help="take the TG set of an earlier --parity result (its elites came from a "
        "committed run that may have been re-made since; compare needs the same TGs)",
    )
    q.add_argument("--parity-cells", default="", help="comma list of cells (default: all 80)")
    q.add_argument(
        "--batch",
        type=int,
        default=0,
        help="worlds per rollout call (default: 16384 in MJX; 320 in C, which holds a "
        "5.7 MB MjModel per world)",
    )
    q.add_argument("--threads", type=int, default=0, help="C threads (0: all cores)")
    q.add_argument("--repeat", type=int, default=1, help="rounds of the settings (timing)")
    q.add_argument("--compare", nargs="+", default=[], metavar="JSON")
    q.add_argument("--reference", default="30/30", help="each engine's converged setting")
    q.add_argument("--md", default="", help="write the compare step's tables here")
    a = p.parse_args()
    if a.compare:
        return compare(a)
    if a.parity:
        return parity(a)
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


def parity(a) -> None:
    t0 = time.time()
    solvers = [F.parse_solver(v) for v in a.solver.split(",")]
    if a.tgs_from:
        try:
            with open(a.tgs_from) as f:
                tgs = json.load(f)["tgs"]
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise SystemExit(
                f"error: --tgs-from {a.tgs_from!r}: not a --parity result with a 'tgs' list ({e})"
            ) from None
    else:
        tgs = F.parity_tgs(a.random_tgs, a.elites)
    cells = [int(c) for c in a.parity_cells.split(",")] if a.parity_cells else None
    if len(a.backends.split(",")) != 1:
        raise SystemExit("error: --parity runs one engine: --backends c or --backends mjx")
    out = F.parity_run(
        a.backends,
        solvers,
        tgs,
        replications=a.replications,
        seed=a.seed,
        cells=cells,
        batch=a.batch or (320 if a.backends == "c" else 16384),
        episode_seconds=a.seconds,
        c_threads=a.threads,
        repeat=a.repeat,
        log=lambda m: print(m, flush=True),
        checkpoint=lambda out: save(out, a.json, t0),
    )
    save(out, a.json, t0)
    print(f"{out['wall_seconds']:.0f} s on {platform.node()} ({out['devices'][0]})")


def save(out, path: str, t0: float) -> None:
    """The parity results so far, with the machine they ran on."""
    out["machine"] = platform.platform()
    out["node"] = platform.node()
    out["devices"] = [str(d) for d in jax.devices()]
    out["wall_seconds"] = time.time() - t0
    if path:  # whole or not at all: a timeout during the write keeps the last file
        with open(path + ".tmp", "w") as f:
            json.dump(out, f)
        os.replace(path + ".tmp", path)


def compare(a) -> None:
    results = []
    for path in a.compare:
        with open(path) as f:
            results.append(json.load(f))
    shared, runs = F.parity_load(results)
    blocks = []
    for ka, kb in F.parity_pairs(runs, a.reference):
        pr = F.parity_pair(shared, runs[ka], runs[kb])
        print(F.format_pair(pr, shared) + "\n", flush=True)
        blocks.append(F.format_pair(pr, shared, per_tg=True))
    if not blocks:
        raise SystemExit(f"error: nothing to compare in {a.compare} (runs: {sorted(runs)})")
    if a.md:
        head = (
            f"# Episode parity TG by TG\n\n{len(shared['tgs'])} TGs x "
            f"{len(shared['worlds']['cells'])} worlds ({shared['replications']} replications, "
            f"seed {shared['seed']}, {shared['episode_seconds']} s); from "
            f"{', '.join(a.compare)}.\n\n"
        )
        names = "\n".join(
            f"- TG {t['index']}: `{t['name']}` ({t['source']})" for t in shared["tgs"]
        )
        with open(a.md, "w") as f:
            f.write(head + "\n\n".join(blocks) + "\n\n## TGs\n\n" + names + "\n")


if __name__ == "__main__":
    main()
