"""The C path before and after its speed-ups (the C kernel, one packed callback, terrains
once per episode: docs/benchmarks.md, "The C path against bare `mujoco.rollout`"), against
bare mujoco.rollout, in one process.

Imports the source tree of an older commit as ``eetg_jax_old`` (``git archive`` into a
temporary folder, the package renamed) beside the current ``eetg_jax``, and times, in
interleaved rounds on the same worlds and threads (``bench.bare_inputs``, ``bench.BareC``):
bare mujoco.rollout in one call per episode, the old and the new open-loop TG rollouts,
bare mujoco.rollout in calls of one control step, the old and the new policy rollouts.
Prints median physics steps/s, wall-clock and CPU-time ratios (medians of the per-round
ratios) and checks that old and new return the same numbers.

    PYTHONPATH=src python experiments/c_path_before_after.py --batch 128 --seconds 5 \\
        --rounds 5 [--old 9f6ad3a] [--json out.json]

On a loaded machine the wall-clock ratios swing with the scheduler (a thread that sleeps
often, as between short calls, is favoured over one that computes for seconds); the
CPU-time ratios (``getrusage`` of the process) are the steadier figure there.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
ROOT = Path(__file__).resolve().parents[1]


def old_package(commit: str) -> Path:
    """A folder holding ``eetg_jax_old``: ``commit``'s src/eetg_jax and models/, renamed."""
    out = Path(tempfile.gettempdir()) / f"eetg_c_path_old_{commit}"
    pkg = out / "eetg_jax_old"
    if pkg.is_dir():
        return out
    tmp = Path(tempfile.mkdtemp(prefix="eetg_old_"))
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", commit, "src/eetg_jax", "models"],
        check=True,
        capture_output=True,
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(tmp)], input=archive, check=True)
    (tmp / "src" / "eetg_jax").rename(tmp / "eetg_jax_old")
    (tmp / "models").rename(tmp / "eetg_jax_old" / "models")  # model_dir's installed layout
    for f in (tmp / "eetg_jax_old").rglob("*.py"):
        text = re.sub(r"\beetg_jax\b", "eetg_jax_old", f.read_text())
        if f.name == "contact.py":  # both packages install the MJX column collider
            text = text.replace(
                'ours = getattr(entry, "__module__", None) == __name__',
                'ours = str(getattr(entry, "__module__", "")).endswith("envs.a1.contact")',
            )
        f.write_text(text)
    out.mkdir(parents=True, exist_ok=True)
    (tmp / "eetg_jax_old").rename(pkg)
    return out


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--old", default="9f6ad3a", help="the commit before (default 9f6ad3a)")
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--cell", default="uneven:10")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    sys.path.insert(0, str(old_package(args.old)))

    import importlib

    import jax
    import numpy as np

    from eetg_jax import bench  # first: the old copy accepts the collider it installs
    from eetg_jax import rollout as R
    from eetg_jax.config import EnvConfig
    from eetg_jax.envs.a1.env import A1Env

    old_rollout = importlib.import_module("eetg_jax_old.rollout")
    OldConfig = importlib.import_module("eetg_jax_old.config").EnvConfig
    OldEnv = importlib.import_module("eetg_jax_old.envs.a1.env").A1Env

    env = A1Env(EnvConfig(episode_seconds=args.seconds, backend="c"))
    env_old = OldEnv(OldConfig(episode_seconds=args.seconds, backend="c"))
    ns = argparse.Namespace(c_bare_env=args.cell, seed=0, tg="random")
    inputs = bench.bare_inputs(env, args.batch, ns)
    policy_fn, params = bench.random_policy(env, jax.random.key(1), args.batch, 0.05)
    made = {
        "old_tg": (old_rollout.make_rollout(env_old), inputs),
        "new_tg": (R.make_rollout(env), inputs),
        "old_policy": (
            old_rollout.make_rollout(env_old, policy_fn=policy_fn, params_axis=0),
            (*inputs, params),
        ),
        "new_policy": (
            R.make_rollout(env, policy_fn=policy_fn, params_axis=0),
            (*inputs, params),
        ),
    }
    compiled = {k: (f.lower(*a).compile(), a) for k, (f, a) in made.items()}
    results = {k: jax.block_until_ready(c(*a)) for k, (c, a) in compiled.items()}
    for mode in ("tg", "policy"):
        old, new = results[f"old_{mode}"], results[f"new_{mode}"]
        same = all(
            np.array_equal(np.asarray(getattr(old, f)), np.asarray(getattr(new, f)), equal_nan=True)
            for f in ("ret", "distance_x", "steps", "fell", "nan")
        )
        print(f"{mode}: old and new return the same numbers: {same}", flush=True)
    bare = bench.BareC(env, inputs)
    runs = {
        "bare_one_call": bare.one_call,
        "old_tg": lambda: jax.block_until_ready(compiled["old_tg"][0](*inputs)),
        "new_tg": lambda: jax.block_until_ready(compiled["new_tg"][0](*inputs)),
        "bare_per_step": bare.per_step,
        "old_policy": lambda: jax.block_until_ready(compiled["old_policy"][0](*inputs, params)),
        "new_policy": lambda: jax.block_until_ready(compiled["new_policy"][0](*inputs, params)),
    }
    for fn in runs.values():
        fn()
    wall: dict[str, list[float]] = {k: [] for k in runs}
    cpu: dict[str, list[float]] = {k: [] for k in runs}
    load = [os.getloadavg()[0]]
    for _ in range(args.rounds):
        for k, fn in runs.items():
            c0, t0 = cpu_s(), time.perf_counter()
            fn()
            wall[k].append(time.perf_counter() - t0)
            cpu[k].append(cpu_s() - c0)
        load.append(os.getloadavg()[0])

    def ratio(times, project, base):
        return statistics.median(b / q for b, q in zip(times[base], times[project], strict=True))

    steps = bare.physics_steps
    out = {
        "batch": args.batch,
        "seconds": args.seconds,
        "rounds": args.rounds,
        "threads": bare.threads,
        "cell": args.cell,
        "old": args.old,
        "load_1min": load,
        "steps_per_s": {k: steps / statistics.median(v) for k, v in wall.items()},
        "wall_s": wall,
        "cpu_s": cpu,
        "ratios": {},
    }
    print(
        f"batch {args.batch}, {args.seconds} s, {bare.threads} threads, {args.rounds} rounds, "
        f"1-min load {min(load):.1f}-{max(load):.1f}"
    )
    for k in runs:
        print(f"  {k:14s} {out['steps_per_s'][k]:9,.0f} physics steps/s (median wall)")
    for project, base in (
        ("old_tg", "bare_one_call"),
        ("new_tg", "bare_one_call"),
        ("old_policy", "bare_per_step"),
        ("new_policy", "bare_per_step"),
    ):
        w, c = ratio(wall, project, base), ratio(cpu, project, base)
        out["ratios"][f"{project}/{base}"] = {"wall": w, "cpu": c}
        print(f"  {project} / {base}: wall {w:.3f}, cpu time {c:.3f}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
