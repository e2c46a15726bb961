"""Shared, session-scoped compiled functions: MJX compiles cost ~10-20 s each on CPU."""

import os
import shutil

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# The suite compiles far more than it runs (small batches, short horizons): LLVM at -O0
# without its expensive passes compiles MJX about a third faster on this CPU (2026-12-17,
# commit 26fc53d; docs/benchmarks.md); numbers are compared with tolerances that float32
# rounding meets.
os.environ["XLA_FLAGS"] = " ".join(
    dict.fromkeys(  # added once: subprocess tests extend this environment
        [
            *os.environ.get("XLA_FLAGS", "").split(),
            "--xla_backend_optimization_level=0",
            "--xla_llvm_disable_expensive_passes=true",
        ]
    )
)

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eetg_jax import rollout as R
from eetg_jax import tg
from eetg_jax.config import EnvConfig
from eetg_jax.envs.a1 import terrain
from eetg_jax.envs.a1.env import A1Env
from eetg_jax.utils import enable_compile_cache

enable_compile_cache()

# `make test` hands whole files to 2 workers (--dist loadfile --no-loadscope-reorder), in
# collection order: the heaviest first, so that both workers end together (longest job
# first). Cold-cache seconds per file on the 2-core machine (2026-12-25, commit 11db638,
# `--durations=0`, beside a training job at lower priority; test_report.py from
# 2026-12-15); files not listed keep their order after these.
_COLD_SECONDS = {
    "test_sharding.py": 829,
    "test_distributed.py": 348,
    "test_adapt.py": 272,
    "test_ppo_pmtg.py": 209,
    "test_baselines.py": 194,
    "test_env.py": 164,
    "test_backend_c.py": 152,
    "test_reference_numbers.py": 139,
    "test_cli.py": 119,
    "test_bench.py": 108,
    "test_report.py": 96,
    "test_brax_env.py": 88,
    "test_contact.py": 84,
    "test_parity.py": 71,
    "test_eetg.py": 68,
    "test_c_kernel.py": 57,
    "test_fixed_eval.py": 55,
    "test_isa.py": 51,
    "test_map_elites.py": 47,
    "test_render.py": 36,
    "test_ars.py": 32,
    "test_ars_signal.py": 30,
    "test_nan.py": 21,
}


def pytest_collection_modifyitems(items):
    items.sort(key=lambda item: -_COLD_SECONDS.get(item.path.name, 0))  # stable: files stay whole


def missing_system_package(what: str) -> str | None:
    """Why a test marked ``gl`` (MuJoCo's renderer) or ``browser`` (headless Chromium)
    cannot run here, or None. `make test` first installs them where it can
    (.ci/system-packages)."""
    if what == "gl":
        from eetg_jax._setup import GLUnavailableError, require_gl

        try:
            require_gl()
        except GLUnavailableError as e:
            return str(e)
        return None
    if shutil.which("chromium") or shutil.which("chromium-browser"):
        return None
    return "headless Chromium not installed: apt-get install chromium"


def pytest_runtest_setup(item):
    """Tests marked gl / browser skip, saying why, where the system lacks the package;
    with EETG_REQUIRE_SYSTEM_PACKAGES=1 (.ci/run) they fail instead, so CI runs them all."""
    for what in ("gl", "browser"):
        if item.get_closest_marker(what) and (why := missing_system_package(what)):
            if os.environ.get("EETG_REQUIRE_SYSTEM_PACKAGES") == "1":
                pytest.fail(f"EETG_REQUIRE_SYSTEM_PACKAGES=1 but {why}")
            pytest.skip(why)


@pytest.fixture(scope="session")
def env():
    return A1Env(EnvConfig(episode_seconds=5.0))


def open_loop_runner(env):
    """Runs open-loop TGs of ``env`` (either backend) over a batch of exactly 80 worlds
    (one compile)."""
    ro = R.make_rollout(env)

    def run(genotypes, cells, seed=0, noise=False):
        genotypes = jnp.broadcast_to(jnp.asarray(genotypes, jnp.float32), (80, 5))
        cells = jnp.broadcast_to(jnp.asarray(cells, jnp.int32), (80,))
        tasks, keys = R.cell_batch(cells, jax.random.key(seed), noise)
        return jax.tree.map(np.asarray, ro(genotypes, tasks, keys, cells))

    return run


@pytest.fixture(scope="session")
def open_loop(env):
    return open_loop_runner(env)


@pytest.fixture(scope="session")
def all_cells():
    return np.arange(terrain.NUM_CELLS, dtype=np.int32)


def genotype(spec: str) -> np.ndarray:
    return tg.parse_tg(spec)
