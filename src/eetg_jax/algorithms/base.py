"""What every algorithm of Table I is configured with: budgets, ARS settings, the
policy network, chunk planning, and the typed run states the stages thread.

A run state is a flax struct whose field names are the checkpoint's top-level keys
(``me``, ``cma``, ``tg``, ``ars``), the same tree runs saved before these types
existed, so old run directories resume and evaluate unchanged.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
from flax import struct

from eetg_jax import qd
from eetg_jax.config import EnvConfig, Range, check_ranges
from eetg_jax.envs.a1.env import A1Env
from eetg_jax.envs.a1.terrain import NUM_CELLS
from eetg_jax.es import ars, cma_es
from eetg_jax.networks import PolicyNetwork, make_policy_network
from eetg_jax.qd import MEState

# Table I of the paper, in episodes: (TG optimisation, policy optimisation).
PAPER_BUDGETS = {
    "eetg": (384_000, 4_608_000),
    "pmtg_enc": (0, 5_280_000),
    "pmtg_ind": (0, 23_040_000),
    "cmaes_pmtg_enc": (384_000, 4_608_000),
    "cmaes_pmtg_ind": (1_280_000, 23_040_000),
    "eetg_itr": (384_000, 4_608_000),
    "eetg_itr_policy": (384_000, 4_608_000),
    # Not the paper's: PPO-PMTG (algorithms/ppo_pmtg.py) at EETG's total, 384,000 + 4,608,000
    # episodes, all of them policy episodes (of env.episode_steps steps each).
    "ppo_pmtg": (0, 4_992_000),
}


def scaled_budget(algo: str, scale: float) -> tuple[int, int]:
    """Table I budgets times one factor, so ratios between algorithms stay the paper's."""
    if algo not in PAPER_BUDGETS:
        raise ValueError(f"unknown algorithm {algo!r}; allowed: {', '.join(PAPER_BUDGETS)}")
    if not scale > 0:
        raise ValueError(f"--budget-scale must be > 0, got {scale}")
    tg_eps, pol_eps = PAPER_BUDGETS[algo]
    return int(round(tg_eps * scale)), int(round(pol_eps * scale))


def ars_config(num_directions: int) -> ars.ARSConfig:
    """The ARS settings every algorithm shares (only the population size varies), so
    Table I compares TG priors, not ARS tuning: top half of the directions, step 0.005,
    noise 0.005 (docs/choices.md: noise 0.03 wrecks the MLP's gait)."""
    return ars.ARSConfig(
        num_directions=num_directions,
        top_directions=max(1, num_directions // 2),
        step_size=0.005,
        noise_std=0.005,
    )


SMALL_ARS = ars_config(16)  # the grid's own default (tests); presets are sized by the rule
PAPER_ARS = ars_config(4096)

# ARS's directions per preset (ars.BudgetRule, docs/choices.md "ARS: the budget rule"): the
# fewest that give each step >= 4 SD of the shared gradient (216 at the measured rho), on a
# GPU raised until an iteration fills 16,384 worlds, where MJX's throughput saturates
# (docs/benchmarks.md), while >= 50 iterations remain.
BUDGET_RULES = {"small": ars.BudgetRule(), "paper": ars.BudgetRule(fill_rollouts=16_384)}
# The same floors for the Ind. baselines' per-cell ARS, at the signal one cell's policy sees:
# rho_cell = corr(d) of the same directions in the same cell on other keys (the lowest
# measured, experiments/cell_signal.py: results/cell_signal/NOTE.md); on a GPU the 80 cells'
# iteration fills the 16,384 worlds.
RHO_CELL = 0.45  # PMTG (Ind.), both seeds and points: 0.45-0.48
CELL_RULES = {
    "small": ars.BudgetRule(rho=RHO_CELL),
    "paper": ars.BudgetRule(rho=RHO_CELL, fill_rollouts=16_384 // NUM_CELLS),
}
# ... and for CMA-ES's population (cma_es.CMABudgetRule), at the repeatability of a
# candidate's fitness as training scores it (Enc.: over cells_per_candidate cells; Ind.: in
# its cell), the lowest measured (results/cell_signal/NOTE.md); on a GPU a generation fills
# the 16,384 worlds while >= 50 generations remain.
RHO_CMA = {False: 0.69, True: 0.98}  # Enc., Ind. (results/cell_signal/NOTE.md)
CMA_FILL = {"small": 0, "paper": 16_384}


def _ars_rule(cfg: Any, preset: str) -> tuple[ars.BudgetRule, int, str]:
    """(rule, the budget it sizes, its unit): the shared policy's whole policy budget (over
    EETG Itr.'s rounds), or one cell's share of it (Ind.)."""
    if getattr(cfg, "independent", False):
        return CELL_RULES[preset], cfg.policy_episodes // NUM_CELLS, " per cell"
    return BUDGET_RULES[preset], cfg.policy_episodes // getattr(cfg, "iterations", 1), ""


def cma_rule(cfg: Any, preset: str) -> tuple[cma_es.CMABudgetRule, int]:
    """(the CMA-ES rule of ``cfg``'s variant at ``preset``, the episodes one candidate costs
    in a generation)."""
    ind = bool(cfg.independent)
    per = NUM_CELLS if ind else cfg.cma.cells_per_candidate
    fill = CMA_FILL[preset] // per
    return cma_es.CMABudgetRule(rho=RHO_CMA[ind], fill_population=fill), per


def sized_by_rule(cfg: Any, preset: str) -> Any:
    """``cfg`` with its ARS directions (top half) from the preset's budget rule at its
    policy budget (one shared policy; or per cell, Ind.) and its CMA-ES population from the
    rule's analogue at its TG budget; a run without ARS (PPO-PMTG) is unchanged."""
    if not hasattr(cfg, "ars") or preset not in BUDGET_RULES:
        return cfg
    rule, budget, per = _ars_rule(cfg, preset)
    n = rule.size(budget).directions
    if per:  # never b = 1 per cell (its full-length step: SMALL_IND_ARS below)
        n = max(n, SMALL_IND_ARS.num_directions)
    cfg = dataclasses.replace(
        cfg, ars=dataclasses.replace(cfg.ars, num_directions=n, top_directions=max(1, n // 2))
    )
    if hasattr(cfg, "cma"):
        crule, per = cma_rule(cfg, preset)
        lam = crule.size(cfg.tg_episodes, per, cfg.cma_chunk).population_size
        cfg = dataclasses.replace(cfg, cma=dataclasses.replace(cfg.cma, population_size=lam))
    return cfg


def rule_report(cfg: Any, preset: str) -> str | None:
    """The ARS sizing of ``cfg`` (and its CMA-ES's), one line each, and whether its budget
    meets the preset's rule (None for runs without ARS)."""
    if not hasattr(cfg, "ars") or preset not in BUDGET_RULES:
        return None
    rule, _, per = _ars_rule(cfg, preset)
    rule = dataclasses.replace(rule, fill_rollouts=0)
    n = cfg.ars.num_directions
    independent = getattr(cfg, "independent", False)
    # the iterations the run makes, in whole chunks (paper: the rule's 281 are 56 x 5);
    # over all of EETG Itr.'s rounds
    iterations = cfg.policy_episodes // iteration_episodes(cfg.ars, independent)
    if getattr(cfg, "iterations", 1) == 1 and hasattr(cfg, "ars_chunk"):
        chunks, size = policy_plan(cfg.policy_episodes, cfg.ars, independent, cfg.ars_chunk)
        iterations = chunks * size
    sd = rule.signal_sd(n)
    ok = sd >= rule.min_signal_sd and iterations >= rule.min_iterations
    lines = [ars.Sizing(n, iterations, sd, ok).describe(rule, per)]
    if hasattr(cfg, "cma"):
        crule, c_per = cma_rule(cfg, preset)
        lam = cfg.cma.population_size
        generations = cfg.tg_episodes // (lam * c_per)
        if hasattr(cfg, "cma_chunk"):
            chunks, size = chunk_plan(generations, cfg.cma_chunk)
            generations = chunks * size
        csd = crule.signal_sd(lam)
        cok = csd >= crule.min_signal_sd and generations >= crule.min_generations
        lines.append(cma_es.CMASizing(lam, generations, csd, cok).describe(crule, per))
    return "\n".join(lines)


# Per cell (x 80 cells) in the Ind. baselines, before CELL_RULES resizes them (and the
# fewest it may give: 4). Not 2 directions: with b = 1, sigma_R is |r+ - r-| / 2 and V2-t's
# step is 2 alpha sign(r+ - r-) delta, full length whatever the returns say; measured,
# the per-cell policies then collapse (docs/choices.md, "ARS").
SMALL_IND_ARS = ars_config(4)
PAPER_IND_ARS = ars_config(32)


@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """The residual policy: an MLP on normalised observations (flat parameters)."""

    hidden: tuple[int, ...] = (64, 64)

    def __post_init__(self):
        check_ranges(self, "policy.", {"hidden": Range(1, 65536)})
        if len(self.hidden) > 16:
            raise ValueError(f"config key policy.hidden={self.hidden!r}: at most 16 hidden layers")

    def network(self, env: A1Env) -> PolicyNetwork:
        return make_policy_network(env.observation_size, env.action_size, self.hidden)


# Ranges of the run-level fields every algorithm's config shares (those it has).
RUN_RANGES = {
    "tg_episodes": Range(0, 1e12),
    "policy_episodes": Range(0, 1e12),
    "me_chunk": Range(1, 100_000),
    "ars_chunk": Range(1, 100_000),
    "cma_chunk": Range(1, 100_000),
    "num_devices": Range(1, 4096),
    "eval_replications": Range(1, 100_000),
    "fixed_eval_replications": Range(0, 100_000),
    "fixed_eval_every": Range(1, 100_000),
    "eval_batch": Range(1, 1 << 24),
    "seed": Range(0, 2**31 - 1),
    "iterations": Range(1, 10_000),
}


def check_run(cfg: Any) -> None:
    """check_ranges over the RUN_RANGES fields that ``cfg`` has (ValueError naming the key)."""
    names = {f.name for f in dataclasses.fields(cfg)}
    check_ranges(cfg, "", {k: r for k, r in RUN_RANGES.items() if k in names})


def chunk_plan(steps: int, chunk: int) -> tuple[int, int]:
    """Splits ``steps`` into whole chunks of at most ``chunk``: never over budget, and
    the shortfall is less than one chunk."""
    size = max(1, min(chunk, steps))
    return steps // size, size


@dataclasses.dataclass(frozen=True)
class GridConfig:
    """A grid run (EETG and its ablations); saved as config.json.

    Budgets are in episodes; MAP-Elites runs ``me_chunk`` steps per jitted chunk (one
    history row) and ARS ``ars_chunk`` iterations.
    """

    env: EnvConfig = EnvConfig(episode_seconds=2.0)
    me: qd.MEConfig = qd.MEConfig(batch_size=64, qd_offset=-100.0)
    ars: ars.ARSConfig = SMALL_ARS
    policy: PolicySpec = PolicySpec()
    tg_episodes: int = 1_032  # 8 random + 16 x 64 offspring
    policy_episodes: int = 1_536  # 48 iterations x 32 rollouts
    me_chunk: int = 4
    ars_chunk: int = 4
    me_noise: bool = False  # MAP-Elites evaluates TGs at the cell's nominal parameter
    ars_noise: bool = True  # ARS adds one cell width of noise (paper Sec. III-B)
    num_devices: int = 1  # > 1: MAP-Elites offspring and ARS rollouts spread over local devices
    eval_replications: int = 2  # paper: 20 (the paper preset)
    eval_batch: int = 160
    # Training curves: after each chunk the deployable controller on one fixed set, the 80
    # cells x this many replications (0 = off; algorithms/fixed_eval.py), after every
    # fixed_eval_every-th chunk counted back from each phase's last.
    fixed_eval_replications: int = 1
    fixed_eval_every: int = 1
    seed: int = 0

    def __post_init__(self):
        check_run(self)

    def validate(self) -> None:
        """Raises ValueError for a budget that holds no MAP-Elites generation (Alg. 1's
        dynamics are in its generations: a silent run without one is a mistake). Checked
        on the final config (after --budget-scale and --set), before anything is written."""
        if self.me_plan()[0] == 0:
            iterations = getattr(self, "iterations", None)  # EETG-ITR's K
            raise ValueError(
                f"tg_episodes={self.tg_episodes} holds no MAP-Elites generation: it needs at least "
                f"{self.me.num_init_cells(NUM_CELLS)} initial cells + "
                f"me.batch_size={self.me.batch_size}"
                + (f" per iteration x {iterations}" if iterations is not None else "")
                + "; raise tg_episodes (or --budget-scale) or lower me.batch_size"
            )

    def me_plan(self) -> tuple[int, int]:
        """(chunks, steps per chunk) of MAP-Elites inside the TG budget."""
        seeded = self.me.num_init_cells(NUM_CELLS)
        steps = max(0, (self.tg_episodes - seeded) // self.me.batch_size)
        return chunk_plan(steps, self.me_chunk)

    def ars_plan(self) -> tuple[int, int]:
        """(chunks, iterations per chunk) of ARS inside the policy budget."""
        return chunk_plan(self.policy_episodes // (2 * self.ars.num_directions), self.ars_chunk)


# Every preset, small and paper, of every algorithm: Table I compares returns of equal
# episodes (a return grows with the episode; driver.collect refuses a mixed table).
EPISODE_SECONDS = 5.0

# EETG's small preset (CPU, `make eetg`), over the grid defaults (docs/choices.md, "The
# small preset"): 5 s episodes (2 s barely pay walking over
# standing), half the cells seeded at random (stepping stones of every type at once),
# 32 generations of 32 with a 5x wider Iso noise, and an equal policy budget.
GRID_SMALL: dict[str, Any] = dict(
    env=EnvConfig(episode_seconds=EPISODE_SECONDS),
    me=qd.MEConfig(
        batch_size=32, iso_sigma=0.05, line_sigma=0.1, init_fraction=0.5, qd_offset=-100.0
    ),
    tg_episodes=1_064,  # 40 random + 32 x 32 offspring
    policy_episodes=1_024,  # 32 iterations x 32 rollouts
    eval_replications=2,
    # Batches of the fixed set's size: the final evaluation runs on the fixed evaluation's
    # compiled rollouts (in MuJoCo C the same numbers at any batch size; tests/test_fixed_eval.py).
    eval_batch=80,
    # The fixed set after every second chunk (4 points a phase, the last chunks included):
    # 720 episodes beside 2,088 training ones instead of 1,360 (`make eetg` under 5 min).
    fixed_eval_every=2,
)

# The paper preset of a grid run, over the small defaults.
GRID_PAPER: dict[str, Any] = dict(
    env=EnvConfig(episode_seconds=EPISODE_SECONDS),
    # 4,096 TGs a generation: 92 generations (23 chunks of 4) of goal switching in the
    # paper's 384,000 TG episodes (16,384, a full card, would leave 23). MAP-Elites is 8 %
    # of the episodes; at 0.89 of bench at its batch, 0.47 of the card's (H100), it is
    # 10.5 min of the run's ~80 (docs/benchmarks.md).
    me=qd.MEConfig(batch_size=4096, qd_offset=-100.0),
    ars=PAPER_ARS,  # resized by BUDGET_RULES["paper"]: 8,199 directions x 281 (280 in chunks of 5)
    tg_episodes=384_000,
    policy_episodes=4_608_000,
    me_chunk=4,
    # 5 iterations of 16,398 rollouts (the rule's 8,199 directions): about a minute a chunk
    # on an H200, so --max-minutes pieces stop close to their limit.
    ars_chunk=5,
    eval_replications=20,
    eval_batch=1600,
)


def policy_plan(
    policy_episodes: int, config: ars.ARSConfig, independent: bool, chunk: int
) -> tuple[int, int]:
    """(chunks, iterations per chunk) of ARS inside the policy budget."""
    return chunk_plan(policy_episodes // iteration_episodes(config, independent), chunk)


def iteration_episodes(config: ars.ARSConfig, independent: bool) -> int:
    """Episodes of one ARS iteration: 2N, or 80 x 2N for Ind. (one ARS per cell)."""
    return 2 * config.num_directions * (NUM_CELLS if independent else 1)


# ------------------------------------------------------------------ run states
@struct.dataclass
class GridPolicyState:
    """EETG and its ablations: the MAP-Elites grid and the one shared policy."""

    me: MEState
    ars: ars.ARSState


@struct.dataclass
class TGPolicyState:
    """PMTG: the TG(s) ([5], or [80, 5] Ind.) and the policy (policies, stacked [80])."""

    tg: jax.Array
    ars: ars.ARSState


@struct.dataclass
class CMAPolicyState:
    """CMAES-PMTG: the CMA-ES state(s), the TG(s) they gave, the policy (policies)."""

    cma: Any  # evosax CMA-ES state (stacked [80] for Ind.)
    tg: jax.Array
    ars: ars.ARSState


RunState = GridPolicyState | TGPolicyState | CMAPolicyState
