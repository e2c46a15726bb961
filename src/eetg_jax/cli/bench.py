"""``bench``: MJX physics steps/s and episodes/s against batch size, a MuJoCo C
reference on the same model, and a contact-solver fall-through check (eetg_jax.bench)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from eetg_jax import bench
from eetg_jax.cli.common import SEED, Parser, add_set, float_in, int_in, out_file


def _int_list(s: str) -> list[int]:
    try:
        vals = [int(v) for v in s.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{s!r} is not a comma-separated list of integers"
        ) from None
    if not vals or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"{s!r}: give positive integers")
    return vals


def build_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="eetg_jax bench",
        description="MJX and MuJoCo C backend physics steps/s and episodes/s against batch "
        "size, the C backend against bare mujoco.rollout on the same worlds and threads, a "
        "MuJoCo C reference on the same model, and a contact-solver fall-through check.",
        epilog="Each batch size and solver setting is one compile (20-60 s on a GPU). GPU "
        "example (4 compiles): --batch-sizes 16384 --fall-through --solver-iterations 1,2 "
        "--fall-batch 4096 --repeats 3 --no-compile-cache --json bench_gpu.json",
    )
    p.add_argument(
        "--batch-sizes",
        type=_int_list,
        default=[16, 64],
        help="worlds per call, comma-separated (default 16,64; on a GPU e.g. "
        "1024,2048,4096,8192,16384); each size is one compile",
    )
    p.add_argument(
        "--policy-batch-sizes",
        type=_int_list,
        default=None,
        help="batch sizes of the policy rollouts (default: --batch-sizes)",
    )
    p.add_argument(
        "--rollouts",
        default="tg,policy",
        help="which MJX rollouts: tg (open loop), policy (random MLP per world), "
        "comma-separated, or none (default tg,policy)",
    )
    p.add_argument(
        "--backends",
        default="mjx,c",
        help="which rollout backends to time, comma-separated: mjx, c (default mjx,c)",
    )
    p.add_argument(
        "--c-batch-sizes",
        type=_int_list,
        default=None,
        help="batch sizes of the C backend's rollouts (default: --batch-sizes)",
    )
    p.add_argument(
        "--seconds",
        type=float_in("--seconds", 0.0, 600.0, lo_open=True),
        default=1.0,
        help="episode length in seconds (default 1.0)",
    )
    p.add_argument(
        "--repeats",
        type=int_in("--repeats", 1, 1000),
        default=2,
        help="timed calls per measurement; best and median kept (default 2)",
    )
    p.add_argument(
        "--tg",
        default="random",
        help="TG of every MJX world: 'random' (uniform over the TG ranges, default) or a "
        "spec like swing=0.04,lift=0.04,gait=trot; the C reference uses the spec, or "
        f"{bench.STEP_TG} when random",
    )
    p.add_argument(
        "--policy-noise",
        type=float_in("--policy-noise", 0.0, 10.0),
        default=0.05,
        help="std of the noise added to the MLP's initial weights (default 0.05)",
    )
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument(
        "--c-env", default="uneven:19", help="cell of the MuJoCo C reference (default uneven:19)"
    )
    p.add_argument(
        "--c-min-steps",
        type=int_in("--c-min-steps", 1, 10**9),
        default=20000,
        help="MuJoCo C: repeat episodes until this many physics steps (default 20000)",
    )
    p.add_argument("--no-c", action="store_true", help="skip the MuJoCo C reference")
    p.add_argument(
        "--c-bare-batch-sizes",
        type=_int_list,
        default=None,
        help="with --backends c: batch sizes at which the C path is timed against bare "
        "mujoco.rollout on the same worlds and threads (default: --c-batch-sizes)",
    )
    p.add_argument(
        "--c-bare-env",
        default="uneven:10",
        help="cell of the bare-C comparison's worlds, each with parameter noise (default "
        "uneven:10)",
    )
    p.add_argument(
        "--c-bare-rounds",
        type=int_in("--c-bare-rounds", 1, 1000),
        default=5,
        help="interleaved rounds of the bare-C comparison; medians reported (default 5)",
    )
    p.add_argument(
        "--no-c-bare", action="store_true", help="skip the comparison with bare mujoco.rollout"
    )
    p.add_argument(
        "--fall-through", action="store_true", help="run the contact-solver fall-through check"
    )
    p.add_argument(
        "--solver-iterations",
        type=_int_list,
        default=[1, 2, 4],
        help="solver iteration counts of the fall-through check (default 1,2,4)",
    )
    p.add_argument(
        "--fall-batch",
        type=int_in("--fall-batch", 1, 1 << 24),
        default=None,
        help="worlds of the fall-through check (default: the largest batch size)",
    )
    p.add_argument(
        "--fall-random",
        action="store_true",
        help="fall-through check: every third world runs a random TG (hardest landings)",
    )
    p.add_argument(
        "--fall-tol",
        type=float_in("--fall-tol", 0.0, 1.0),
        default=0.015,
        help="a foot centre this far below the terrain counts as fallen through (m, default 0.015)",
    )
    p.add_argument(
        "--find-max-batch",
        action="store_true",
        help="GPU only: double the TG-only batch from twice the largest size until out of memory",
    )
    p.add_argument(
        "--max-batch-cap",
        type=int_in("--max-batch-cap", 1, 1 << 30),
        default=1 << 20,
        help="stop --find-max-batch here (default 1048576)",
    )
    p.add_argument(
        "--no-compile-cache",
        action="store_true",
        help="turn the persistent compile cache off, so compile times are real compiles",
    )
    add_set(p, "EnvConfig override, e.g. ls_iterations=5")
    p.add_argument(
        "--json",
        metavar="PATH",
        type=out_file("--json", (".json",)),
        help="write every number, the config and versions as JSON",
    )
    return p


def _names(option: str, value: str, allowed: tuple[str, ...]) -> None:
    names = [n for n in value.split(",") if n]
    bad = [n for n in names if n not in allowed]
    if not names or bad:
        raise ValueError(f"{option} {value!r}: give a comma list of {', '.join(allowed)}")


def check_args(args) -> None:
    """ValueError for a bad --tg, --c-env, --backends, --rollouts or --set (before any compile)."""
    from eetg_jax import tg
    from eetg_jax.config import EnvConfig, apply_overrides
    from eetg_jax.envs.a1 import terrain

    if args.tg != "random":
        tg.parse_tg(args.tg)
    terrain.parse_env(args.c_env)
    terrain.parse_env(args.c_bare_env)
    _names("--backends", args.backends, ("mjx", "c"))
    if args.rollouts != "none":
        _names("--rollouts", args.rollouts, ("tg", "policy", "none"))
    apply_overrides(EnvConfig(episode_seconds=args.seconds), args.set or [])


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """CLI entry point (``python -m eetg_jax bench``); prints a table, writes --json."""
    args = build_parser().parse_args(argv)
    check_args(args)
    from eetg_jax.utils import Stages

    with Stages("bench") as stages:
        result = bench.run(args, status=stages.stage)
    print(bench.report(result))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
        print(f"wrote {args.json}")
    return result
