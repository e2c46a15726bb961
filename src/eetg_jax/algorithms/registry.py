"""Name -> algorithm table of Table I.

Every algorithm module exposes the same functions over its own frozen config:
``build(cfg) -> pieces`` (its stages), ``initial_state(cfg, pieces)`` (the typed run
state template), ``make_phases(cfg, pieces) -> [run_io.Phase]`` and ``deploy(cfg,
pieces, state, replications) -> returns [80, R]``, plus ``presets()``. The driver
(eetg_jax.driver) runs and evaluates them; a new algorithm is one module composed of
algorithms/ (tg_stages, policy_stages, deployment) and one row here.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

from eetg_jax.algorithms import base, cmaes_pmtg, eetg, eetg_itr, pmtg, ppo_pmtg


@dataclasses.dataclass(frozen=True)
class Algorithm:
    name: str
    label: str  # as in the paper's Table I / figures
    config_cls: type
    presets: Callable[[], dict]
    build: Callable
    initial_state: Callable
    make_phases: Callable
    deploy: Callable
    tg_only_evaluation: bool = False  # also deploy the TGs alone (EETG and its ablations)


def _row(name, label, module, config_cls, presets, grid=False):
    return Algorithm(
        name,
        label,
        config_cls,
        presets,
        module.build,
        module.initial_state,
        module.make_phases,
        module.deploy,
        tg_only_evaluation=grid,
    )


ALGORITHMS: dict[str, Algorithm] = {
    a.name: a
    for a in (
        _row("eetg", "EETG", eetg, eetg.EETGConfig, eetg.presets, grid=True),
        _row(
            "pmtg_enc", "PMTG (Enc.)", pmtg, pmtg.PMTGConfig, functools.partial(pmtg.presets, False)
        ),
        _row(
            "pmtg_ind", "PMTG (Ind.)", pmtg, pmtg.PMTGConfig, functools.partial(pmtg.presets, True)
        ),
        _row(
            "cmaes_pmtg_enc",
            "CMAES-PMTG (Enc.)",
            cmaes_pmtg,
            cmaes_pmtg.CMAESPMTGConfig,
            functools.partial(cmaes_pmtg.presets, False),
        ),
        _row(
            "cmaes_pmtg_ind",
            "CMAES-PMTG (Ind.)",
            cmaes_pmtg,
            cmaes_pmtg.CMAESPMTGConfig,
            functools.partial(cmaes_pmtg.presets, True),
        ),
        _row(
            "eetg_itr",
            "EETG Itr.",
            eetg_itr,
            eetg_itr.ItrConfig,
            functools.partial(eetg_itr.presets, False),
            grid=True,
        ),
        _row(
            "eetg_itr_policy",
            "EETG Itr.+Policy",
            eetg_itr,
            eetg_itr.ItrConfig,
            functools.partial(eetg_itr.presets, True),
            grid=True,
        ),
        # Not the paper's: PMTG (Enc.) trained by brax's PPO (algorithms/ppo_pmtg.py).
        _row("ppo_pmtg", "PPO-PMTG", ppo_pmtg, ppo_pmtg.PPOPMTGConfig, ppo_pmtg.presets),
    )
}
assert set(ALGORITHMS) == set(base.PAPER_BUDGETS)
TABLE_I = [n for n in ALGORITHMS if n != "ppo_pmtg"]  # the paper's seven: `make baselines`
MAIN = ["eetg", "pmtg_enc", "pmtg_ind", "cmaes_pmtg_enc", "cmaes_pmtg_ind"]  # Fig. 3
ABLATION = ["eetg", "eetg_itr", "eetg_itr_policy"]  # Fig. 4
