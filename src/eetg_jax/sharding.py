"""Spreading a population of worlds over several devices.

Every world of a rollout is independent, so a batch is split along its leading
(population) axis over a one-axis mesh named ``"pop"``: inputs are placed with
``NamedSharding(mesh, P("pop"))`` and ``jax.jit`` propagates that sharding through the
vmapped episode, each device simulating its slice. No collective is needed and worlds
never interact, so the per-world numbers do not depend on the placement, up to float32
rounding: the SPMD-compiled program rounds a few ulps differently from the one-device
program (measured on 2 host devices: returns of ~1 differ by <= 7e-7 after 15 steps).

Typical use::

    mesh, _ = population_sharding()
    rollout = shard_rollout(make_rollout(env), mesh)
    res = rollout(genotypes, tasks, keys, cells)   # any batch size

Inside jitted training chunks the algorithms instead constrain their batches
(``constrain_population``) to the mesh of ``device_mesh``. The Ind. baselines vmap 80
independent per-cell populations around those batches; that vmap maps its axis onto the
mesh's ``"cells"`` axis (``jax.vmap(..., spmd_axis_name=CELLS)``), so the flattened
[cells x population] batch is split even where one cell's population (CMA-ES: 3) is not.

The meshes span every process of a multi-process job (``multihost``; the same number of
devices from each): each process holds its share of a batch, and a training chunk's
state comes back replicated, whole on every process (``jit_replicated``). The MuJoCo C
backend runs its physics in a host callback, which XLA would run on one device for every
world; its rollouts are one ``shard_map`` instead (``per_device_rollout``), each device,
so each process, simulating its own worlds on its own cores.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from eetg_jax.episode import RolloutResult

AXIS = "pop"
CELLS = "cells"  # the vmapped axis of independent per-cell populations (Ind. baselines)


def mesh_devices(num_devices: int | None = None) -> np.ndarray:
    """The devices a mesh of ``num_devices`` spans (default: every device of the job).

    One process: its first ``num_devices``. Several (jax.distributed): the same number
    from each process, process by process, so every process holds a share of each batch
    and runs its part of every SPMD program.

    Raises:
      ValueError: naming num_devices and what this job allows.
    """
    devs = sorted(jax.devices(), key=lambda d: (d.process_index, d.id))
    n = len(devs) if num_devices is None else num_devices
    procs = jax.process_count()
    if procs == 1:
        if not 1 <= n <= len(devs):
            raise ValueError(f"num_devices={n}: {len(devs)} device(s) available")
        return np.array(devs[:n])
    per_proc = {p: [d for d in devs if d.process_index == p] for p in range(procs)}
    fewest = min(len(v) for v in per_proc.values())
    if n % procs or not 1 <= n // procs <= fewest:
        allowed = ", ".join(str(procs * k) for k in range(1, fewest + 1))
        raise ValueError(
            f"num_devices={n} in a run of {procs} processes: the same number of devices "
            f"from each process; allowed: {allowed} (this job has {len(devs)} devices)"
        )
    return np.array([d for p in range(procs) for d in per_proc[p][: n // procs]])


def population_sharding(
    num_devices: int | None = None,
    # jax.Device is a plain assignment in jax/__init__.py, which pyright does not take as a type.
    devices: Sequence[jax.Device] | None = None,  # pyright: ignore[reportInvalidTypeForm]
) -> tuple[Mesh, NamedSharding]:
    """A one-axis mesh ``("pop",)`` and the sharding of population-leading arrays.

    Args:
      num_devices: use that many devices (default: all of them; ``mesh_devices``).
      devices: the devices to choose from (default: every device of every process).

    Returns:
      (mesh, NamedSharding(mesh, P("pop"))).
    """
    if devices is None:
        devs = mesh_devices(num_devices)
    else:
        devs = list(devices)
        if num_devices is not None:
            if not 1 <= num_devices <= len(devs):
                raise ValueError(f"num_devices={num_devices}: {len(devs)} device(s) available")
            devs = devs[:num_devices]
        devs = np.array(devs)
    mesh = Mesh(devs, (AXIS,))
    return mesh, NamedSharding(mesh, P(AXIS))


def device_mesh(num_devices: int, sizes: dict[str, int], cells: int = 1) -> Mesh | None:
    """The mesh a run's jitted chunks constrain their rollout batches to (None for one
    device), after checking that ``num_devices`` divides every batch.

    Args:
      num_devices: devices to use (a config's ``num_devices``; with several processes,
        the devices of all of them: ``mesh_devices``).
      sizes: name (as the config spells it) -> size of each flattened batch the run
        rolls out, e.g. ``{"me.batch_size": 64}``.
      cells: the length of the vmap of independent populations around the batches (80
        in the Ind. baselines, else 1). The devices then form a (cells, pop) grid:
        gcd(num_devices, cells) along ``"cells"`` and the rest along ``"pop"``, which
        splits a [cells x population] batch evenly exactly when num_devices divides it.

    Raises:
      ValueError: naming the sizes that num_devices does not divide, or if fewer than
        num_devices devices are available.
    """
    if num_devices == 1 and jax.process_count() == 1:
        return None
    devices = mesh_devices(num_devices)  # checks num_devices against this job's devices
    bad = {k: v for k, v in sizes.items() if v % num_devices}
    if bad:
        raise ValueError(
            f"num_devices={num_devices} must divide "
            f"{', '.join(f'{k} ({v})' for k, v in bad.items())}"
        )
    if cells == 1:
        return Mesh(devices, (AXIS,))
    along_cells = math.gcd(num_devices, cells)
    return Mesh(devices.reshape(along_cells, num_devices // along_cells), (CELLS, AXIS))


def constrain_population(tree: Any, mesh: Mesh | None) -> Any:
    """Inside jit: lays the leading (population) axis of every leaf over the mesh's
    ``"pop"`` axis; a no-op without a mesh. The population must divide evenly. Under a
    ``vmap(spmd_axis_name=CELLS)`` the vmapped axis goes over ``"cells"`` as well."""
    if mesh is None:
        return tree
    pop = NamedSharding(mesh, P(AXIS))
    return jax.tree.map(lambda a: jax.lax.with_sharding_constraint(a, pop), tree)


def _pad(a: jax.Array, n_pad: int) -> jax.Array:
    """Repeats the last row ``n_pad`` times (works for PRNG key arrays too)."""
    if n_pad == 0:
        return a
    n = a.shape[0]
    return a[np.concatenate([np.arange(n), np.full(n_pad, n - 1)])]


def _params_specs(params: Any, params_axis: Any) -> Any:
    """Per params leaf: P("pop") where its vmap axis is 0 (one set per world), P() where
    it is None (shared). ``params_axis`` is a prefix of ``params`` (as for make_rollout)."""
    if params is None:
        return None

    def spec(axis, sub):
        if axis not in (0, None):
            raise ValueError(f"params_axis {axis!r}: only 0 or None can be sharded")
        return jax.tree.map(lambda _: P(AXIS) if axis == 0 else P(), sub)

    return jax.tree.map(spec, params_axis, params, is_leaf=lambda x: x is None)


def _is_spec(x: Any) -> bool:
    return isinstance(x, P)


def _constrain_params(params: Any, params_axis: Any, mesh: Mesh) -> Any:
    specs = _params_specs(params, params_axis)
    return jax.tree.map(
        lambda s, a: jax.lax.with_sharding_constraint(a, NamedSharding(mesh, s)),
        specs,
        params,
        is_leaf=_is_spec,
    )


def _swap_time(res: Any) -> Any:
    """A RolloutResult with its time-major fields (obs, obs_mask, observed) as
    batch-major, or back (other results unchanged)."""
    if not isinstance(res, RolloutResult):
        return res

    def swap(a):
        return None if a is None else jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), a)

    return res._replace(obs=swap(res.obs), obs_mask=swap(res.obs_mask), observed=swap(res.observed))


def constrained_rollout(rollout_fn: Callable, mesh: Mesh, params_axis: Any = None) -> Callable:
    """Inside jit: rollout_fn with its batch (and per-world params) laid over the mesh's
    ``"pop"`` axis and shared params replicated; XLA's SPMD partitioner splits the
    vmapped episode (MJX)."""

    def run(genotypes, tasks, keys, cells, policy_params=None):
        batch = constrain_population((genotypes, tasks, keys, cells), mesh)
        return rollout_fn(*batch, _constrain_params(policy_params, params_axis, mesh))

    return run


def per_device_rollout(rollout_fn: Callable, mesh: Mesh, params_axis: Any = None) -> Callable:
    """Inside jit: rollout_fn as one ``shard_map`` over the mesh, each device rolling out
    its own share of the worlds: the MuJoCo C backend's callback then runs on the process
    that holds them, on that process's cores (without it XLA runs a callback on one
    device, here process 0, for every world). Worlds never interact, so no collective
    runs inside; the batch must divide evenly (``device_mesh`` checks it). Under
    ``vmap(spmd_axis_name=CELLS)`` the vmapped axis goes over ``"cells"``."""

    def run(genotypes, tasks, keys, cells, policy_params=None):
        def body(*args):
            return _swap_time(rollout_fn(*args))  # every output world-leading

        specs = (P(AXIS),) * 4
        args: tuple = (genotypes, tasks, keys, cells)
        if policy_params is not None:
            specs, args = (
                specs + (_params_specs(policy_params, params_axis),),
                args + (policy_params,),
            )
        res = jax.shard_map(body, mesh=mesh, in_specs=specs, out_specs=P(AXIS), check_vma=False)(
            *args
        )
        return _swap_time(res)

    return run


def spread_rollout(
    rollout_fn: Callable, mesh: Mesh | None, params_axis: Any = None, per_device: bool = False
) -> Callable:
    """Inside jit: rollout_fn over the mesh (unchanged without one): ``per_device``
    (MuJoCo C: each process simulates its own worlds) or by sharding constraints (MJX)."""
    if mesh is None:
        return rollout_fn
    spread = per_device_rollout if per_device else constrained_rollout
    return spread(rollout_fn, mesh, params_axis)


def jit_replicated(fn: Callable, mesh: Mesh | None) -> Callable:
    """``jax.jit(fn)``; with a mesh, its inputs and outputs replicated over the mesh's
    devices: a training chunk's state then comes back whole on every process (history,
    checkpoints and the fixed set read it there) and the next chunk takes it as it is,
    one compiled program whether its inputs are fresh, restored or a chunk's."""
    if mesh is None:
        return jax.jit(fn)
    whole = NamedSharding(mesh, P())
    return jax.jit(fn, in_shardings=whole, out_shardings=whole)


def _strip(res: Any, n: int) -> Any:
    """Drops padded worlds: axis 0 of every leaf, axis 1 of the time-major obs."""
    if isinstance(res, RolloutResult):

        def head(a):
            return a[:n]

        cut = res._replace(obs=None, obs_mask=None)
        cut = jax.tree.map(head, cut)
        return cut._replace(
            obs=None if res.obs is None else res.obs[:, :n],
            obs_mask=None if res.obs_mask is None else res.obs_mask[:, :n],
        )
    return jax.tree.map(lambda a: a[:n], res)


def shard_rollout(
    rollout_fn: Callable, mesh: Mesh, params_axis: Any = None, per_device: bool = False
) -> Callable:
    """Wraps a ``make_rollout`` function so its worlds are spread over ``mesh``.

    Args:
      rollout_fn: ``rollout(genotypes, tasks, keys, cells, policy_params=None)`` as
        returned by ``rollout.make_rollout`` (jitted).
      mesh: a mesh with axis ``"pop"`` (``population_sharding``), over one process's
        devices or every process's.
      params_axis: the ``params_axis`` given to ``make_rollout``: leaves with axis 0
        (one set per world) are padded and sharded, those with None replicated.
      per_device: one shard_map over the mesh (``per_device_rollout``: the MuJoCo C
        backend), else sharding constraints (MJX).

    Returns:
      A jitted function of the same signature and result. The batch is padded to a
      multiple of the device count by repeating its last world, and the padding is
      removed from the result, so any batch size works. The result comes back
      replicated on the mesh's devices, so every process can read all of it (np.asarray).
    """
    num = mesh.devices.size
    spread = spread_rollout(rollout_fn, mesh, params_axis, per_device)

    def padded(genotypes, tasks, keys, cells, policy_params=None):
        n = genotypes.shape[0]
        n_pad = (-n) % num

        def pad(a):
            return _pad(a, n_pad)

        batch = jax.tree.map(pad, (genotypes, tasks, keys, cells))
        if policy_params is not None:
            specs = _params_specs(policy_params, params_axis)
            policy_params = jax.tree.map(
                lambda s, a: pad(a) if s == P(AXIS) else a, specs, policy_params, is_leaf=_is_spec
            )
        res = spread(*batch, policy_params)
        return res if n_pad == 0 else _strip(res, n)

    return jax.jit(padded, out_shardings=NamedSharding(mesh, P()))
