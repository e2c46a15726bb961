"""EETG ablations (paper Sec. IV-C, Fig. 4): K alternating MAP-Elites and ARS phases.

* EETG Itr.: MAP-Elites evaluates open-loop TGs, as in EETG.
* EETG Itr.+Policy: MAP-Elites evaluates each TG under the latest policy.

The grid and the policy (with its normaliser) are carried across iterations; the total
budget is EETG's, split equally over the K iterations (the random initialisation of
MAP-Elites belongs to the first one).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from eetg_jax import qd
from eetg_jax.algorithms import common, eetg
from eetg_jax.es import ars
from eetg_jax.evaluation import Deployment, fill_empty
from eetg_jax.run_io import Phase


@dataclasses.dataclass(frozen=True)
class ItrConfig(eetg.EETGConfig):
    """EETGConfig plus the number of iterations and whether ME runs under the policy.

    ``me_plan`` and ``ars_plan`` are per iteration.
    """

    me: qd.MEConfig = qd.MEConfig(batch_size=32, qd_offset=-100.0)
    iterations: int = 2
    with_policy: bool = False

    def me_plan(self) -> tuple[int, int]:
        steps = max(0, (self.tg_episodes - self.me.num_init_cells) // self.me.batch_size)
        return eetg.chunk_plan(steps // self.iterations, self.me_chunk)

    def ars_plan(self) -> tuple[int, int]:
        iters = self.policy_episodes // (2 * self.ars.num_directions)
        return eetg.chunk_plan(iters // self.iterations, self.ars_chunk)


def presets(with_policy: bool) -> dict[str, ItrConfig]:
    """EETG's presets (small ME batch 32 so each of the K=2 iterations gets steps)."""
    out = {}
    for name, base in eetg.presets().items():
        fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(base)}
        if name == "small":
            fields["me"] = ItrConfig.me
        out[name] = ItrConfig(**fields, with_policy=with_policy)
    return out


@dataclasses.dataclass
class Pieces:
    base: eetg.Pieces
    me_start: Any  # (key, policy_params) -> (MEState, metrics)
    me_chunk: Any  # (key, MEState, policy_params) -> (MEState, metrics)


def build(cfg: ItrConfig) -> Pieces:
    base = eetg.build(cfg)
    if not cfg.with_policy:
        return Pieces(base, lambda key, pp: base.me_start(key), lambda key, s, pp: base.me_chunk(key, s))
    score = common.make_policy_scoring_fn(base.env, base.net, mesh=base.mesh)

    def me_start(key, pp):
        return qd.me_init(key, scoring_fn=lambda k, g, c: score(k, g, c, pp), config=cfg.me)

    def me_chunk(key, state, pp):
        return qd.me_scan(key, state, scoring_fn=lambda k, g, c: score(k, g, c, pp), config=cfg.me,
                          num_steps=cfg.me_plan()[1])

    return Pieces(base, jax.jit(me_start), jax.jit(me_chunk))


def initial_carry(cfg: ItrConfig, pieces: Pieces) -> dict:
    return eetg.initial_carry(cfg, pieces.base)


def _me_row(m: dict) -> dict:
    row = {k: v[-1] for k, v in m.items() if k != "type_mean" and jnp.ndim(v) == 1}
    row["evaluations"] = jnp.sum(m["evaluations"])
    if "type_mean" in m:
        row.update({f"type_mean_{i}": m["type_mean"][-1, i] for i in range(4)})
    return row


def _policy(carry):
    return carry["ars"].policy_params, carry["ars"].normalizer


def make_phases(cfg: ItrConfig, pieces: Pieces) -> list[Phase]:
    """[MAP-Elites i, ARS i] for i = 1..K, as resumable phases."""
    base = pieces.base
    obs_size, num_params = base.env.observation_size, base.net.num_params

    def me_start(key, carry):
        state, _ = pieces.me_start(key, _policy(carry))
        return {**carry, "me": state}

    def me_chunk(key, carry):
        state, m = pieces.me_chunk(key, carry["me"], _policy(carry))
        return {**carry, "me": state}, _me_row(m)

    def ars_start(key, carry):
        state = ars.ars_init(key, obs_size, num_params, cfg.ars, init_params=base.net.init(key))
        return {**carry, "ars": state}

    def ars_chunk(key, carry):
        state, m = base.ars_chunk(key, carry["ars"], carry["me"].repertoire)
        return {**carry, "ars": state}, m

    def keep(key, carry):
        return carry

    (me_n, me_k), (ars_n, ars_k) = cfg.me_plan(), cfg.ars_plan()
    phases = []
    for i in range(cfg.iterations):
        first = i == 0
        phases.append(Phase(f"map_elites_{i + 1}", me_n, me_start if first else keep, me_chunk,
                            me_k * cfg.me.batch_size, start_evaluations=cfg.me.num_init_cells if first else 0))
        phases.append(Phase(f"ars_{i + 1}", ars_n, ars_start if first else keep, ars_chunk,
                            ars_k * 2 * cfg.ars.num_directions))
    return phases


def deploy(cfg: ItrConfig, pieces: Pieces, carry: dict, replications: int, with_policy: bool = True) -> np.ndarray:
    return deploy_grid_policy(cfg, pieces.base, carry, replications, with_policy)


def deploy_grid_policy(cfg: eetg.EETGConfig, pieces: eetg.Pieces, carry: dict, replications: int,
                       with_policy: bool = True) -> np.ndarray:
    """Each cell's elite TG (empty cells: best elite of the type) with the one policy, or
    (with_policy=False) the elite TGs alone, on the same noise draws."""
    rep = carry["me"].repertoire
    genotypes = fill_empty(np.asarray(rep.genotypes), np.asarray(rep.fitnesses))
    dep = Deployment(pieces.env, pieces.net, replications=replications, batch_size=cfg.eval_batch,
                     num_devices=cfg.num_devices)
    return dep.evaluate(jax.random.key(cfg.seed + 10_000), genotypes, _policy(carry) if with_policy else None)
