"""ARS over a whole run: did its steps add up, or walk at random? (docs/choices.md, "At the
small budgets ARS's steps do not add up")

For each finished grid run: theta_0, the policy ARS started from (``phase.start`` with the
run's own key, as ``run_phases`` calls it), theta_T, the last checkpoint's, and the steps'
norms the history logs (``ars/update_norm``, the mean of a chunk's iterations). If the
steps followed one gradient, |theta_T - theta_0| would approach their path length
sum |step|; if each step's direction is independent of the others (drift), it is
sqrt(sum |step|^2), the random walk's. The ratio displacement / random walk is 1 for drift
and grows as sqrt(iterations) for a steady signal; a consistent component of a fraction f
of each step adds f x path in quadrature.

Beside it, from the run's fixed evaluation set (``fixed_eval/gain_over_tg``: the mean
policy minus its TGs alone on the same 80 episodes), the gain's peak and its last value.

    python experiments/ars_drift.py results/learning_curve/eetg-small-x0.01-s0 ... \\
        [--json results/learning_curve/ars_drift.json]
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

from eetg_jax import driver
from eetg_jax.algorithms.registry import ALGORITHMS
from eetg_jax.run_io import phase_keys


def drift(run: Path) -> dict:
    name, cfg = driver.load_run_config(run)
    algo = ALGORITHMS[name]
    pieces = algo.build(cfg)
    state = driver.restore_state(run, cfg, pieces, name)
    phases = algo.make_phases(cfg, pieces)
    p = next(i for i, ph in enumerate(phases) if ph.name == "ars")
    theta0 = np.asarray(phases[p].start(phase_keys(cfg.seed, p)[1], state).ars.policy_params, float)
    theta = np.asarray(state.ars.policy_params, float)
    with open(run / "history.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["phase"] == "ars"]
    if not rows or rows[0].get("ars/update_norm", "") == "":
        raise SystemExit(f"error: {run}: its history has no ars/update_norm")
    steps = np.array([float(r["ars/update_norm"]) for r in rows])
    k = cfg.ars_chunk  # each chunk's logged norm stands for its k iterations
    disp = float(np.linalg.norm(theta - theta0))
    walk = float(np.sqrt(k * np.sum(steps**2)))
    gains = [
        (int(r["evaluations"]), float(r["fixed_eval/gain_over_tg"]))
        for r in rows
        if r.get("fixed_eval/gain_over_tg", "") != ""
    ]
    peak = max(gains, key=lambda g: g[1]) if gains else None
    return {
        "run": str(run),
        "iterations": k * len(rows),
        "displacement": disp,
        "path": float(k * steps.sum()),
        "random_walk": walk,
        "displacement_over_random_walk": disp / walk,
        "fixed_gain_peak": None if peak is None else {"episodes": peak[0], "gain": peak[1]},
        "fixed_gain_last": None if not gains else {"episodes": gains[-1][0], "gain": gains[-1][1]},
    }


def markdown(rows: list[dict]) -> str:
    out = [
        "| run | ARS iterations | displacement | path | random walk | displacement / random "
        "walk | fixed-set gain: peak (at episode) | last |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        pk, last = r["fixed_gain_peak"], r["fixed_gain_last"]
        gain = f"{pk['gain']:+.2f} ({pk['episodes']:,}) | {last['gain']:+.2f}" if pk else "- | -"
        out.append(
            f"| `{Path(r['run']).name}` | {r['iterations']:,} | {r['displacement']:.3f} | "
            f"{r['path']:.2f} | {r['random_walk']:.3f} | "
            f"{r['displacement_over_random_walk']:.3f} | {gain} |"
        )
    return "\n".join(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--json", type=Path, default=None, help="write the rows here")
    a = p.parse_args(argv)
    rows = [drift(r) for r in a.runs]
    print(markdown(rows))
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
