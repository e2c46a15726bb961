"""PMTG baselines (paper Sec. IV-A, Table I): a residual policy trained with ARS on top
of one fixed, pre-defined TG (Iscen et al. 2018).

* PMTG (Enc.): one TG and one policy for all 80 cells; the policy also observes the
  one-hot (type, variant) of its cell (``EnvConfig(env_encoding=True)``). Each ARS
  direction runs in a uniformly drawn cell with one cell width of parameter noise.
* PMTG (Ind.): the same TG, one independent ARS per cell; the 80 ARS states are
  vmapped, so one iteration rolls out 80 x 2N episodes in one call. The policy budget
  is split equally over the cells.

Composed of stages: fixed_tg -> PolicyStage (one TG, or per cell) -> deploy_shared /
deploy_per_cell. With ``num_devices > 1`` the ARS rollouts are spread over local
devices (Enc.: the 2N of an iteration; Ind.: the 80 x 2N, whole cells per device where
the count allows).
"""

from __future__ import annotations

import dataclasses

from eetg_jax import episode, tg
from eetg_jax.algorithms import base, deployment, fixed_eval, planning
from eetg_jax.algorithms.base import TGPolicyState
from eetg_jax.algorithms.policy_stages import PolicyStage
from eetg_jax.algorithms.tg_stages import fixed_tg
from eetg_jax.config import EnvConfig
from eetg_jax.envs.a1.env import A1Env
from eetg_jax.es import ars
from eetg_jax.run_io import Phase

# Forward-swinging trot; the best open-loop trot of docs/open_loop_tgs.md at our PD gains.
FIXED_TG = "swing=0.08,turn=0,lift=0.05,y=0,gait=trot"


@dataclasses.dataclass(frozen=True)
class PMTGConfig:
    """A PMTG run; saved as config.json. Budgets in episodes (tg_episodes is always 0).

    With ``independent`` the ARS settings are per cell: one iteration costs
    ``80 * 2 * num_directions`` episodes.
    """

    env: EnvConfig = EnvConfig(episode_seconds=2.0, env_encoding=True)
    ars: ars.ARSConfig = base.SMALL_ARS
    policy: base.PolicySpec = base.PolicySpec()
    tg: str = FIXED_TG
    independent: bool = False
    tg_episodes: int = 0
    policy_episodes: int = 1_056
    ars_chunk: int = 4
    ars_noise: bool = True
    num_devices: int = 1  # > 1: ARS rollouts and the evaluation spread over local devices
    eval_replications: int = 2
    eval_batch: int = 160
    fixed_eval_replications: int = 1  # training curves on a fixed set (0 = off; fixed_eval.py)
    fixed_eval_every: int = 1  # after every this-many-th chunk, counted back from the last
    seed: int = 0

    def __post_init__(self):
        base.check_run(self)
        tg.parse_tg(self.tg)  # ValueError naming the bad TG parameter

    def ars_plan(self) -> tuple[int, int]:
        """(chunks, iterations per chunk) of ARS inside the policy budget."""
        return base.policy_plan(self.policy_episodes, self.ars, self.independent, self.ars_chunk)


def presets(independent: bool) -> dict[str, PMTGConfig]:
    """``small`` (CPU) and ``paper`` (GPU) configurations of PMTG (Enc.) or (Ind.); their
    ARS directions (per cell, Ind.) come from the budget rule at the run's budget
    (base.sized_by_rule). Small Ind. runs one iteration a chunk: the budget holds few, and
    whole chunks of 4 would leave up to 3 unspent."""
    small = PMTGConfig(
        env=EnvConfig(episode_seconds=base.EPISODE_SECONDS, env_encoding=not independent),
        independent=independent,
        ars=base.SMALL_IND_ARS if independent else PMTGConfig.ars,
        ars_chunk=1 if independent else PMTGConfig.ars_chunk,
    )
    paper = dataclasses.replace(
        small,
        env=EnvConfig(episode_seconds=base.EPISODE_SECONDS, env_encoding=not independent),
        ars=base.PAPER_IND_ARS if independent else base.PAPER_ARS,
        ars_chunk=25 if independent else base.GRID_PAPER["ars_chunk"],
        eval_replications=20,
        eval_batch=1600,
        policy_episodes=base.PAPER_BUDGETS["pmtg_ind" if independent else "pmtg_enc"][1],
    )
    return {"small": small, "paper": paper}


@dataclasses.dataclass(frozen=True)
class Pieces:
    env: A1Env
    policy: PolicyStage
    fixed_eval: fixed_eval.FixedEval | None = None  # the training curves' rollouts


def build(cfg: PMTGConfig) -> Pieces:
    env = A1Env(episode.concrete(cfg.env, cfg.num_devices))
    mesh = planning.device_mesh(
        cfg.num_devices, planning.ars_sizes(cfg.ars, cfg.independent), cfg.independent
    )
    policy = PolicyStage.build(
        env,
        cfg.policy,
        cfg.ars,
        PolicyStage.one_tg_mode(cfg.independent),
        cfg.ars_plan()[1],
        noise=cfg.ars_noise,
        mesh=mesh,
    )
    fixed = fixed_eval.FixedEval.build(
        env,
        policy.net,
        cfg.fixed_eval_replications,
        cfg.eval_batch,
        cfg.num_devices,
        independent=cfg.independent,
    )
    return Pieces(env, policy, fixed)


def initial_state(cfg: PMTGConfig, pieces: Pieces) -> TGPolicyState:
    return TGPolicyState(tg=fixed_tg(cfg.tg, cfg.independent), ars=pieces.policy.template())


def make_phases(cfg: PMTGConfig, pieces: Pieces) -> list[Phase]:
    def set_tg(state):
        return fixed_tg(cfg.tg, cfg.independent)

    ars_phase = pieces.policy.phase("ars", cfg.ars_plan()[0], lambda state: state.tg, set_tg=set_tg)
    return fixed_eval.wrap_phases(
        pieces.fixed_eval, cfg.seed, [(ars_phase, fixed_eval.tg_policy)], cfg.fixed_eval_every
    )


deploy = deployment.deploy_tg_run  # the learnt TG(s) and policy (policies): returns [80, R]
