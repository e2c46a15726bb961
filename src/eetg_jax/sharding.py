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
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from eetg_jax.rollout import RolloutResult

AXIS = "pop"
CELLS = "cells"  # the vmapped axis of independent per-cell populations (Ind. baselines)


def init_distributed() -> bool:
    """Joins a multi-host JAX job when, and only when, the environment asks for one.

    Set all three of ``EETG_COORDINATOR`` (``host:port`` of process 0),
    ``EETG_NUM_PROCESSES`` (> 1) and ``EETG_PROCESS_ID`` (0 .. N-1) on every host, then
    call this before any other JAX call; it runs ``jax.distributed.initialize`` with
    them. With none of them set (one host, any number of local GPUs) it does nothing.

    Returns:
      True if ``jax.distributed.initialize`` was called.

    Raises:
      ValueError: if only some of the variables are set, or they are malformed.
    """
    names = ("EETG_COORDINATOR", "EETG_NUM_PROCESSES", "EETG_PROCESS_ID")
    values = {n: os.environ.get(n, "") for n in names}
    if not any(values.values()):
        return False
    missing = [n for n, v in values.items() if not v]
    if missing:
        raise ValueError(f"multi-host run: set {', '.join(names)}; missing {', '.join(missing)}")
    try:
        num, pid = int(values["EETG_NUM_PROCESSES"]), int(values["EETG_PROCESS_ID"])
    except ValueError:
        raise ValueError("EETG_NUM_PROCESSES and EETG_PROCESS_ID must be integers") from None
    if num < 2 or not 0 <= pid < num:
        raise ValueError(
            f"EETG_NUM_PROCESSES={num} must be > 1 and EETG_PROCESS_ID={pid} in 0..{num - 1}"
        )
    jax.distributed.initialize(
        coordinator_address=values["EETG_COORDINATOR"], num_processes=num, process_id=pid
    )
    return True


def population_sharding(
    # jax.Device is a plain assignment in jax/__init__.py, which pyright does not take as a type.
    num_devices: int | None = None,
    devices: Sequence[jax.Device] | None = None,  # pyright: ignore[reportInvalidTypeForm]
) -> tuple[Mesh, NamedSharding]:
    """A one-axis mesh ``("pop",)`` and the sharding of population-leading arrays.

    Args:
      num_devices: use the first ``num_devices`` devices (default: all of them).
      devices: the devices to choose from (default ``jax.local_devices()``; pass
        ``jax.devices()`` for a mesh over every host of a multi-host job).

    Returns:
      (mesh, NamedSharding(mesh, P("pop"))).
    """
    devs = list(devices) if devices is not None else jax.local_devices()
    if num_devices is not None:
        if not 1 <= num_devices <= len(devs):
            raise ValueError(f"num_devices={num_devices}: {len(devs)} device(s) available")
        devs = devs[:num_devices]
    mesh = Mesh(np.array(devs), (AXIS,))
    return mesh, NamedSharding(mesh, P(AXIS))


def device_mesh(num_devices: int, sizes: dict[str, int], cells: int = 1) -> Mesh | None:
    """The mesh a run's jitted chunks constrain their rollout batches to (None for one
    device), after checking that ``num_devices`` divides every batch.

    Args:
      num_devices: local devices to use (a config's ``num_devices``).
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
    if num_devices == 1:
        return None
    devices = population_sharding(num_devices)[0].devices  # checks 1 <= num_devices <= available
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


def _place_params(params: Any, params_axis: Any, put_pop: Callable, replicated: NamedSharding):
    """Shards the leaves whose vmap axis is 0 and replicates those with axis None.

    ``params_axis`` is a prefix of ``params`` (as for ``make_rollout``).
    """
    if params is None:
        return None

    def place(axis, sub):
        if axis is None:
            return jax.tree.map(lambda a: jax.device_put(a, replicated), sub)
        if axis != 0:
            raise ValueError(f"params_axis {axis!r}: only 0 or None can be sharded")
        return jax.tree.map(put_pop, sub)

    return jax.tree.map(place, params_axis, params, is_leaf=lambda x: x is None)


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


def shard_rollout(rollout_fn: Callable, mesh: Mesh, params_axis: Any = None) -> Callable:
    """Wraps a ``make_rollout`` function so its worlds are spread over ``mesh``.

    Args:
      rollout_fn: ``rollout(genotypes, tasks, keys, cells, policy_params=None)`` as
        returned by ``rollout.make_rollout`` (jitted).
      mesh: a mesh with axis ``"pop"`` (``population_sharding``).
      params_axis: the ``params_axis`` given to ``make_rollout``: leaves with axis 0
        (one set per world) are padded and sharded, those with None replicated.

    Returns:
      A function of the same signature and result. The batch is padded to a multiple
      of the device count by repeating its last world, and the padding is removed from
      the result, so any batch size works; the result arrays stay on the devices.
    """
    pop = NamedSharding(mesh, P(AXIS))
    replicated = NamedSharding(mesh, P())
    num = mesh.devices.size

    def sharded(genotypes, tasks, keys, cells, policy_params=None):
        n = genotypes.shape[0]
        n_pad = (-n) % num

        def put(a):
            return jax.device_put(_pad(a, n_pad), pop)

        batch = jax.tree.map(put, (genotypes, tasks, keys, cells))
        params = _place_params(policy_params, params_axis, put, replicated)
        res = rollout_fn(*batch, params)
        return res if n_pad == 0 else _strip(res, n)

    return sharded
