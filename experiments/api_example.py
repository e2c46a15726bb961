"""Composing the jitted pieces directly: MAP-Elites whose TGs are scored under the
environment-parameter noise (robust elites, unlike the paper's nominal-cell scoring),
averaged over two noise draws. Run: python experiments/api_example.py

The same functions the `eetg` command uses: A1Env + make_tg_scoring_fn (batched,
jitted rollouts), qd.me_init / qd.me_scan (pure MAP-Elites over a repertoire pytree).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from eetg_jax import qd, tg
from eetg_jax.algorithms import tg_stages
from eetg_jax.config import EnvConfig
from eetg_jax.envs.a1 import terrain
from eetg_jax.envs.a1.env import A1Env
from eetg_jax.scoring import make_tg_scoring_fn
from eetg_jax.utils import enable_compile_cache


def main():
    enable_compile_cache()
    env = A1Env(EnvConfig(episode_seconds=1.0))
    noisy = make_tg_scoring_fn(env, noise=True)

    def robust(key, genotypes, cells):
        (f1, e1), (f2, _) = (noisy(k, genotypes, cells) for k in jax.random.split(key))
        return (f1 + f2) / 2, e1  # NaN in either draw stays NaN: never inserted

    config = qd.MEConfig(batch_size=32, qd_offset=-100.0)
    grid = tg_stages.TG_GRID  # the 4 x 20 cells and the TG ranges
    init = functools.partial(qd.me_init, scoring_fn=robust, config=config, grid=grid)
    state, _ = jax.jit(init)(jax.random.key(0))
    scan = jax.jit(
        functools.partial(qd.me_scan, scoring_fn=robust, config=config, grid=grid, num_steps=4)
    )
    for i in range(3):
        state, metrics = scan(jax.random.key(i + 1), state)
        coverage, best = (float(metrics[k][-1]) for k in ("qd/coverage", "qd/max_fitness"))
        print(f"chunk {i}: coverage {coverage:.3f}  max fitness {best:.3f}")
    rep = state.repertoire
    best = int(jnp.argmax(rep.fitnesses))
    print("best cell", terrain.cell_name(best), "TG", tg.format_tg(np.asarray(rep.genotypes[best])))


if __name__ == "__main__":
    main()
