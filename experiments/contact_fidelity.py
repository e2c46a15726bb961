"""Contact fidelity table (docs/choices.md, "Contact"; docs/benchmarks.md, "Contact
fidelity"): the project's terrain against exact geometry.

    python experiments/contact_fidelity.py --backends c,mjx --solvers training,converged \\
        --json results/contact_fidelity.json

Prints one markdown row per (world, TG, engine, solver) as it goes, then the MJX-vs-C
gaps; ``--json`` keeps every row (src/eetg_jax/fidelity.py says what each world is).

Episode parity TG by TG (docs/benchmarks.md, "Episode parity TG by TG"), each engine in its
own process, then a compare step:

    python experiments/contact_fidelity.py --parity --backends c --solver 3/6,30/30 \
        --json c.json
    python experiments/contact_fidelity.py --parity --backends mjx --solver 3/6,30/30 \
        --batch 16384 --json mjx.json
    python experiments/contact_fidelity.py --compare c.json mjx.json --md parity.md

63 TGs (eetg_jax.parity.parity_tgs: named, random over every gait and lift, and the elites
of a committed run, ``--elites-from``) x the 80 noisy cells x ``--replications``; the
worlds come from ``--seed``, and each JSON carries the TG list and the worlds'
fingerprint, which the compare step checks.
A setting is ``ITERS/LS[:tol=X][:ls_tol=X][:impratio=X][:cone=elliptic][@N]`` (``@N``:
on N of the TGs only). The compare step pairs C with MJX at each setting and each
engine's settings with its ``--reference`` (default 30/30) and prints PASS / FAIL.

Knife-edge TGs: where the files hold two or more runs of one engine (other settings, or the
same setting from another file, e.g. another machine), a TG whose fall fraction on some type
changes by more than ``KNIFE_EDGE`` between them is listed as knife-edge in that engine
(its index, parameters and fall fractions per run). Such a TG's outcome turns on details
other than the engine (the solver's cap, rounding), so an MJX-vs-C gap on it says little
about the engines: each MJX-vs-C pair is judged again on the TGs where both engines agree
with themselves, with a verdict line that counts the knife-edge TGs it left out. The full
pairs above it stay as they were: nothing is hidden, only judged apart.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections import Counter
from pathlib import Path

import jax
import numpy as np

from eetg_jax import fidelity as F
from eetg_jax import parity as P
from eetg_jax.envs.a1 import terrain
from eetg_jax.utils import machine, machine_name

# The committed run whose elites join the parity TG set (its genotypes: one elite per cell).
ELITES = Path(__file__).resolve().parents[1] / "results/eetg-small-s0/transfer.npz"
# A TG is knife-edge in an engine where its fall fraction on a type moves by more than
# this between two runs of that engine: the same bound as the per-TG parity criterion.
KNIFE_EDGE = P.TG_GAP_MAX
KNIFE_HEAD = "## Knife-edge TGs"
ENGINE_NAMES = {"c": "C", "mjx": "MJX"}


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
    q = p.add_argument_group("episode parity TG by TG (docs/benchmarks.md)")
    q.add_argument("--parity", action="store_true", help="run the parity episodes")
    q.add_argument("--solver", default="3/6,30/30", help="comma list of settings")
    q.add_argument("--replications", type=int, default=4)
    q.add_argument("--seed", type=int, default=0, help="the worlds' key")
    q.add_argument("--random-tgs", type=int, default=48)
    q.add_argument("--elites", type=int, default=10)
    q.add_argument(
        "--elites-from",
        default=str(ELITES),
        metavar="NPZ",
        help="the run whose elites join the TG set (its transfer.npz; default: %(default)s)",
    )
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
                    "machine": machine(),
                },
                f,
                indent=1,
            )


def parity(a) -> None:
    t0 = time.time()
    solvers = [P.parse_solver(v) for v in a.solver.split(",")]
    if a.tgs_from:
        try:
            with open(a.tgs_from) as f:
                tgs = json.load(f)["tgs"]
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise SystemExit(
                f"error: --tgs-from {a.tgs_from!r}: not a --parity result with a 'tgs' list ({e})"
            ) from None
    else:
        tgs = P.parity_tgs(a.random_tgs, a.elites, elites=a.elites_from)
    cells = [int(c) for c in a.parity_cells.split(",")] if a.parity_cells else None
    if len(a.backends.split(",")) != 1:
        raise SystemExit("error: --parity runs one engine: --backends c or --backends mjx")
    out = P.parity_run(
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
    out["machine"] = machine()  # older files: platform.platform(), a string
    out["node"] = platform.node()
    out["devices"] = [str(d) for d in jax.devices()]
    out["wall_seconds"] = time.time() - t0
    if path:  # whole or not at all: a timeout during the write keeps the last file
        with open(path + ".tmp", "w") as f:
            json.dump(out, f)
        os.replace(path + ".tmp", path)


def engine_runs(paths: list[str], results: list[dict]) -> dict[str, list[dict]]:
    """Every run of every file, per engine, each with a label, its file and machine. The
    same (engine, setting) in two files stays two runs here (parity_load keeps the last):
    a repeat on another machine is what shows a knife edge. Those get the file's name in
    their label."""
    count = Counter((r["backend"], r["solver"]) for res in results for r in res["runs"])
    out: dict[str, list[dict]] = {}
    for path, res in zip(paths, results, strict=True):
        for r in res["runs"]:
            label = f"{r['backend']} {r['solver']}"
            if count[(r["backend"], r["solver"])] > 1:
                label += f" [{Path(path).name}]"
            where = machine_name(res.get("machine", "?"))
            if res.get("node"):
                where += f", node {res['node']}"
            out.setdefault(r["backend"], []).append(
                {
                    "label": label,
                    "file": path,
                    "machine": where,
                    "run": r,
                    "repeated": count[(r["backend"], r["solver"])] > 1,
                }
            )
    return out


def knife_edges(shared: dict, runs: list[dict]) -> dict:
    """TGs whose fall fraction on some type changes by more than KNIFE_EDGE between runs
    of one engine (``runs``: engine_runs' list for it). Returns the TGs two or more runs
    have ("checked"), and per knife-edge TG its fall fractions per run label
    ("tgs": {tg: {label: [per type]}}) and its largest change ("change": {tg: (gap, type)})."""
    types = np.asarray(shared["worlds"]["env_type"])
    present = [t for t in range(terrain.NUM_TYPES) if (types == t).any()]
    fall: dict[int, dict[str, np.ndarray]] = {}
    for e in runs:
        for p in e["run"]["per_tg"]:
            fall.setdefault(p["tg"], {})[e["label"]] = P.tg_stats(p, types, present)["fall"]
    checked = sorted(tg for tg, per in fall.items() if len(per) >= 2)
    edges, change = {}, {}
    for tg in checked:
        spread = np.ptp(np.stack(list(fall[tg].values())), axis=0)  # per type
        if spread.max() > KNIFE_EDGE:
            edges[tg] = fall[tg]
            t = int(np.argmax(spread))
            change[tg] = (float(spread[t]), terrain.ENV_TYPES[present[t]])
    return {
        "checked": checked,
        "tgs": edges,
        "change": change,
        "types": [terrain.ENV_TYPES[t] for t in present],
    }


def format_knife_edges(engine: str, runs: list[dict], k: dict, shared: dict) -> str:
    """Markdown: the engine's runs and its knife-edge TGs with their fall fractions."""
    name, n_all = ENGINE_NAMES.get(engine, engine), len(shared["tgs"])
    labels = [e["label"] for e in runs]
    lines = [
        f"### {name}: {len(k['tgs'])} of {n_all} TGs knife-edge "
        f"(of the {len(k['checked'])} TGs that two or more of its runs have)",
        "",
        "Runs: "
        + "; ".join(f"{e['label']} ({Path(e['file']).name}, {e['machine']})" for e in runs)
        + ".",
    ]
    if not k["tgs"]:
        lines += ["", f"No TG's fall fraction moves by more than {KNIFE_EDGE} on any type."]
        return "\n".join(lines)
    lines += [
        "",
        f"Fall fraction per run ({' / '.join(k['types'])}; - where the run lacks the TG), "
        "and the largest change between runs:",
        "",
        f"| TG | parameters | {' | '.join(labels)} | largest change |",
        "|---|---|" + "---|" * len(labels) + "---|",
    ]
    for tg, per in k["tgs"].items():
        cells = [" / ".join(f"{v:.2f}" for v in per[x]) if x in per else "-" for x in labels]
        gap, where = k["change"][tg]
        lines.append(
            f"| {tg} | `{shared['tgs'][tg]['name']}` | {' | '.join(cells)} | {gap:.2f} ({where}) |"
        )
    return "\n".join(lines)


def _without(run: dict, tgs) -> dict:
    return {**run, "per_tg": [p for p in run["per_tg"] if p["tg"] not in tgs]}


def knife_tally(knives: dict, n_all: int) -> str:
    """ "5 of 63 TGs knife-edge in C, 1 in MJX (of the 16 TGs it ran twice or more)"."""
    parts = []
    for engine in ("c", "mjx"):
        name, k = ENGINE_NAMES[engine], knives.get(engine)
        if k is None:
            parts.append(f"{name} not checked (one run)")
            continue
        first = not any(p[0].isdigit() for p in parts)
        n = f"{len(k['tgs'])} of {n_all} TGs knife-edge" if first else str(len(k["tgs"]))
        of = len(k["checked"])
        parts.append(
            f"{n} in {name}" + ("" if of == n_all else f" (of the {of} TGs it ran twice or more)")
        )
    return ", ".join(parts)


def judged_apart(shared: dict, runs: dict, pairs, knives: dict) -> tuple[list[str], list[str]]:
    """Each MJX-vs-C pair again on the TGs where both engines agree with themselves (no TG
    knife-edge in either): its per-type table and bounds, and a verdict line that counts
    the knife-edge TGs left out."""
    excluded = set().union(*(set(k["tgs"]) for k in knives.values()))
    tally = knife_tally(knives, len(shared["tgs"])) + ", judged on the rest"
    blocks, verdicts = [], []
    for ka, kb in pairs:
        if {ka[0], kb[0]} != {"mjx", "c"}:
            continue
        both = {p["tg"] for p in runs[ka]["per_tg"]} & {p["tg"] for p in runs[kb]["per_tg"]}
        left = both - excluded
        pair = f"{ka[0]} {ka[1]} against {kb[0]} {kb[1]}"
        if not left:
            verdicts.append(f"- {pair}: no TG left to judge ({tally}).")
            continue
        pr = P.parity_pair(shared, _without(runs[ka], excluded), _without(runs[kb], excluded))
        blocks.append(P.format_pair(pr, shared))
        failed = [c for c, ok in pr["checks"].items() if not ok]
        verdicts.append(
            f"- {pair}: **{'PASS' if pr['passed'] else 'FAIL'}** on {len(left)} of its "
            f"{len(both)} TGs, {len(both) - len(left)} knife-edge left out ({tally})"
            + (f"; fails: {'; '.join(failed)}" if failed else "")
            + "."
        )
    return blocks, verdicts


def knife_section(shared: dict, runs: dict, pairs, by_engine: dict) -> list[str]:
    """Markdown blocks: each engine's knife-edge TGs, then MJX against C judged apart."""
    knives = {e: knife_edges(shared, r) for e, r in by_engine.items() if len(r) >= 2}
    out = [
        f"{KNIFE_HEAD}\n\nA TG is knife-edge in an engine where its fall fraction on some type "
        f"changes by more than {KNIFE_EDGE} between two runs of that engine (another solver "
        "setting, or the same one from another file or machine): its outcome turns on "
        "more than the engine, so MJX is judged against C again without it."
    ]
    out += [format_knife_edges(e, by_engine[e], k, shared) for e, k in knives.items()]
    if not knives:
        out.append("No engine has two runs here: knife-edge TGs not looked for.")
    repeated = [e["label"] for r in by_engine.values() for e in r if e["repeated"]]
    if repeated:  # parity_load keeps the last file's run of a setting, for the pairs
        out.append(
            "Settings in several files: the pairs above use the last file's run; this "
            "listing has each (" + ", ".join(repeated) + ")."
        )
    judged, verdicts = judged_apart(shared, runs, pairs, knives)
    if verdicts:
        out.append(
            "## MJX against C on the TGs where each engine agrees with itself\n\n"
            + "\n".join(verdicts)
        )
        out += judged
    return out


def compare(a) -> None:
    results = []
    for path in a.compare:
        with open(path) as f:
            results.append(json.load(f))
    shared, runs = P.parity_load(results)
    pairs = P.parity_pairs(runs, a.reference)
    blocks = []
    for ka, kb in pairs:
        pr = P.parity_pair(shared, runs[ka], runs[kb])
        print(P.format_pair(pr, shared) + "\n", flush=True)
        blocks.append(P.format_pair(pr, shared, per_tg=True))
    if not blocks:
        raise SystemExit(f"error: nothing to compare in {a.compare} (runs: {sorted(runs)})")
    knife = knife_section(shared, runs, pairs, engine_runs(a.compare, results))
    print("\n\n".join(knife) + "\n", flush=True)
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
            f.write(head + "\n\n".join(blocks + knife) + "\n\n## TGs\n\n" + names + "\n")


if __name__ == "__main__":
    main()
