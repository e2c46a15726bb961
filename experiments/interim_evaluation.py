"""Evaluates the last checkpoint of an unfinished run, as `evaluate` does (80 cells x R noisy
replications, the policy and the elite TGs alone on the same draws), without touching the
run: the evaluation runs on a copy, and one file is written into the run directory,
`interim_evaluation_<phase>-<chunks done>.json`. The finished run still writes its own
evaluation.json; experiments/readme_results.py quotes the interim files beside it.

    python experiments/interim_evaluation.py results/eetg-paper-s0 [--replications 20]

``--set KEY=VALUE`` re-scores under other settings (e.g. ``env.backend=c``, the solver)
and adds them to the file's name, so the run's own interim evaluation stays.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

from eetg_jax import driver
from eetg_jax.config import apply_overrides
from eetg_jax.run_io import read_history
from eetg_jax.utils import enable_compile_cache, machine


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir", type=Path)
    p.add_argument("--replications", type=int, default=None, help="default: the run's config")
    p.add_argument("--machine", default=None, help="how to name this machine in the file")
    p.add_argument("--set", action="append", default=[], help="config override KEY=VALUE")
    args = p.parse_args()
    enable_compile_cache()
    rows = read_history(args.run_dir)
    last = rows[-1]
    phase = last["phase"]
    done = sum(1 for r in rows if r["phase"] == phase)
    planned = driver.load_run_config(args.run_dir)[1]  # its me_plan / ars_plan: chunks
    cfg = apply_overrides(planned, args.set) if args.set else None
    tag = "".join("_" + s.replace("env.", "").replace("=", "-") for s in args.set)
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / args.run_dir.name
        shutil.copytree(args.run_dir, copy)
        t0 = time.time()
        driver.evaluate_run(copy, replications=args.replications, cfg=cfg)
        wall = time.time() - t0
        out = json.loads((copy / "evaluation.json").read_text())
    # evaluation.json names the machine it ran on (this one); --machine adds a label that
    # experiments/readme_results.py quotes (utils.machine_name). Files before this held
    # the label string alone, which the reader still takes.
    here = out.pop("machine", None) or machine()
    # Chunks planned for the phase, where the config plans it this way (EETG's does).
    plan_of = {"map_elites": "me_plan", "ars": "ars_plan"}
    plans = {ph: getattr(planned, f)()[0] for ph, f in plan_of.items() if hasattr(planned, f)}
    out = {
        "checkpoint": {"phase": phase, "chunks_done": done, "chunks_planned": plans.get(phase)},
        "episodes_done": int(last["evaluations"]),
        "machine": {**here, "name": args.machine} if args.machine else here,
        "evaluation_seconds": round(wall, 1),
        "overrides": args.set,
        # made by this tree's contact, whatever the run was trained on (docs/choices.md,
        # "Contact")
        "contact": "columns + ramp",
        **out,
    }
    path = args.run_dir / f"interim_evaluation_{phase}-{done}{tag}.json"
    path.write_text(json.dumps(out, indent=2))
    print(path)


if __name__ == "__main__":
    main()
