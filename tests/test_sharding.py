"""Sharded rollouts on 2 (forced host) devices give the numbers of one device."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

# A guard against a hang (the batched-Cholesky note in BASELINES_SCRIPT), not a time limit:
# on a 2-core machine shared with other work the baselines script ran past 600 s twice
# (2026-12-17) where it takes a few minutes alone.
SUBPROCESS_TIMEOUT = 1800

SCRIPT = r"""
import json
import jax
import jax.numpy as jnp
import numpy as np
from eetg_jax.utils import enable_compile_cache

enable_compile_cache()
from eetg_jax import rollout as R, sharding, tg
from eetg_jax.config import EnvConfig
from eetg_jax.envs.a1.env import A1Env

# 15 control steps; SPMD is MJX. These tests compare device counts (mechanics, not physics):
# the cheaper 3 / 6 solver keeps them fast (the default 10 / 20 cost this file ~3x).
SOLVER = {"solver_iterations": 3, "ls_iterations": 6}
env = A1Env(EnvConfig(episode_seconds=0.25, backend="mjx", **SOLVER))
ro = R.make_rollout(env)
cells = jnp.array([5, 27, 41, 58, 66, 79], jnp.int32)
tasks, keys = R.cell_batch(cells, jax.random.key(3), noise=True)
genotypes = tg.random_genotypes(jax.random.key(4), 6)
first5 = lambda t: jax.tree.map(lambda a: a[:5], t)


def summary(res):
    out = {k: np.asarray(getattr(res, k)).tolist() for k in ("ret", "distance_x", "steps", "fell")}
    out["terms"] = {k: np.asarray(v).tolist() for k, v in res.terms.items()}
    return out


mesh, pop = sharding.population_sharding()
sharded = sharding.shard_rollout(ro, mesh)
one = ro(genotypes, tasks, keys, cells)
two = sharded(genotypes, tasks, keys, cells)
padded = sharded(*first5((genotypes, tasks, keys, cells)))  # 5 worlds padded to 6


@jax.jit
def fake(genotypes, tasks, keys, cells, params):
    w, scale = params
    v = genotypes.sum(1) + w.sum(1) * scale + tasks.param
    return R.RolloutResult(
        ret=v,
        distance_x=2 * v,
        mean_vx=v,
        fell=v > 0,
        nan=v < -1e9,
        steps=cells,
        terms={"a": v},
        obs=jnp.stack([v, -v, v], 0)[..., None],
        obs_mask=jnp.ones((3, v.shape[0])),
    )


params = (jnp.arange(5 * 3.0).reshape(5, 3), jnp.float32(0.5))
f1 = fake(*first5((genotypes, tasks, keys, cells)), params)
f2 = sharding.shard_rollout(fake, mesh, params_axis=(0, None))(
    *first5((genotypes, tasks, keys, cells)), params
)
print(
    "RESULT "
    + json.dumps(
        {
            "devices": jax.device_count(),
            "sharded_over": len(two.ret.sharding.device_set),
            "one": summary(one),
            "two": summary(two),
            "padded": summary(padded),
            "fake_one": [np.asarray(f1.ret).tolist(), np.asarray(f1.obs).tolist()],
            "fake_two": [np.asarray(f2.ret).tolist(), np.asarray(f2.obs).tolist()],
        }
    )
)
"""


@pytest.fixture(scope="module")
def two_device_run():
    env = {
        **os.environ,
        "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2",
        "JAX_PLATFORMS": "cpu",
    }
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT],
        env=env,
        capture_output=True,
        text=True,
        timeout=SUBPROCESS_TIMEOUT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT "))
    return json.loads(line[len("RESULT ") :])


def _close(a, b, tol=1e-5):
    """Equal to ``tol`` (absolute and relative). The SPMD-compiled program rounds a few
    float32 ulps differently from the one-device one (measured: returns of ~1 differ by
    <= 7e-7 after 15 steps with the old contact, 1.6e-6 with the column contact's stiffer
    one; worlds never interact)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _close(a[k], b[k], tol)
        return
    np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=tol, atol=tol)


@pytest.mark.multidevice
@pytest.mark.slow
def test_two_devices_were_used(two_device_run):
    assert two_device_run["devices"] == 2
    assert two_device_run["sharded_over"] == 2


@pytest.mark.multidevice
@pytest.mark.slow
def test_sharded_rollout_matches_one_device(two_device_run):
    one, two = two_device_run["one"], two_device_run["two"]
    assert one["steps"] == two["steps"] and one["fell"] == two["fell"]
    _close(one, two)


@pytest.mark.multidevice
@pytest.mark.slow
def test_padding_to_the_device_count_is_stripped(two_device_run):
    one, padded = two_device_run["one"], two_device_run["padded"]
    assert len(padded["ret"]) == 5
    _close(
        {k: v[:5] for k, v in one.items() if k != "terms"},
        {k: v for k, v in padded.items() if k != "terms"},
    )


@pytest.mark.multidevice
@pytest.mark.slow
def test_per_world_params_are_sharded_and_shared_ones_replicated(two_device_run):
    # Per-world arithmetic, but the SPMD program is another program (its 5-term row sums may
    # be vectorised otherwise): a few ulps, where a parameter routed to the wrong world
    # or device would be off by >= 0.5.
    _close(two_device_run["fake_one"][0], two_device_run["fake_two"][0], 1e-6)
    _close(two_device_run["fake_one"][1], two_device_run["fake_two"][1], 1e-6)
    assert len(two_device_run["fake_two"][1][0]) == 5  # time-major obs stripped on axis 1


EETG_SCRIPT = r"""
import dataclasses, json
import jax, jax.numpy as jnp, numpy as np
from eetg_jax.utils import enable_compile_cache

enable_compile_cache()
from eetg_jax import qd
from eetg_jax.algorithms import base, eetg
from eetg_jax.config import EnvConfig

cfg = eetg.EETGConfig(
    # both device counts in MJX (SPMD); 3 / 6: mechanics, not physics (see SOLVER above)
    env=EnvConfig(episode_seconds=0.25, backend="mjx", solver_iterations=3, ls_iterations=6),
    me=qd.MEConfig(batch_size=8, qd_offset=-100.0),
    ars=base.ars_config(2),
    tg_episodes=8 + 2 * 8,
    policy_episodes=2 * 4,
    me_chunk=2,
    ars_chunk=2,
    fixed_eval_replications=0,  # the training alone is compared (curves: test_fixed_eval.py)
)
out = {"devices": jax.device_count()}
for n in (1, 2):
    c = dataclasses.replace(cfg, num_devices=n)
    p = eetg.build(c)
    carry = eetg.initial_state(c, p)
    for i, phase in enumerate(eetg.make_phases(c, p)):
        carry = phase.start(jax.random.key(10 + i), carry)
        carry, _ = phase.chunk(jax.random.key(20 + i), carry)
    out[n] = {
        "fitness": np.nan_to_num(np.asarray(carry.me.repertoire.fitnesses), neginf=-1e9).tolist(),
        "genotypes": np.asarray(carry.me.repertoire.genotypes).tolist(),
        "params": np.asarray(carry.ars.policy_params).tolist(),
    }
try:
    eetg.build(dataclasses.replace(cfg, num_devices=2, me=qd.MEConfig(batch_size=7)))
    out["error"] = None
except ValueError as e:
    out["error"] = str(e)
print("RESULT " + json.dumps(out))
"""


@pytest.mark.multidevice
@pytest.mark.slow
def test_eetg_on_two_devices_equals_one_device():
    env = {
        **os.environ,
        "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2",
        "JAX_PLATFORMS": "cpu",
    }
    proc = subprocess.run(
        [sys.executable, "-c", EETG_SCRIPT],
        env=env,
        capture_output=True,
        text=True,
        timeout=SUBPROCESS_TIMEOUT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(
        next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT "))[len("RESULT ") :]
    )
    assert out["devices"] == 2
    # The same elites in the same cells. Returns agree to float32 rounding, except where
    # contact dynamics amplify the SPMD program's few-ulp differences (seen: one cell of
    # 80 off by 0.14 % after 15 steps), so fitness is compared to 1 %.
    # Genotypes: the same elites (a different offspring differs by the Iso noise, >= 1e-3
    # of a gene's range), computed by another (SPMD) program: a few float32 ulps allowed.
    np.testing.assert_allclose(out["2"]["genotypes"], out["1"]["genotypes"], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(out["2"]["fitness"], out["1"]["fitness"], rtol=1e-2, atol=1e-5)
    np.testing.assert_allclose(out["2"]["params"], out["1"]["params"], rtol=1e-3, atol=1e-4)
    assert "num_devices=2 must divide me.batch_size (7)" in out["error"]


BASELINES_SCRIPT = r"""
import dataclasses, json, sys
import numpy as np
from eetg_jax.utils import enable_compile_cache

enable_compile_cache()
import jax
from eetg_jax import driver, sim_to_sim
from eetg_jax.algorithms import registry

# Tiny budgets on 15-step episodes: PMTG (Ind.) one ARS iteration of 80 cells x 2
# rollouts; CMAES-PMTG (Enc.) 2 generations of 4 candidates x 2 cells, then 2 ARS
# iterations of 4 rollouts. At most 80 worlds a device: above ~100 the CPU backend's
# batched Cholesky (MJX solver) waits for its 2-thread pool, held by both devices, forever.
# No fixed-evaluation set in training (its two rollouts were 40 % of each run's compiles):
# the evaluation below deploys the checkpoint on 2 devices and on 1.
TINY = {
    "pmtg_ind": (
        "policy_episodes=160",
        "ars.num_directions=1",
        "ars.top_directions=1",
        "ars_chunk=1",
        "eval_replications=1",
        "eval_batch=80",
        "fixed_eval_replications=0",
    ),
    "cmaes_pmtg_enc": (
        "tg_episodes=16",
        "policy_episodes=8",
        "cma.population_size=4",
        "cma.cells_per_candidate=2",
        "cma_chunk=2",
        "ars.num_directions=2",
        "ars.top_directions=1",
        "ars_chunk=2",
        "fixed_eval_replications=0",
    ),
}
root = sys.argv[1]
out, cfgs = {"devices": jax.device_count()}, {}
for name, sets in TINY.items():
    for n in (1, 2):
        # as --set on the CLI; MJX on both (auto would pick MuJoCo C for one device)
        # (3 / 6: mechanics, not physics, as SOLVER above)
        sets_n = ("env.episode_seconds=0.25", "env.backend=mjx", "env.solver_iterations=3",
                  "env.ls_iterations=6", f"num_devices={n}") + sets
        cfg = cfgs[name, n] = driver.resolve_config(name, "small", overrides=sets_n)
        carry = driver.run_algorithm(
            name, cfg, f"{root}/{name}-{n}", progress=False, evaluate=False
        )["state"]
        ars = carry.ars
        out[f"{name}/{n}"] = {
            "tg": np.asarray(carry.tg).tolist(),
            "params": np.asarray(ars.policy_params).tolist(),
            "obs_mean": np.asarray(ars.normalizer.mean).tolist(),
            "obs_std": np.asarray(ars.normalizer.std).tolist(),
            "obs_count": np.ravel(ars.normalizer.count.to_numpy()).tolist(),
            "sharded_over": len(ars.policy_params.sharding.device_set),
        }
        if hasattr(carry, "cma"):
            out[f"{name}/{n}"]["cma_mean"] = np.asarray(carry.cma.mean).tolist()
# The 2-device run's checkpoint deployed as its config says (2 devices), then on one.
run = f"{root}/pmtg_ind-2"
driver.evaluate_run(run)
out["eval/2"] = np.load(f"{run}/evaluation.npz")["returns"].tolist()
driver.evaluate_run(run, cfg=dataclasses.replace(cfgs["pmtg_ind", 2], num_devices=1))
out["eval/1"] = np.load(f"{run}/evaluation.npz")["returns"].tolist()
# Sim-to-sim in MuJoCo C of the 2-device run: C runs on CPU threads, so on one device.
c = sim_to_sim.reevaluate(run, "c", [])
out["c/2"] = [c["median_return"], c["median_return_reevaluated"]]
errors = []
for name, sets in (
    ("cmaes_pmtg_ind", ("num_devices=2",)),  # 80 cells x 3 candidates split, 3 would not
    ("cmaes_pmtg_enc", ("num_devices=2", "cma.population_size=3", "cma.cells_per_candidate=3")),
):
    try:
        registry.ALGORITHMS[name].build(driver.resolve_config(name, "small", overrides=sets))
        errors.append(None)
    except ValueError as e:
        errors.append(str(e))
out["errors"] = errors
print("RESULT " + json.dumps(out))
"""


@pytest.mark.multidevice
@pytest.mark.slow
def test_baselines_and_evaluation_on_two_devices_equal_one_device(tmp_path):
    """PMTG (Ind.) and CMAES-PMTG (Enc.) with num_devices=2 (the --set override) end
    where one device ends; so does the evaluation of a run whose config says 2."""
    env = {
        **os.environ,
        "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2",
        "JAX_PLATFORMS": "cpu",
    }
    proc = subprocess.run(
        [sys.executable, "-c", BASELINES_SCRIPT, str(tmp_path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=SUBPROCESS_TIMEOUT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(
        next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT "))[len("RESULT ") :]
    )
    assert out["devices"] == 2
    # CMAES-PMTG (Enc.): the same CMA-ES path: the same candidates ranked alike, so mean and
    # TG differ only by the rounding of another (SPMD) program, grown by two generations of
    # covariance updates (seen: 3.8e-6 relative on a fresh clone, 2026-12-17). 1e-4 keeps
    # that on any x86 CPU and still fails a different ranking, which moves the mean by a
    # weight step of std_init 0.3 (>= 1e-3 of a gene's range). ARS to rounding.
    one, two = out["cmaes_pmtg_enc/1"], out["cmaes_pmtg_enc/2"]
    np.testing.assert_allclose(two["tg"], one["tg"], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(two["cma_mean"], one["cma_mean"], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(two["params"], one["params"], rtol=1e-3, atol=1e-4)
    # The normaliser counts the same observations (both devices' share: 8 rollouts x 15
    # steps); its mean enters the policy only through (obs - mean) / std, so it is held in
    # units of that std (floored at 1e-3: a constant entry sits at brax's 1e-6). A rollout
    # whose contact went another way by the SPMD program's few ulps moves a mean by up to
    # 0.023 of its std, the std by up to 4.9 % (seen 2026-12-24, where the means' plain
    # rtol 1e-3 failed on 7 of 89 entries near zero); a different ranking fails the params.
    assert two["obs_count"] == one["obs_count"]
    np.testing.assert_allclose(two["obs_std"], one["obs_std"], rtol=0.1, atol=1e-4)
    std = np.maximum(one["obs_std"], 1e-3)
    z = np.abs(np.subtract(two["obs_mean"], one["obs_mean"])) / std
    assert z.max() <= 0.05, (z.max(), int(z.argmax()))
    # PMTG (Ind.) and the evaluation, per cell: in a few cells contact dynamics amplify
    # the SPMD program's few-ulp differences into a different return (seen: 1 or 2 of
    # 80, one return off by 0.24 of ~0.7; the rest to ~1e-6), so all but 4 must match.
    one, two = out["pmtg_ind/1"], out["pmtg_ind/2"]
    assert two["tg"] == one["tg"]  # bitwise by construction: PMTG's fixed TG, never updated
    for k in ("params", "obs_mean"):
        _close_in_most_cells(two[k], one[k], err=k)
    # The same checkpoint, 2 vs 1 devices.
    _close_in_most_cells(out["eval/2"], out["eval/1"], err="evaluation")
    # Re-scored in MuJoCo C (num_devices=2 saved, run on one): the same policy, scored
    # close to MJX's per-type medians (the engines agree within 10 % since the column
    # contact, docs/choices.md "Contact").
    mjx_med, c_med = out["c/2"]
    for t, m in mjx_med.items():
        assert np.isfinite(c_med[t]) and abs(c_med[t] - m) <= 0.2 * abs(m) + 0.05, (t, m, c_med)
    sharded_over = [
        one["sharded_over"],
        two["sharded_over"],
        out["cmaes_pmtg_enc/2"]["sharded_over"],
    ]
    assert sharded_over == [1, 2, 2]
    assert out["errors"] == [
        None,
        "num_devices=2 must divide cma.population_size x cma.cells_per_candidate (9)",
    ]


def _close_in_most_cells(a, b, err, tol=1e-3, allowed=4):
    """Rows (cells) of a and b equal to tol (relative, and absolute 1e-4), but for at most
    ``allowed``."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.all(np.abs(a - b) <= 1e-4 + tol * np.abs(b), axis=tuple(range(1, a.ndim)))
    assert ok.sum() >= len(ok) - allowed, f"{err}: cells {np.where(~ok)[0].tolist()} differ"
