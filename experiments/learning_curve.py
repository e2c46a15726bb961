"""EETG's learning curve over budgets and seeds: where does the residual policy start to pay
off over its TGs alone? (results/learning_curve/NOTE.md)

    python experiments/learning_curve.py run --scales 0.0004,0.002,0.01 --seeds 0,1,2 \\
        --root results/learning_curve --max-minutes 50
    python experiments/learning_curve.py summary --root results/learning_curve

``run`` trains ``eetg --budget-scale S --seed n`` for every scale and seed into
ROOT/eetg-small-xS-sn (the small preset's settings, Table I's budgets times S, so the TG to
policy ratio is the paper's; the training curve's fixed set after every
``--fixed-eval-every``-th chunk), one after the other, resuming a run cut short (``--reuse``)
and stopping at a chunk boundary when ``--max-minutes`` is spent: call it again to go on.
Each finished run is evaluated with the paper's protocol (80 cells x R noisy replications,
the policy beside its TGs alone on the same noise draws).

``summary`` reads the finished runs: per scale and type, the policy's gain over the TG
alone (the per-seed difference of medians averaged over seeds, its 95 % paired t-interval
over seeds, claims.policy_gain), written to ROOT/curve.json and drawn as ROOT/curve.png;
experiments/readme_results.py quotes curve.json in the README.
"""

from __future__ import annotations

import argparse
import datetime
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOTAL_PAPER_EPISODES = 4_992_000  # EETG's Table I budget (384,000 TG + 4,608,000 policy)


def run_dir(root: Path, scale: float, seed: int) -> Path:
    return root / f"eetg-small-x{scale:g}-s{seed}"


def run(a) -> int:
    root = Path(a.root)
    root.mkdir(parents=True, exist_ok=True)
    deadline = time.time() + 60 * a.max_minutes if a.max_minutes else None
    for scale in _floats(a.scales):
        for seed in _ints(a.seeds):
            d = run_dir(root, scale, seed)
            if (d / "summary.json").exists() and (d / "evaluation.npz").exists():
                continue
            left = None if deadline is None else (deadline - time.time()) / 60
            if left is not None and left < 1:
                print(f"time is spent: {d.name} and later runs are left for the next call")
                return 3
            cmd = [sys.executable, "-m", "eetg_jax", "eetg", "--budget-scale", f"{scale:g}"]
            cmd += ["--seed", str(seed), "--run-dir", str(d), "--reuse", "--no-progress"]
            cmd += [f"--set=fixed_eval_every={a.fixed_eval_every}"]
            cmd += [f"--set={s}" for s in a.set]
            if left is not None:
                cmd += ["--max-minutes", f"{left:.1f}"]
            print(" ".join(cmd), flush=True)
            t0 = time.time()
            rc = subprocess.call(cmd)
            print(f"{d.name}: exit {rc} after {time.time() - t0:.0f} s", flush=True)
            if rc != 0:
                return rc
            if not (d / "summary.json").exists():  # stopped at a chunk for --max-minutes
                print(f"time is spent: {d.name} continues in the next call")
                return 3
    return 0


def finished(root: Path) -> dict[float, list[Path]]:
    """Scale -> the finished, evaluated runs under root (by seed)."""
    out: dict[float, list[Path]] = {}
    for d in sorted(root.glob("eetg-small-x*-s*")):
        if not (d / "summary.json").exists() or not (d / "evaluation.npz").exists():
            continue
        scale = float(d.name.split("-x", 1)[1].rsplit("-s", 1)[0])
        out.setdefault(scale, []).append(d)
    return dict(sorted(out.items()))


def summary(a) -> int:
    import numpy as np

    from eetg_jax import claims
    from eetg_jax.utils import machine, machine_name

    root = Path(a.root)
    points = []
    for scale, runs in finished(root).items():
        summ = [json.loads((r / "summary.json").read_text()) for r in runs]
        evs = [np.load(r / "evaluation.npz") for r in runs]
        pol = np.stack([e["returns"] for e in evs])
        alone = np.stack([e["tg_only"] for e in evs])
        eps = [s["episodes"] for s in summ]
        point = {
            "scale": scale,
            "runs": [str(r.relative_to(ROOT)) if r.is_relative_to(ROOT) else str(r) for r in runs],
            "seeds": len(runs),
            "replications": int(pol.shape[2]),
            "episodes": {
                k: int(np.mean([e[k] for e in eps]))
                for k in ("tg_optimisation", "policy_optimisation", "total")
            },
            "devices": sorted({str(s.get("device", "?")) for s in summ}),
            # the runs' own machines, where their summary.json names one
            "machines": sorted({machine_name(s["machine"]) for s in summ if "machine" in s}),
            "gains": claims.policy_gain(pol, alone) if len(runs) >= 2 else None,
        }
        points.append(point)
    if not points:
        raise SystemExit(f"error: no finished run under {root} (run `learning_curve.py run`)")
    commit = _commit()
    out = {
        "kind": "eetg-learning-curve",
        "date": datetime.date.today().isoformat(),
        "commit": commit,
        "machine": machine(),  # where the summary ran; each point's "machines", its runs'
        "command": "python experiments/learning_curve.py summary --root " + a.root,
        "points": points,
    }
    (root / "curve.json").write_text(json.dumps(out, indent=1, default=_num) + "\n")
    _figure(out, root / "curve.png")
    for p in points:
        g = p["gains"]
        line = (
            "; ".join(f"{x['type']} {x['gain']:+.2f} [{x['lo']:+.2f}, {x['hi']:+.2f}]" for x in g)
            if g
            else "one seed"
        )
        print(f"x{p['scale']:g} ({p['episodes']['total']:,} episodes, {p['seeds']} seeds): {line}")
    return 0


def _figure(curve: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    pts = [p for p in curve["points"] if p["gains"]]
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for t, name in enumerate(("slope", "stairs", "uneven", "beam")):
        x = [p["episodes"]["total"] * (1 + 0.04 * (t - 1.5)) for p in pts]  # dodge
        g = [p["gains"][t] for p in pts]
        y = [v["gain"] for v in g]
        err = [[v["gain"] - v["lo"] for v in g], [v["hi"] - v["gain"] for v in g]]
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=name)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xscale("log")
    # a tick at each budget measured (a span inside one decade has no major tick to label)
    ax.xaxis.set_major_locator(
        matplotlib.ticker.FixedLocator([p["episodes"]["total"] for p in pts])
    )
    ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:,.0f}"))
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())  # the labels overlapped
    ax.set_xlabel(f"training episodes (TG + policy; the paper's EETG: {TOTAL_PAPER_EPISODES:,})")
    ax.set_ylabel("policy - TG alone, median return")
    seeds = sorted({p["seeds"] for p in pts})
    ax.set_title(
        "EETG: the policy's gain over its TGs, 95 % paired t over "
        f"{'/'.join(map(str, seeds))} seeds",
        fontsize=9,
    )
    ax.legend(fontsize=8)
    fig.text(
        0.01,
        0.005,
        f"{curve['date']}, commit {curve['commit']}, "
        f"{', '.join(pts[0]['devices']) if pts else ''}; experiments/learning_curve.py",
        fontsize=6,
    )
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    fig.savefig(path)
    plt.close(fig)


def _commit() -> str:
    try:
        return subprocess.check_output(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True
        ).strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _num(v):
    return float(v) if hasattr(v, "__float__") else str(v)


def _floats(s: str) -> list[float]:
    try:
        out = [float(v) for v in s.split(",") if v]
    except ValueError:
        raise SystemExit(f"error: --scales {s!r}: expected a comma list of numbers") from None
    if not out or any(not v > 0 for v in out):
        raise SystemExit(f"error: --scales {s!r}: every scale must be > 0")
    return out


def _ints(s: str) -> list[int]:
    try:
        return [int(v) for v in s.split(",") if v]
    except ValueError:
        raise SystemExit(f"error: --seeds {s!r}: expected a comma list of integers") from None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="train and evaluate the runs (resumable)")
    r.add_argument("--scales", default="0.0004,0.002,0.01")
    r.add_argument("--seeds", default="0,1,2")
    r.add_argument("--root", default="results/learning_curve")
    r.add_argument("--max-minutes", type=float, default=0.0, help="0: no limit")
    r.add_argument(
        "--fixed-eval-every",
        type=int,
        default=10,
        help="the training curve's fixed set after every N-th chunk (default 10: at x0.01's "
        "360 ARS chunks every chunk would add 60 %% to the policy phase's episodes; the "
        "curve's points come from the final evaluation, not from these)",
    )
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    s = sub.add_parser("summary", help="curve.json and curve.png from the finished runs")
    s.add_argument("--root", default="results/learning_curve")
    a = p.parse_args(argv)
    return run(a) if a.cmd == "run" else summary(a)


if __name__ == "__main__":
    sys.exit(main())
