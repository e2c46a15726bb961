"""One run over several processes with JAX's multi-controller runtime (jax.distributed).

Every process runs the same program on the same configuration: the same keys, the same
jitted chunks, each chunk one SPMD program over the devices of all processes (the mesh of
``sharding.device_mesh``), whose collectives go over NCCL on GPUs and gloo on CPUs.
Nothing is scheduled here and no message is sent but through JAX: this module only joins
the job (``initialize``), says which process leads (process 0: the one that reads and
writes the run directory) and moves small host values between processes through JAX's
own collectives (``lead_value``, ``broadcast``, ``to_host``). Each of those is a
collective: every process must call it, in the same order, which holds because every
process runs the same code.

A process that dies stops the others: JAX's coordination service misses its heartbeats
(``heartbeat_timeout`` s) and ends every process with an error, and a collective with a
dead peer fails on its closed connection; neither waits forever. Process 0 dying takes
the coordinator with it, which ends the others the same way.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

# The variables ``init_config`` reads when no flag is given (EETG_*: this project's own;
# jax.distributed reads JAX_COORDINATOR_ADDRESS itself, and SLURM / Open MPI task
# variables, with which it finds all three values by itself).
ENV_COORDINATOR = "EETG_COORDINATOR"
ENV_NUM_PROCESSES = "EETG_NUM_PROCESSES"
ENV_PROCESS_ID = "EETG_PROCESS_ID"
JAX_COORDINATOR = "JAX_COORDINATOR_ADDRESS"
# A launcher's task count: jax.distributed's cluster detection (SLURM inside an srun step,
# Open MPI under mpirun) gives all three values; a job of one task stays one process.
CLUSTER_TASKS = {
    "SLURM": ("SLURM_NTASKS", ("SLURM_JOB_ID", "SLURM_STEP_NODELIST", "SLURM_PROCID")),
    "Open MPI": ("OMPI_COMM_WORLD_SIZE", ("OMPI_COMM_WORLD_RANK",)),
}
# jax.distributed's own defaults; a dead peer is noticed after HEARTBEAT_TIMEOUT s.
INIT_TIMEOUT = 300
HEARTBEAT_TIMEOUT = 100


@dataclasses.dataclass(frozen=True)
class DistributedConfig:
    """How this process joins a multi-process job (None fields: jax.distributed finds
    them from SLURM / Open MPI). Timeouts in seconds."""

    coordinator: str | None
    num_processes: int | None
    process_id: int | None
    init_timeout: int = INIT_TIMEOUT
    heartbeat_timeout: int = HEARTBEAT_TIMEOUT
    # CPU: seconds one collective waits for its peers (XLA's gloo timeout; None: XLA's own)
    collective_timeout: int | None = None
    source: str = "flags"  # where the values came from, for the error messages

    def __post_init__(self):
        n, i = self.num_processes, self.process_id
        if n is not None and n < 1:
            raise ValueError(f"--num-processes {n}: allowed >= 1")
        if i is not None and (i < 0 or (n is not None and i >= n)):
            allowed = f"0..{n - 1}" if n is not None else ">= 0"
            raise ValueError(f"--process-id {i}: allowed {allowed} (with --num-processes {n})")
        if self.coordinator is not None and not _is_host_port(self.coordinator):
            raise ValueError(
                f"--coordinator {self.coordinator!r}: give HOST:PORT of process 0, "
                "e.g. localhost:12345 or node001:12345"
            )
        for name in ("init_timeout", "heartbeat_timeout", "collective_timeout"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)}: allowed >= 1 (seconds)")


def _is_host_port(s: str) -> bool:
    host, sep, port = s.rpartition(":")
    return bool(sep and host and port.isdigit() and 0 < int(port) < 65536)


def _env_int(env, name: str) -> int:
    value = env[name]
    try:
        return int(value)
    except ValueError:
        raise ValueError(f"{name}={value!r} is not an integer") from None


def init_config(
    coordinator: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
    init_timeout: int = INIT_TIMEOUT,
    heartbeat_timeout: int = HEARTBEAT_TIMEOUT,
    collective_timeout: int | None = None,
    environ: dict[str, str] | None = None,
) -> DistributedConfig | None:
    """The job this process belongs to, or None for a one-process run.

    In order: the flags (``--coordinator``, ``--num-processes``, ``--process-id``; all
    three, the address from JAX_COORDINATOR_ADDRESS when not given; ``--num-processes 1``
    alone is one process); else EETG_COORDINATOR, EETG_NUM_PROCESSES and
    EETG_PROCESS_ID (all three); else jax.distributed's own sources: a SLURM step or
    Open MPI job of more than one task (it reads the address, count and rank itself;
    JAX_COORDINATOR_ADDRESS overrides its address). None of them: one process.

    Raises:
      ValueError: naming what is missing or malformed.
    """
    env = os.environ if environ is None else environ

    def job(coordinator, num_processes, process_id, source: str = "flags") -> DistributedConfig:
        return DistributedConfig(
            coordinator,
            num_processes,
            process_id,
            init_timeout=init_timeout,
            heartbeat_timeout=heartbeat_timeout,
            collective_timeout=collective_timeout,
            source=source,
        )

    flags = {"--coordinator": coordinator, "--num-processes": num_processes}
    flags["--process-id"] = process_id
    if num_processes == 1 and coordinator is None and process_id in (None, 0):
        return None
    if any(v is not None for v in flags.values()):
        if coordinator is None and env.get(JAX_COORDINATOR):
            coordinator = flags["--coordinator"] = env[JAX_COORDINATOR]
        missing = [k for k, v in flags.items() if v is None]
        if missing:
            raise ValueError(
                f"a multi-process run needs --coordinator, --num-processes and --process-id; "
                f"missing {', '.join(missing)}"
            )
        return job(coordinator, num_processes, process_id)
    names = (ENV_COORDINATOR, ENV_NUM_PROCESSES, ENV_PROCESS_ID)
    if any(env.get(n) for n in names):
        missing = [n for n in names if not env.get(n)]
        if missing:
            raise ValueError(
                f"a multi-process run: set {', '.join(names)}; missing {', '.join(missing)}"
            )
        n, i = _env_int(env, ENV_NUM_PROCESSES), _env_int(env, ENV_PROCESS_ID)
        if n == 1:
            return None
        return job(env[ENV_COORDINATOR], n, i, source="EETG_*")
    for launcher, (count, needed) in CLUSTER_TASKS.items():
        if all(env.get(v) for v in (count, *needed)) and env[count].isdigit():
            if int(env[count]) > 1:
                return job(None, None, None, source=launcher)
    return None


def initialize(cfg: DistributedConfig | None) -> bool:
    """Joins the job (``jax.distributed.initialize``); must run before any other JAX call.
    Returns False (nothing done) for None, a one-process run.

    Raises:
      ValueError: when JAX already started, or the coordinator cannot be reached within
        ``cfg.init_timeout`` s (naming the address and the timeout).
    """
    if cfg is None:
        return False
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():  # a bug of the caller, not of the launch
        raise RuntimeError(
            "multihost.initialize must come before any JAX computation or device query"
        )
    if cfg.collective_timeout is not None:  # read when the CPU backend starts, below
        flag = f"--xla_cpu_collective_timeout_seconds={cfg.collective_timeout}"
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {flag}".strip()
    try:
        jax.distributed.initialize(
            coordinator_address=cfg.coordinator,
            num_processes=cfg.num_processes,
            process_id=cfg.process_id,
            initialization_timeout=cfg.init_timeout,
            heartbeat_timeout_seconds=cfg.heartbeat_timeout,
        )
    except RuntimeError as e:
        where = cfg.coordinator or f"the {cfg.source} job's coordinator"
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ValueError(
            f"process {cfg.process_id} could not join the run at {where} "
            f"({cfg.num_processes} processes, within {cfg.init_timeout} s): {first[:300]}; "
            "start every process with the same --coordinator (process 0's HOST:PORT) and "
            "--num-processes, each with its own --process-id"
        ) from None
    _connect()
    return True


def _connect() -> None:
    """Opens the collectives' connections while the processes are in step. XLA's CPU
    collectives (gloo) connect a set of devices on its first collective and wait only
    30 s there for the other processes (a fixed window; with several devices a process,
    each new set connects anew): a program that one process reaches later than that,
    e.g. after a longer compile, would fail. Here every device's set (all devices; the
    same local device of each process, which ``broadcast`` uses) is connected at once."""
    from jax.experimental import multihost_utils
    from jax.sharding import Mesh, NamedSharding
    from jax.sharding import PartitionSpec as P

    devices = np.array(jax.devices())
    mesh = Mesh(devices, ("all",))
    ones = jax.make_array_from_callback(
        devices.shape, NamedSharding(mesh, P("all")), lambda idx: np.ones(devices.size)[idx]
    )
    total = jax.jit(jax.numpy.sum, out_shardings=NamedSharding(mesh, P()))(ones)
    multihost_utils.broadcast_one_to_all(np.zeros(1))
    assert int(total) == devices.size, "the collectives between the processes do not add up"


def process_count() -> int:
    return jax.process_count()


def is_lead() -> bool:
    """Process 0: the one that reads and writes the run directory."""
    return jax.process_index() == 0


def _is_key(a: Any) -> bool:
    return isinstance(a, jax.Array) and jnp.issubdtype(a.dtype, jax.dtypes.prng_key)


def _leaf_to_host(a: Any) -> Any:
    if _is_key(a):
        return jax.random.wrap_key_data(
            jnp.asarray(_leaf_to_host(jax.random.key_data(a))), impl=jax.random.key_impl(a)
        )
    if isinstance(a, jax.Array) and not (a.is_fully_addressable or a.is_fully_replicated):
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(a, tiled=True))
    return np.asarray(a) if isinstance(a, jax.Array) else a


def to_host(tree: Any) -> Any:
    """Every array leaf as numpy (PRNG keys as local key arrays). A leaf split over
    several processes is gathered (a collective: every process calls this with the same
    tree); replicated and local leaves are read where they are."""
    return jax.tree.map(_leaf_to_host, tree)


def broadcast(tree: Any) -> Any:
    """Process 0's values of a tree of numpy arrays, on every process (a collective; the
    others pass arrays of the same shapes, e.g. a template). One process: ``tree``."""
    if process_count() == 1:
        return tree
    from jax.experimental import multihost_utils

    leaves, treedef = jax.tree.flatten(tree)
    arrays = [i for i, a in enumerate(leaves) if isinstance(a, (np.ndarray, jax.Array))]
    data = [jax.random.key_data(leaves[i]) if _is_key(leaves[i]) else leaves[i] for i in arrays]
    sent = multihost_utils.broadcast_one_to_all(to_host(data))
    out = list(leaves)  # other leaves (Python numbers of a config) are alike everywhere
    for i, a in zip(arrays, sent, strict=True):
        key = _is_key(leaves[i])
        out[i] = jax.random.wrap_key_data(a, impl=jax.random.key_impl(leaves[i])) if key else a
    return jax.tree.unflatten(treedef, out)


_ERRORS = {e.__name__: e for e in (ValueError, FileNotFoundError, FileExistsError, KeyError)}


def lead_value(fn: Callable[[], Any]) -> Any:
    """``fn()`` on process 0 (a JSON value: what it read of the run directory, a decision),
    the same value on every process; an error ``fn`` raises on process 0 (ValueError,
    FileNotFoundError, FileExistsError, KeyError) is raised on every process, so all stop
    with one message. One process: ``fn()``."""
    if process_count() == 1:
        return fn()
    msg: dict[str, Any] = {}
    if is_lead():
        try:
            msg = {"value": fn()}
        except tuple(_ERRORS.values()) as e:
            msg = {"error": type(e).__name__, "args": [str(a) for a in e.args]}
    data = np.frombuffer(json.dumps(msg).encode(), np.uint8)
    size = int(broadcast(np.array([data.size if is_lead() else 0], np.int64))[0])
    padded = np.zeros(size, np.uint8)
    if is_lead():
        padded[:] = data
    out = json.loads(bytes(broadcast(padded)).decode())
    if "error" in out:
        raise _ERRORS[out["error"]](*out["args"])
    return out["value"]
