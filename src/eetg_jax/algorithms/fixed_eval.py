"""The fixed evaluation set: training curves that show learning (docs/runs.md, "Training
curves: the fixed evaluation set").

A chunk's own statistics (``ars/mean_return``: the 2N perturbed rollouts in the cells
that chunk drew; ``cma/mean_return``: this generation's candidates in its cells) move
with the draw as much as with the controller. So at every chunk boundary the run's
current controller, as it would be deployed, is also rolled out on one set of episodes
drawn once from the run's seed: the 80 cells x ``fixed_eval_replications``, each with
its parameter noise and terrain key, the same at every chunk (of every phase); with
``fixed_eval_every`` n, after every n-th chunk counted back from each phase's last
(the small preset: n = 2). It runs

  * in a policy phase: the mean policy (no perturbation) with its TGs (EETG: each
    cell's elite, empty cells the type's best, as in deployment), and, once per TG set,
    the TGs alone on the same episodes (the baseline line: ``fixed_eval/tg_*``);
  * in a TG phase: the TGs alone (MAP-Elites' elites, CMA-ES's mean), under the
    current policy where MAP-Elites scores under it (EETG Itr.+Policy).

Columns (``fixed_eval/``): mean_return, mean_return_<type>, fall_fraction,
nan_episodes, episodes (80 R: this chunk's fixed-evaluation episodes), and in policy
phases the same of the TGs alone under ``tg_`` plus gain_over_tg. A NaN episode is a
failure scored as in the evaluation (evaluation.scored_returns: its type's lowest finite
return in that set), counted in ``nan_episodes`` and as a fall.

These episodes are not training episodes: not in the ``evaluations`` column nor the
budget, and nothing of them enters an update or the observation normaliser. The rollout
functions are compiled once per run (fixed shapes). Deployment's own noise draws
(deployment.DEPLOY_SEED_OFFSET) are apart from these.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, cast

import jax
import jax.numpy as jnp
import numpy as np

from eetg_jax import tg
from eetg_jax.algorithms.deployment import packed_network, packed_params
from eetg_jax.envs.a1 import terrain
from eetg_jax.envs.a1.env import A1Env
from eetg_jax.evaluation import Deployment, fill_empty, scored_returns
from eetg_jax.networks import PolicyNetwork
from eetg_jax.run_io import POLICY_OPTIMISATION, Phase

FIXED_EVAL_SEED_OFFSET = 20_000  # the set's key: key(seed + this), apart from training keys
PREFIX = "fixed_eval/"
TG_PREFIX = PREFIX + "tg_"
MEAN = PREFIX + "mean_return"
TG_MEAN = TG_PREFIX + "mean_return"
EPISODES = PREFIX + "episodes"

# (genotypes [80, 5], ARS state or None) a phase's state deploys now
Controller = Callable[[Any], tuple[Any, Any]]


def summarise(arrays: dict, prefix: str = PREFIX) -> dict[str, float]:
    """History columns of one fixed evaluation (Deployment's extras, each [80, R])."""
    returns = np.asarray(arrays["returns"], float)
    scored = scored_returns(returns).reshape(terrain.NUM_TYPES, -1)
    row = {f"{prefix}mean_return": float(scored.mean())}
    for i, t in enumerate(terrain.ENV_TYPES):
        row[f"{prefix}mean_return_{t}"] = float(scored[i].mean())
    row[f"{prefix}fall_fraction"] = float(np.mean(arrays["fell"]))
    row[f"{prefix}nan_episodes"] = int(np.sum(np.isnan(returns)))
    return row


@dataclasses.dataclass(frozen=True)
class FixedEval:
    """Compiled rollouts of the fixed evaluation (built once with a run's pieces)."""

    replications: int
    shared: Deployment  # open loop, and one shared policy
    packed: Deployment | None  # one policy per cell (Ind.)
    obs_size: int

    @staticmethod
    def build(
        env: A1Env,
        net: PolicyNetwork,
        replications: int,
        batch_size: int,
        num_devices: int = 1,
        independent: bool = False,
    ) -> FixedEval | None:
        """None for ``replications == 0`` (off)."""
        if replications == 0:
            return None
        kw = dict(replications=replications, batch_size=batch_size, num_devices=num_devices)
        obs = env.observation_size
        packed = Deployment(env, packed_network(net, obs), **kw) if independent else None
        return FixedEval(replications, Deployment(env, net, **kw), packed, obs)

    @property
    def episodes(self) -> int:
        """Episodes of one fixed evaluation."""
        return terrain.NUM_CELLS * self.replications

    def draw(self, seed: int) -> tuple:
        """The run's fixed episodes: (cells [80 R], tasks, terrain keys) from its seed."""
        return self.shared.draw(jax.random.key(seed + FIXED_EVAL_SEED_OFFSET))

    def evaluate(self, episodes: tuple, genotypes, policy: Any = None) -> dict:
        """Deployment's extras [80, R] of ``genotypes`` ([80, 5], or [5] for every cell)
        with ``policy`` (an ARS state: one policy, or stacked [80] per cell; None: the
        TGs alone) on ``episodes``."""
        genotypes = _per_cell(genotypes)
        if policy is None:
            return cast(dict, self.shared.evaluate_on(episodes, genotypes, extras=True))
        if jnp.ndim(policy.policy_params) == 2:
            assert self.packed is not None, "per-cell policies: FixedEval.build(independent=True)"
            params = packed_params(policy, self.obs_size)
            return cast(
                dict,
                self.packed.evaluate_on(episodes, genotypes, params, per_cell=True, extras=True),
            )
        params = (policy.policy_params, policy.normalizer)
        return cast(dict, self.shared.evaluate_on(episodes, genotypes, params, extras=True))

    def compiled(self) -> dict[str, int]:
        """Compiled programs of each rollout so far (one each once used: shape-stable)."""
        out = {"open_loop": self.shared._open_loop._cache_size()}
        out["policy"] = self.shared._policy._cache_size()
        if self.packed is not None:
            out["per_cell_policy"] = self.packed._policy._cache_size()
        return out


def _per_cell(genotypes) -> jax.Array:
    """[80, 5] genotypes from [80, 5] or one [5] for every cell."""
    return jnp.broadcast_to(jnp.asarray(genotypes), (terrain.NUM_CELLS, tg.GENOTYPE_SIZE))


class FixedEvalRun:
    """One run's fixed set and the phases wrapped to evaluate on it after each chunk."""

    def __init__(self, fe: FixedEval, seed: int):
        self.fe, self.episodes = fe, fe.draw(seed)
        self._last: tuple[bytes, dict] | None = None  # the latest TGs-alone evaluation

    def tgs_alone(self, genotypes, prefix: str = PREFIX) -> dict[str, float]:
        """summarise() of the TGs alone; the same TGs again are not rolled out again
        (a policy phase's baseline, the last MAP-Elites chunk's evaluation)."""
        g = np.asarray(_per_cell(genotypes))
        key = g.astype(np.float32).tobytes()
        if self._last is None or self._last[0] != key:
            self._last = (key, summarise(self.fe.evaluate(self.episodes, g)))
        return {prefix + k[len(PREFIX) :]: v for k, v in self._last[1].items()}

    def row(self, genotypes, policy: Any = None, baseline: bool = False) -> dict[str, float]:
        """The fixed-evaluation columns of a chunk's history row."""
        if policy is None:
            out = self.tgs_alone(genotypes)
        else:
            out = summarise(self.fe.evaluate(self.episodes, genotypes, policy))
        out[EPISODES] = self.fe.episodes
        if baseline:
            out.update(self.tgs_alone(genotypes, TG_PREFIX))
            out[PREFIX + "gain_over_tg"] = out[MEAN] - out[TG_MEAN]
        return out

    def wrap(self, phase: Phase, controller: Controller, every: int = 1) -> Phase:
        """``phase`` whose chunks also log the fixed evaluation of ``controller(state)``
        (policy phases with the TGs-alone baseline): every ``every``-th chunk counted
        back from its last, so the last chunk of every phase is always evaluated."""
        baseline = phase.kind == POLICY_OPTIMISATION
        before = phase.after_chunk

        def after_chunk(c, state):
            row = {} if before is None else before(c, state)
            if (phase.num_chunks - 1 - c) % every:
                return row
            genotypes, policy = controller(state)
            return {**row, **self.row(genotypes, policy, baseline)}

        return dataclasses.replace(phase, after_chunk=after_chunk)


def wrap_phases(fe: FixedEval | None, seed: int, pairs, every: int = 1) -> list[Phase]:
    """[(phase, controller)] -> phases, each with the fixed evaluation after every
    ``every``-th chunk (none when ``fe`` is None: fixed_eval_replications=0)."""
    if fe is None:
        return [p for p, _ in pairs]
    run = FixedEvalRun(fe, seed)
    return [run.wrap(p, c, every) for p, c in pairs]


# ------------------------------------------------------------------ controllers
def grid_elites(state) -> np.ndarray:
    """A grid run's deployed TGs: each cell's elite, empty cells the type's best."""
    rep = state.me.repertoire
    return fill_empty(np.asarray(rep.genotypes), np.asarray(rep.fitnesses))


def grid_tgs(state):
    return grid_elites(state), None


def grid_tgs_under_policy(state):
    return grid_elites(state), state.ars


def grid_policy(state):
    return grid_elites(state), state.ars


def tg_policy(state):
    """A one-TG run (PMTG, CMAES-PMTG): its TG(s) with its policy (policies)."""
    return state.tg, state.ars


def cost(rows: list[dict]) -> dict | None:
    """What the fixed evaluation of a run's history cost, or None without one: episodes
    per chunk, chunks, the TGs-alone baselines (one per policy phase, at most), total,
    and the fraction of the run's training episodes that is."""
    fixed = [r for r in rows if r.get(EPISODES, "") not in ("", None)]
    if not fixed:
        return None
    per_chunk = int(float(fixed[0][EPISODES]))
    phases = {str(r["phase"]) for r in fixed if r.get(TG_MEAN, "") not in ("", None)}
    total = per_chunk * (len(fixed) + len(phases))
    training = int(float(rows[-1]["evaluations"]))
    return {
        "episodes_per_chunk": per_chunk,
        "chunks": len(fixed),
        "of_chunks": len(rows),
        "baseline_episodes": per_chunk * len(phases),
        "episodes": total,
        "training_episodes": training,
        "fraction_of_training": total / training if training else float("nan"),
    }


def cost_note(c: dict | None) -> str:
    """One sentence stating the fixed evaluation's cost ("" without one)."""
    if not c:
        return ""
    reps = c["episodes_per_chunk"] // terrain.NUM_CELLS
    n, of = c["chunks"], c.get("of_chunks", c["chunks"])
    return (
        f"Fixed evaluation set: the 80 cells x {reps} replication(s), "
        f"{c['episodes_per_chunk']} episodes after "
        + (f"each of {n} chunks" if n == of else f"{n} of the {of} chunks")
        + (f" plus at most {b} for the TGs alone" if (b := c["baseline_episodes"]) else "")
        + f": {c['episodes']} episodes, {100 * c['fraction_of_training']:.0f} % of the "
        f"{c['training_episodes']} training episodes, not counted against the budget."
    )


def controller_label(phase: str, policy: bool) -> str:
    """What a phase's fixed-set line measures, e.g. "mean policy"."""
    if policy:
        return "mean policy"
    return "CMA-ES mean TG" if phase == "cma_es" else "elite TGs"


def fixed_label(rows: list[dict]) -> str:
    """The fixed-set curve's label suffix, e.g. "fixed 80 cells"."""
    c = cost(rows)
    if c is None:
        return ""
    reps = c["episodes_per_chunk"] // terrain.NUM_CELLS
    return "fixed 80 cells" + (f" x {reps}" if reps > 1 else "")
