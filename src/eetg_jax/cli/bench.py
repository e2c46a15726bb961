"""``bench``: MJX physics steps/s and episodes/s against batch size, a MuJoCo C
reference on the same model, and a contact-solver fall-through check (eetg_jax.bench)."""

from __future__ import annotations

import argparse
import json
import os
from typing import Any

from eetg_jax import bench
from eetg_jax.cli.common import (
    SEED,
    Parser,
    add_distributed_args,
    add_set,
    float_in,
    int_in,
    out_file,
    start_processes,
)


def _core_list(s: str) -> list[int]:
    """argparse type of --cpu-cores: cores this process may use."""
    try:
        cores = [int(v) for v in s.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r} is not a comma-separated list of cores") from None
    allowed = sorted(os.sched_getaffinity(0))
    bad = [c for c in cores if c not in allowed]
    if not cores or bad:
        raise argparse.ArgumentTypeError(
            f"{s!r}: cores {bad or 'none'} not available; allowed: {','.join(map(str, allowed))}"
        )
    return cores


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
        default=None,
        help="which rollout backends to time, comma-separated: mjx, c (default mjx,c; "
        "--scaling: env.backend=auto)",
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
    g = p.add_argument_group(
        "scaling over processes (docs/scaling.md)",
        "The open-loop rollout of the first --batch-sizes worlds spread over every device of "
        "every process; each process times its own share: physics steps/s per process and "
        "in all. Backend: --backends if it names one, else env.backend=auto (MuJoCo C, one "
        "device a process, on CPUs; MJX on GPUs).",
    )
    g.add_argument(
        "--scaling",
        action="store_true",
        help="measure this job (the processes of --coordinator/--num-processes/--process-id, "
        "SLURM or Open MPI; one process without them); process 0 prints the row",
    )
    g.add_argument(
        "--processes",
        type=_int_list,
        default=None,
        metavar="N,...",
        help="on this host: run --scaling in each number of local processes (their CPU cores "
        "split between them) and print the table with the efficiency against the fewest",
    )
    g.add_argument(
        "--cpu-cores",
        type=_core_list,
        default=None,
        metavar="I,...",
        help="run on these CPU cores only (--processes gives each of its processes its own)",
    )
    add_distributed_args(p)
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
    # None: not given (the default); "" given empty is an error like any other bad list
    _names("--backends", "mjx,c" if args.backends is None else args.backends, ("mjx", "c"))
    if args.rollouts != "none":
        _names("--rollouts", args.rollouts, ("tg", "policy", "none"))
    apply_overrides(EnvConfig(episode_seconds=args.seconds), args.set or [])


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """CLI entry point (``python -m eetg_jax bench``); prints a table, writes --json."""
    argv = list(argv or [])
    args = build_parser().parse_args(argv)
    if args.processes:
        check_args(args)
        return _local_scaling(args, argv)
    if args.cpu_cores:  # before JAX's and MuJoCo's threads start: they inherit it
        os.sched_setaffinity(0, args.cpu_cores)
    processes = start_processes(args)  # before any other JAX call (check_args makes some)
    check_args(args)
    if args.scaling or processes > 1:
        return _scaling(args)
    if args.backends is None:
        args.backends = "mjx,c"
    from eetg_jax.utils import Stages

    with Stages("bench") as stages:
        result = bench.run(args, status=stages.stage)
    print(bench.report(result))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
        print(f"wrote {args.json}")
    return result


def _scaling_env(args):
    """The A1Env of --seconds / --set on the scaling bench's backend."""
    import dataclasses

    import jax

    from eetg_jax.config import EnvConfig, apply_overrides
    from eetg_jax.envs.a1.env import A1Env
    from eetg_jax.episode import concrete

    cfg = apply_overrides(EnvConfig(episode_seconds=args.seconds), args.set or [])
    if args.backends is not None:
        names = [b for b in args.backends.split(",") if b]
        if len(names) != 1:
            raise ValueError(f"--scaling times one backend: --backends {args.backends!r}")
        cfg = dataclasses.replace(cfg, backend=names[0])
    # MuJoCo C: one device a process (bench.scaling_point); auto picks MJX beyond that.
    devices = jax.process_count() if cfg.backend == "c" else jax.device_count()
    return A1Env(concrete(cfg, devices))


def _scaling(args) -> dict[str, Any]:
    """``--scaling``: this job's point; process 0 prints it and writes --json."""
    from eetg_jax import multihost

    if args.no_compile_cache:
        import jax

        jax.config.update("jax_enable_compilation_cache", False)
    point = bench.scaling_point(
        _scaling_env(args), args.batch_sizes[0], args.repeats, args.tg, args.seed
    )
    result = {"environment": bench.environment_info(), "scaling": [point]}
    print(bench.scaling_report([point]))
    if args.json and multihost.is_lead():
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
        print(f"wrote {args.json}")
    return result


def _without(argv: list[str], options: tuple[str, ...]) -> list[str]:
    """argv without ``options`` and their values (``--x v`` and ``--x=v``)."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a in options:
            skip = True
        elif not a.startswith(tuple(o + "=" for o in options)):
            out.append(a)
    return out


def _local_scaling(args, argv: list[str]) -> dict[str, Any]:
    """``--processes N,...``: ``bench --scaling`` in N local processes for each N (a free
    localhost port; the CPU cores split between the processes, so that C threads do not
    compete), then the table of all of them."""
    import socket
    import subprocess
    import sys
    import tempfile

    if any(getattr(args, k) is not None for k in ("coordinator", "num_processes", "process_id")):
        raise ValueError(
            "--processes starts local processes itself: drop --coordinator, --num-processes "
            "and --process-id (or drop --processes and start them yourself with --scaling)"
        )
    base = _without(
        argv, ("--processes", "--json", "--coordinator", "--num-processes", "--cpu-cores")
    )
    cores = sorted(os.sched_getaffinity(0))
    points, environment = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.processes:
            with socket.socket() as sock:
                sock.bind(("localhost", 0))
                port = sock.getsockname()[1]
            out = os.path.join(tmp, f"scaling-{n}.json")
            procs = []
            for i in range(n):
                mine = cores[i::n] if n <= len(cores) else cores
                join = ["--cpu-cores", ",".join(map(str, mine))]
                join += [] if n == 1 else ["--coordinator", f"localhost:{port}"]
                join += [] if n == 1 else ["--num-processes", str(n), "--process-id", str(i)]
                cmd = [sys.executable, "-m", "eetg_jax", "bench", *base, "--scaling"]
                procs.append(
                    subprocess.Popen(
                        [*cmd, "--json", out, "-q", *join],
                        stderr=subprocess.PIPE,
                        text=True,
                    )
                )
            errors = [(p.wait(), p.stderr.read() if p.stderr else "") for p in procs]
            bad = [(i, e) for i, (rc, e) in enumerate(errors) if rc != 0]
            if bad:
                i, err = bad[0]
                raise ValueError(
                    f"bench --scaling in {n} processes: process {i} failed: {err[-800:]}"
                )
            with open(out) as f:
                saved = json.load(f)
            points.append(saved["scaling"][0])
            environment = environment or saved["environment"]
    result = {"environment": environment, "scaling": bench.scaling_efficiency(points)}
    print(bench.scaling_report(points))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
        print(f"wrote {args.json}")
    return result
