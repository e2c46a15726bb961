"""CMAES-PMTG baselines (paper Sec. IV-A, Table I): first learn the TG with CMA-ES
(Hansen et al. 2003; es/cma_es.py), then train the residual policy on it with ARS.

* CMAES-PMTG (Enc.): one CMA-ES over the 5-gene TG; a candidate's fitness is its mean
  open-loop return over ``cells_per_candidate`` uniformly drawn cells. Then one Enc.
  policy (the cell's one-hot in the observation) as in PMTG (Enc.).
* CMAES-PMTG (Ind.): one CMA-ES per cell (80, vmapped), each candidate scored once in
  its cell; then one policy per cell with that cell's TG, as in PMTG (Ind.).

Composed of stages: CMAStage -> PolicyStage (one TG, or per cell) -> deploy_shared /
deploy_per_cell. TG evaluations use the cells' nominal parameters, like MAP-Elites in
EETG. With ``num_devices > 1`` a generation's TG rollouts (Enc.: population x cells per
candidate; Ind.: the flattened 80 cells x population) and the ARS phase that follows
are spread over local devices.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from eetg_jax import episode, tg
from eetg_jax.algorithms import base, deployment, fixed_eval, planning
from eetg_jax.algorithms.base import CMAPolicyState
from eetg_jax.algorithms.policy_stages import PolicyStage
from eetg_jax.algorithms.tg_stages import CMAStage, generation_episodes
from eetg_jax.config import EnvConfig
from eetg_jax.envs.a1.env import A1Env
from eetg_jax.es import ars
from eetg_jax.es.cma_es import CMAConfig
from eetg_jax.run_io import Phase

NUM_CELLS = planning.NUM_CELLS


@dataclasses.dataclass(frozen=True)
class CMAESPMTGConfig:
    """A CMAES-PMTG run; saved as config.json. Budgets in episodes."""

    env: EnvConfig = EnvConfig(episode_seconds=2.0, env_encoding=True)
    cma: CMAConfig = CMAConfig()
    ars: ars.ARSConfig = base.SMALL_ARS
    policy: base.PolicySpec = base.PolicySpec()
    independent: bool = False
    tg_episodes: int = 77
    policy_episodes: int = 922
    cma_chunk: int = 4
    ars_chunk: int = 4
    ars_noise: bool = True
    num_devices: int = 1  # > 1: TG and ARS rollouts and the evaluation spread over local devices
    eval_replications: int = 2
    eval_batch: int = 160
    fixed_eval_replications: int = 1  # training curves on a fixed set (0 = off; fixed_eval.py)
    fixed_eval_every: int = 1  # after every this-many-th chunk, counted back from the last
    seed: int = 0

    def __post_init__(self):
        base.check_run(self)

    def generation_episodes(self) -> int:
        return generation_episodes(self.cma, self.independent)

    def cma_plan(self) -> tuple[int, int]:
        """(chunks, generations per chunk) of CMA-ES inside the TG budget."""
        return base.chunk_plan(self.tg_episodes // self.generation_episodes(), self.cma_chunk)

    def ars_plan(self) -> tuple[int, int]:
        """(chunks, iterations per chunk) of ARS inside the policy budget (as PMTG)."""
        return base.policy_plan(self.policy_episodes, self.ars, self.independent, self.ars_chunk)


def presets(independent: bool) -> dict[str, CMAESPMTGConfig]:
    """``small`` and ``paper`` configurations of CMAES-PMTG (Enc.) or (Ind.).

    Small Ind. uses 3 candidates per cell (240 episodes a generation) so that the
    default small budget (256 TG episodes) holds one generation, and one ARS iteration
    a chunk, as PMTG (Ind.).
    """
    name = "cmaes_pmtg_ind" if independent else "cmaes_pmtg_enc"
    small = CMAESPMTGConfig(
        env=EnvConfig(episode_seconds=base.EPISODE_SECONDS, env_encoding=not independent),
        independent=independent,
        cma=CMAConfig(population_size=3 if independent else 4, cells_per_candidate=4),
        ars=base.SMALL_IND_ARS if independent else CMAESPMTGConfig.ars,
        ars_chunk=1 if independent else CMAESPMTGConfig.ars_chunk,
    )
    tg_eps, pol_eps = base.PAPER_BUDGETS[name]
    paper = dataclasses.replace(
        small,
        env=EnvConfig(episode_seconds=base.EPISODE_SECONDS, env_encoding=not independent),
        cma=CMAConfig(population_size=16 if independent else 32, cells_per_candidate=40),
        ars=base.PAPER_IND_ARS if independent else base.PAPER_ARS,
        tg_episodes=tg_eps,
        policy_episodes=pol_eps,
        cma_chunk=25,
        ars_chunk=25 if independent else base.GRID_PAPER["ars_chunk"],
        eval_replications=20,
        eval_batch=1600,
    )
    return {"small": small, "paper": paper}


@dataclasses.dataclass(frozen=True)
class Pieces:
    env: A1Env
    cma: CMAStage
    policy: PolicyStage
    fixed_eval: fixed_eval.FixedEval | None = None  # the training curves' rollouts


def build(cfg: CMAESPMTGConfig) -> Pieces:
    env = A1Env(episode.concrete(cfg.env, cfg.num_devices))
    generation = (
        f"{NUM_CELLS} cells x cma.population_size"
        if cfg.independent
        else "cma.population_size x cma.cells_per_candidate"
    )
    sizes = {**planning.ars_sizes(cfg.ars, cfg.independent), generation: cfg.generation_episodes()}
    mesh = planning.device_mesh(cfg.num_devices, sizes, cfg.independent)
    mode = PolicyStage.one_tg_mode(cfg.independent)
    policy = PolicyStage.build(
        env, cfg.policy, cfg.ars, mode, cfg.ars_plan()[1], noise=cfg.ars_noise, mesh=mesh
    )
    cma = CMAStage.build(env, cfg.cma, cfg.independent, cfg.cma_plan()[1], mesh=mesh)
    fixed = fixed_eval.FixedEval.build(
        env,
        policy.net,
        cfg.fixed_eval_replications,
        cfg.eval_batch,
        cfg.num_devices,
        independent=cfg.independent,
    )
    return Pieces(env, cma, policy, fixed)


def initial_state(cfg: CMAESPMTGConfig, pieces: Pieces) -> CMAPolicyState:
    g = jnp.zeros((NUM_CELLS, tg.GENOTYPE_SIZE) if cfg.independent else (tg.GENOTYPE_SIZE,))
    return CMAPolicyState(
        cma=pieces.cma.start(jax.random.key(0)), tg=g, ars=pieces.policy.template()
    )


def make_phases(cfg: CMAESPMTGConfig, pieces: Pieces) -> list[Phase]:
    """CMA-ES over the TG(s), then ARS on the learnt TG(s); each chunk also evaluates
    the CMA-ES mean (ARS: the mean policy with its TG) on the fixed set."""

    def set_tg(state):
        return CMAStage.genotype(state.cma)

    def cma_mean(state):
        return CMAStage.genotype(state.cma), None

    pairs = [
        (pieces.cma.phase(cfg.cma_plan()[0]), cma_mean),
        (
            pieces.policy.phase("ars", cfg.ars_plan()[0], lambda state: state.tg, set_tg=set_tg),
            fixed_eval.tg_policy,
        ),
    ]
    return fixed_eval.wrap_phases(pieces.fixed_eval, cfg.seed, pairs, cfg.fixed_eval_every)


deploy = deployment.deploy_tg_run  # the learnt TG(s) and policy (policies): returns [80, R]
