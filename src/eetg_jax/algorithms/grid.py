"""The grid run's composition (EETG and its ablations): MAP-Elites and the shared-policy
ARS built once (``build_grid``), the state template, and the deployment of each cell's
elite."""

from __future__ import annotations

import dataclasses
from typing import Any

from eetg_jax import episode, qd
from eetg_jax.algorithms.base import GridConfig, GridPolicyState
from eetg_jax.algorithms.deployment import deploy_grid
from eetg_jax.algorithms.fixed_eval import FixedEval
from eetg_jax.algorithms.planning import NUM_CELLS, ars_sizes, device_mesh
from eetg_jax.algorithms.policy_stages import PolicyStage, policy_of
from eetg_jax.algorithms.tg_stages import MapElitesStage
from eetg_jax.envs.a1.env import A1Env


@dataclasses.dataclass(frozen=True)
class GridPieces:
    """The stages of a grid run (EETG and its ablations), jitted, reusable across runs."""

    env: A1Env
    map_elites: MapElitesStage
    policy: PolicyStage
    mesh: Any = None  # the population mesh (None for one device)
    fixed_eval: FixedEval | None = None  # the training curves' rollouts (None: off)


def grid_mesh(config: GridConfig):
    """The population mesh over ``config.num_devices`` local devices (None for one)."""
    sizes = {
        "me.batch_size": config.me.batch_size,
        "random init cells": config.me.num_init_cells(NUM_CELLS),
        **ars_sizes(config.ars),
    }
    return device_mesh(config.num_devices, sizes)


def build_grid(config: GridConfig, policy_scoring: bool = False) -> GridPieces:
    """MAP-Elites and the shared-policy ARS of a grid run; ``policy_scoring``:
    MAP-Elites scores TGs under the current policy (EETG Itr.+Policy)."""
    env = A1Env(episode.concrete(config.env, config.num_devices))
    mesh = grid_mesh(config)
    policy = PolicyStage.build(
        env,
        config.policy,
        config.ars,
        PolicyStage.SHARED_GRID,
        config.ars_plan()[1],
        noise=config.ars_noise,
        mesh=mesh,
    )
    me = MapElitesStage.build(
        env,
        policy.net,
        config.me,
        config.me_plan()[1],
        noise=config.me_noise,
        policy_scoring=policy_scoring,
        mesh=mesh,
    )
    fixed = FixedEval.build(
        env, policy.net, config.fixed_eval_replications, config.eval_batch, config.num_devices
    )
    return GridPieces(env, me, policy, mesh, fixed)


def grid_initial_state(config: GridConfig, pieces: GridPieces) -> GridPolicyState:
    """The full state template (every phase's state), also the state before anything ran."""
    return GridPolicyState(me=MapElitesStage.template(), ars=pieces.policy.template())


def repertoire_of(state: GridPolicyState) -> qd.Repertoire:
    return state.me.repertoire


def deploy_grid_run(
    config: GridConfig,
    pieces: GridPieces,
    state: GridPolicyState,
    replications: int,
    with_policy: bool = True,
    extras: bool = False,
):
    """Each cell's elite TG with the one policy (or, with_policy=False, the elite TGs
    alone, on the same noise draws): returns [80, R]."""
    return deploy_grid(
        pieces.env,
        pieces.policy.net,
        state.me.repertoire,
        policy_of(state) if with_policy else None,
        replications,
        config.eval_batch,
        config.num_devices,
        config.seed,
        extras,
    )
