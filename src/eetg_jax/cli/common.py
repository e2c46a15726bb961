"""What several commands share: the ``--set`` option, the one-world options
(``--env``/``--tg``/...), and the training options of ``eetg`` and ``baselines``."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

DEFAULT_TG = "swing=0.08,turn=0,lift=0.05,y=0,gait=trot"


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``error: <prog>: <message> (see --help)``, exit 2,
    and the ``--quiet`` option of every command."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.add_argument(
            "-q",
            "--quiet",
            action="store_true",
            help="no progress line and nothing on stdout (results go to files; errors to stderr)",
        )

    def parse_args(self, args=None, namespace=None):
        from eetg_jax.utils import set_quiet

        parsed = super().parse_args(args, namespace)
        set_quiet(parsed.quiet)
        return parsed

    def error(self, message: str):
        sys.stderr.write(f"error: {self.prog}: {message} (see --help)\n")
        raise SystemExit(2)


def int_in(name: str, lo: int, hi: int | None = None):
    """argparse type of option ``name``: an integer lo..hi (argparse's error names the
    option; this message names the value and the range)."""
    allowed = f"{lo}..{hi}" if hi is not None else f">= {lo}"

    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{s!r} is not an integer; allowed: {allowed}"
            ) from None
        if v < lo or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"{v} out of range; allowed: {allowed}")
        return v

    return parse


def float_in(name: str, lo: float, hi: float | None = None, lo_open: bool = False):
    """argparse type: a finite number in lo..hi (``lo_open``: lo excluded)."""
    allowed = (f"> {lo:g}" if lo_open else f">= {lo:g}") + (
        f" and <= {hi:g}" if hi is not None else ""
    )

    def parse(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{s!r} is not a number; allowed: {allowed}") from None
        if not math.isfinite(v) or (v <= lo if lo_open else v < lo) or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"{s} out of range; allowed: {allowed}")
        return v

    return parse


def run_dir_arg(s: str) -> str:
    """argparse type of an existing run directory (has config.json)."""
    p = Path(s)
    if not p.is_dir():
        raise argparse.ArgumentTypeError(
            f"run directory {s!r} does not exist or is not a directory"
        )
    if not (p / "config.json").is_file():
        raise argparse.ArgumentTypeError(
            f"{s!r} is not a run directory (no config.json): give a directory "
            "written by eetg or baselines"
        )
    return s


def out_file(name: str, suffixes: tuple[str, ...]):
    """argparse type of an output file: a known suffix, in an existing directory, not a
    directory."""

    def parse(s: str) -> str:
        p = Path(s)
        if p.suffix.lower() not in suffixes:
            raise argparse.ArgumentTypeError(
                f"{s!r}: unknown file type; allowed: {', '.join(suffixes)}"
            )
        if p.is_dir():
            raise argparse.ArgumentTypeError(f"{s!r} is a directory")
        if not p.resolve().parent.is_dir():
            raise argparse.ArgumentTypeError(
                f"{s!r}: directory {str(p.resolve().parent)!r} does not exist"
            )
        return s

    return parse


SEED = int_in("--seed", 0, 2**31 - 1)


def add_set(
    p: argparse.ArgumentParser, what: str = "config override, dotted, e.g. env.episode_seconds=3"
) -> None:
    """The repeatable ``--set KEY=VALUE`` option (config.apply_overrides parses it)."""
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help=f"{what} (repeatable)"
    )


def add_world_args(p: argparse.ArgumentParser, seconds: float = 5.0) -> None:
    """--env, --tg, --seconds, --noise, --seed and --set (EnvConfig) of one world."""
    p.add_argument(
        "--env",
        default="slope:10",
        help="TYPE:INDEX (stairs:19) or TYPE=VALUE (slope=-5.0, beam=0.4)",
    )
    p.add_argument(
        "--tg", default=DEFAULT_TG, help="TG spec, e.g. swing=0.05,turn=0,lift=0.08,y=0,gait=trot"
    )
    p.add_argument(
        "--seconds",
        type=float_in("--seconds", 0.0, 600.0, lo_open=True),
        default=seconds,
        help="episode length (s, up to 600)",
    )
    p.add_argument(
        "--noise",
        action="store_true",
        help="add the training/evaluation noise on the environment parameter",
    )
    p.add_argument("--seed", type=SEED, default=0)
    add_set(p, "EnvConfig override, e.g. reward.target_vx=0.4")


def env_config_from_args(args, **overrides):
    """The EnvConfig of --seconds and --set (ValueError before anything compiles)."""
    from eetg_jax.config import EnvConfig, apply_overrides

    return apply_overrides(EnvConfig(episode_seconds=args.seconds, **overrides), args.set)


def check_world_args(args) -> None:
    """Validates --env, --tg, --seconds and --set of one world (cheap: no compile)."""
    from eetg_jax import tg
    from eetg_jax.envs.a1 import terrain

    terrain.parse_env(args.env)
    tg.parse_tg(args.tg)
    env_config_from_args(args)


def env_from_args(args, **overrides):
    """The A1Env of --seconds and --set."""
    from eetg_jax.envs.a1.env import A1Env

    return A1Env(env_config_from_args(args, **overrides))


def single_world(args):
    """(genotype (1,5), tasks, keys, cells) for --env/--tg/--noise/--seed."""
    import jax
    import jax.numpy as jnp

    from eetg_jax import tg
    from eetg_jax.envs.a1 import terrain

    x = jnp.asarray(tg.parse_tg(args.tg))[None]
    k_noise, k_terrain = jax.random.split(jax.random.key(args.seed))
    task, nominal = terrain.spec_task(args.env, k_noise, noise=args.noise)
    tasks = jax.tree.map(lambda a: jnp.asarray(a)[None], task)
    return x, tasks, k_terrain[None], jnp.array([nominal], jnp.int32)


def add_training_args(p: argparse.ArgumentParser, budget_help: str) -> None:
    """Options of a training command (eetg, baselines)."""
    p.add_argument(
        "--config",
        default="small",
        help="preset: small (CPU, minutes) or paper (Table I budgets, GPU)",
    )
    p.add_argument(
        "--budget-scale",
        type=float_in("--budget-scale", 0.0, 1000.0, lo_open=True),
        default=None,
        help=budget_help,
    )
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument(
        "--resume", action="store_true", help="continue a killed run from its last checkpoint"
    )
    add_set(
        p, "config override, dotted: env.episode_seconds=3, me.batch_size=32, ars.step_size=0.01"
    )
    p.add_argument("--no-evaluate", action="store_true", help="skip the final evaluation")
    p.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    p.add_argument(
        "--max-minutes",
        type=float_in("--max-minutes", 0.0, lo_open=True),
        default=None,
        help="stop cleanly at the last chunk boundary before this many minutes (checkpointed); "
        "continue with --resume",
    )


def check_run_dir(run_dir: str, resume: bool, option: str) -> None:
    """ValueError for a run directory that cannot be written: a file, or (without
    --resume) one that already holds something. Nothing is created here. Several
    processes: process 0 looks, and its error stops all of them."""
    from eetg_jax import multihost

    multihost.lead_value(lambda: _check_run_dir(run_dir, resume, option))


def _check_run_dir(run_dir: str, resume: bool, option: str) -> None:
    p = Path(run_dir)
    if p.exists() and not p.is_dir():
        raise ValueError(
            f"{option} {run_dir!r} is an existing file, not a directory; give a new directory"
        )
    if not resume and p.is_dir() and any(p.iterdir()):
        raise ValueError(
            f"{option} {run_dir!r} already exists; use --resume to continue it or another {option}"
        )
    for parent in p.resolve().parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(
                    f"{option} {run_dir!r}: {str(parent)!r} is a file, not a directory"
                )
            break


def add_evaluation_args(p: argparse.ArgumentParser, whose: str) -> None:
    """--replications / --num-devices / --backend / --set of evaluate and table;
    ``whose`` says where the defaults come from ("the run's" or "each run's")."""
    p.add_argument(
        "--replications",
        type=int_in("--replications", 1, 100_000),
        default=None,
        help=f"default: {whose} config (small 2, paper 20)",
    )
    p.add_argument(
        "--num-devices",
        type=int_in("--num-devices", 1, 4096),
        default=None,
        help=f"devices to spread the evaluation over (default: {whose} config; with several "
        "processes every device of all of them)",
    )
    add_sim_to_sim_args(p)


def add_sim_to_sim_args(p: argparse.ArgumentParser) -> None:
    """--backend / --set of evaluate and table: re-score runs under other physics."""
    p.add_argument(
        "--backend",
        choices=("mjx", "c"),
        default=None,
        help="re-score under this physics backend (sim-to-sim; with --set, e.g. "
        "--backend c --set env.solver_iterations=50), beside the run's own evaluation",
    )
    add_set(p, "run-config override for the re-scoring, e.g. env.solver_iterations=50")


def add_distributed_args(p: argparse.ArgumentParser) -> None:
    """--coordinator / --num-processes / --process-id (and their timeouts): one run over
    several processes with jax.distributed (docs/scaling.md)."""
    g = p.add_argument_group(
        "several processes (jax.distributed; docs/scaling.md)",
        "Start the same command, with the same options, once per process. Without these "
        "flags: EETG_COORDINATOR, EETG_NUM_PROCESSES and EETG_PROCESS_ID, else a SLURM "
        "step or Open MPI job of several tasks (jax finds all three itself), else one process.",
    )
    g.add_argument(
        "--coordinator",
        metavar="HOST:PORT",
        default=None,
        help="process 0's address and a free port, the same for every process "
        "(default: JAX_COORDINATOR_ADDRESS)",
    )
    g.add_argument(
        "--num-processes",
        type=int_in("--num-processes", 1, 65536),
        default=None,
        help="processes in the run",
    )
    g.add_argument(
        "--process-id",
        type=int_in("--process-id", 0, 65535),
        default=None,
        help="this process, 0..N-1 (0 writes the run directory)",
    )
    g.add_argument(
        "--init-timeout",
        type=int_in("--init-timeout", 1, 86400),
        default=300,
        help="seconds to wait for every process to join (default 300)",
    )
    g.add_argument(
        "--heartbeat-timeout",
        type=int_in("--heartbeat-timeout", 1, 86400),
        default=100,
        help="seconds without a heartbeat after which a process counts as dead and the "
        "others stop with an error (default 100)",
    )
    g.add_argument(
        "--collective-timeout",
        type=int_in("--collective-timeout", 1, 86400),
        default=None,
        help="CPU processes: seconds one collective waits for the others before it fails "
        "(default XLA's); longer than any compile or chunk one process may lag behind",
    )


def start_processes(args) -> int:
    """Joins the run of several processes the options (or environment) name, before any
    other JAX call; returns the process count (1: nothing done). Processes other than 0
    print nothing (``--quiet``): process 0 speaks for the run."""
    from eetg_jax import multihost
    from eetg_jax.utils import set_quiet

    cfg = multihost.init_config(
        args.coordinator,
        args.num_processes,
        args.process_id,
        init_timeout=args.init_timeout,
        heartbeat_timeout=args.heartbeat_timeout,
        collective_timeout=args.collective_timeout,
    )
    if not multihost.initialize(cfg):
        return 1
    if not multihost.is_lead():
        set_quiet(True)
    return multihost.process_count()


def with_all_devices(sets: list[str], processes: int) -> list[str]:
    """--set overrides with ``num_devices`` = every device of the run's processes, unless
    the user set it (a run of several processes spans them all; sharding.mesh_devices
    checks a value given)."""
    if processes == 1 or any(s.split("=", 1)[0].strip() == "num_devices" for s in sets):
        return list(sets)
    import jax

    return [*sets, f"num_devices={jax.device_count()}"]
