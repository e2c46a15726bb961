"""The C backend's physics unchanged by the C path's speed-ups (docs/benchmarks.md, "The C
path against bare `mujoco.rollout`"): the C kernel (c_kernel.py) steps exactly as the
mujoco.rollout loop it replaces, and small episodes return the numbers the code before the
change (9f6ad3a) returned, bit for bit."""

import dataclasses
import shutil

import jax
import numpy as np
import pytest

from eetg_jax import bench, c_kernel
from eetg_jax import rollout as R
from eetg_jax import rollout_c as RC
from eetg_jax.config import EnvConfig
from eetg_jax.envs.a1.env import A1Env

needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler (cc)")

# 12 worlds of bench.world_batch(key(0), 12, "random") (random cells with parameter noise,
# random TGs), 1 s episodes, the suite's XLA flags (conftest.py: -O0 changes float32 JAX
# arithmetic in the last bits, so these hold under them only); the policy path's MLP is
# bench.random_policy(env, key(1), 12, 0.05). float.hex of the float32 values, recorded at
# 9f6ad3a, before the kernel, the packed callback and the terrain registry, at that code's
# solver (3 iterations / 6 line-search; the default is 10 / 20 since the episode parity
# study, docs/choices.md "Contact").
OLD = {
    "tg": {
        "ret": "-0x1.edcef2p+0 0x1.b56ab0p-2 0x1.3b9cc6p-2 -0x1.aaaacap+1 0x1.c3ff80p-5 "
        "-0x1.e194b4p-1 -0x1.2dc06cp+0 0x1.de94fap-2 -0x1.8471f4p-3 -0x1.68e4bcp+0 "
        "-0x1.307256p+3 0x1.ad202ap-3",
        "distance_x": "0x1.0e0fc6p-4 -0x1.672954p-8 0x1.a69704p-4 0x1.cdea34p-4 "
        "-0x1.83ccbep-12 -0x1.64892ap-7 0x1.eb6accp-6 -0x1.339bc0p-6 0x1.be7988p-8 "
        "-0x1.2178b4p-4 -0x1.4365eap-2 -0x1.1b6a2cp-7",
        "steps": [60, 60, 60, 60, 11, 18, 60, 60, 60, 60, 56, 35],
    },
    "policy": {
        "ret": "-0x1.0bdedep+2 0x1.8f1ca4p-1 -0x1.d98ae6p-1 -0x1.566272p+2 -0x1.62e71ap-3 "
        "-0x1.701c52p+0 -0x1.b1d020p+0 -0x1.59b588p-4 -0x1.bfac9ap-1 -0x1.4b48dap+2 "
        "-0x1.0d21a2p+3 -0x1.10744ep+3",
        "distance_x": "-0x1.c58e8ap-4 0x1.238e62p-4 0x1.07bcd4p-4 0x1.7edb24p-5 "
        "-0x1.1d306ap-11 -0x1.bb1042p-6 -0x1.3325d6p-5 -0x1.ca6db0p-6 0x1.17a072p-6 "
        "-0x1.9206fcp-3 -0x1.3ba454p-2 -0x1.4e2a7ep-2",
        "steps": [60, 60, 60, 60, 11, 17, 60, 60, 60, 60, 38, 60],
    },
}


def _hex(s: str) -> np.ndarray:
    return np.array([float.fromhex(x) for x in s.split()], np.float32)


@pytest.fixture(scope="module")
def c_env1():
    return A1Env(EnvConfig(episode_seconds=1.0, backend="c", solver_iterations=3, ls_iterations=6))


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["tg", "policy"])
def test_small_episodes_return_the_numbers_of_the_code_before(c_env1, mode):
    """Open-loop TG and policy episodes (4-5 of 12 worlds fall) return, bit for bit, what
    they returned before the C path was sped up."""
    g, tasks, keys, cells = bench.world_batch(jax.random.key(0), 12, "random")
    if mode == "tg":
        res = R.make_rollout(c_env1)(g, tasks, keys, cells)
    else:
        policy_fn, params = bench.random_policy(c_env1, jax.random.key(1), 12, 0.05)
        run = R.make_rollout(c_env1, policy_fn=policy_fn, params_axis=0)
        res = run(g, tasks, keys, cells, params)
    old = OLD[mode]
    np.testing.assert_array_equal(np.asarray(res.ret), _hex(old["ret"]))
    np.testing.assert_array_equal(np.asarray(res.distance_x), _hex(old["distance_x"]))
    np.testing.assert_array_equal(np.asarray(res.steps), old["steps"])


def _physics_pair(monkeypatch, config):
    """(the kernel's CPhysics, the mujoco.rollout one) of one config."""
    with_kernel = RC.CPhysics(config)
    monkeypatch.setattr(RC.c_kernel, "load", lambda: None)
    without = RC.CPhysics(config)
    return with_kernel, without


@needs_cc
def test_the_kernel_steps_bit_for_bit_as_mujoco_rollout(monkeypatch):
    """simulate() through the kernel and through mujoco.rollout in calls of one control
    step: the same states, torques and warm starts, exactly, over random joint targets and
    warm starts, dead worlds and one world reset by a MuJoCo warning (NaN from then on)."""
    config = EnvConfig(episode_seconds=1.0, backend="c", c_threads=2)
    assert c_kernel.load() is not None, "cc is here, so the kernel must build"
    kern, ref = _physics_pair(monkeypatch, config)
    assert kern.kernel is not None and ref.kernel is None
    env = A1Env(config)
    g, tasks, keys, cells = bench.world_batch(jax.random.key(2), 10, "random")
    s0, world, fp, _ = RC._initial(env, g, tasks, keys, cells)
    b, nv = g.shape[0], env.mj_model.nv
    rng = np.random.default_rng(0)
    qpos = np.asarray(s0.data.qpos, np.float64)
    qvel = np.asarray(s0.data.qvel, np.float64)
    qvel[3, 0] = 1e11  # mjMAXVAL: MuJoCo warns and resets this world
    warm = rng.normal(0.0, 5.0, (b, nv))
    targets = qpos[:, None, 7:] + rng.uniform(-0.5, 0.5, (b, 15, 12))
    live = np.ones(b, bool)
    live[[1, 6]] = False
    args = (qpos, qvel, warm, targets, np.asarray(world), np.asarray(fp, np.float64), live)
    out_k, out_r = kern.simulate(*args), ref.simulate(*args)
    for a, r in zip(out_k, out_r, strict=True):
        np.testing.assert_array_equal(a, r)
    q = out_k[0]
    assert np.isnan(q[3]).all() and np.isfinite(np.delete(q, 3, axis=0)).all()
    np.testing.assert_array_equal(q[1], np.repeat(qpos[1][None], 15, 0))  # dead: unchanged
    # one control step per call (the policy path), from where the segment ended
    step = (q[:, -1], out_k[1][:, -1], out_k[3], targets[:, :1], None, args[5], live)
    step = tuple(np.nan_to_num(a) if isinstance(a, np.ndarray) else a for a in step)
    for a, r in zip(kern.simulate(*step), ref.simulate(*step), strict=True):
        np.testing.assert_array_equal(a, r)


@needs_cc
@pytest.mark.parametrize("steps", [1, 15])
def test_the_packed_step_is_bit_for_bit_the_numpy_one(monkeypatch, steps):
    """CPhysics.step_packed (what every physics callback runs) decoding, stepping and
    encoding each world in C gives the very bits (NaNs included) of its numpy path around
    simulate: one control step (the policy path) and a segment of 15 (open loop)."""
    config = EnvConfig(episode_seconds=1.0, backend="c", c_threads=2)
    kern, ref = _physics_pair(monkeypatch, config)
    env = A1Env(config)
    g, tasks, keys, cells = bench.world_batch(jax.random.key(6), 9, "random")
    s0, world, fp, _ = RC._initial(env, g, tasks, keys, cells)
    for phys in (kern, ref):
        phys.register(np.asarray(world), np.asarray(fp, np.float64))
    b, nv = g.shape[0], env.mj_model.nv
    rng = np.random.default_rng(1)
    qpos = np.asarray(s0.data.qpos, np.float64)
    qvel = np.asarray(s0.data.qvel, np.float64) + rng.normal(0.0, 0.1, (b, nv))
    qvel[2, 0] = 1e11  # a MuJoCo warning: this world resets, NaN from then on
    warm = rng.normal(0.0, 5.0, (b, nv))
    targets = (qpos[:, None, 7:] + rng.uniform(-0.5, 0.5, (b, steps, 12))).astype(np.float32)
    live = np.ones(b, bool)
    live[[0, 5]] = False
    cols = [a for x in (qpos, qvel, warm) for a in RC._split(x)]
    cols += [targets.reshape(b, -1), np.asarray(fp, np.float32)[:, None], live[:, None]]
    x = np.concatenate([np.asarray(c, np.float32) for c in cols], axis=1)
    a, r = kern.step_packed(x, steps), ref.step_packed(x, steps)
    assert a.shape == r.shape == (b, kern.packed_sizes(steps)[2])
    np.testing.assert_array_equal(a.view(np.uint32), r.view(np.uint32))
    assert np.isnan(a[2]).any() and np.isfinite(np.delete(a, 2, axis=0)).all()


def test_a_terrain_missing_from_the_registry_is_an_error_naming_it():
    phys = RC.CPhysics(dataclasses.replace(EnvConfig(backend="c"), c_threads=1))
    with pytest.raises(RuntimeError, match="no terrain registered for world 0"):
        phys._load_terrain(np.array([123.0]))


def _column_boxes_loop(h, max_boxes):
    """terrain.column_boxes as it was before the C path's speed-ups (a Python loop over the
    runs)."""
    from eetg_jax.envs.a1 import terrain as T

    h = np.asarray(h, np.float32)
    xe = np.concatenate([[T.X_MIN], (T.XS[1:] + T.XS[:-1]) / 2, [T.X_MAX]])
    ye = np.concatenate([[T.Y_MIN], (T.YS[1:] + T.YS[:-1]) / 2, [T.Y_MAX]])
    new_row = np.concatenate([[True], np.any(h[1:] != h[:-1], axis=1)])
    i0s = np.flatnonzero(new_row)
    out = []
    for i0, i1 in zip(i0s, np.append(i0s[1:], T.NX), strict=True):
        row = h[i0]
        j0s = np.concatenate([[0], np.flatnonzero(row[1:] != row[:-1]) + 1])
        for j0, j1 in zip(j0s, np.append(j0s[1:], T.NY), strict=True):
            v = row[j0]
            if v <= T.Z_BASE + 1e-6:
                continue
            x0, x1, y0, y1 = xe[i0], xe[i1], ye[j0], ye[j1]
            out.append(
                [
                    (x0 + x1) / 2,
                    (y0 + y1) / 2,
                    (v + T.Z_BASE) / 2,
                    (x1 - x0) / 2,
                    (y1 - y0) / 2,
                    (v - T.Z_BASE) / 2,
                ]
            )
    boxes = np.full((max_boxes, 6), 0.001)
    boxes[:, :3] = [0.0, 0.0, T.RAMP_PARK_Z]
    if out:
        boxes[: len(out)] = out
    return boxes


def test_vectorised_column_boxes_equal_the_loop_on_every_cell():
    """The C backend's terrain boxes (vectorised to make each C terrain load faster) are the
    loop's, bit for bit, on all 80 cells with and without noise and on edge cases."""
    from eetg_jax.envs.a1 import terrain as T

    cells = jax.numpy.arange(T.NUM_CELLS, dtype=jax.numpy.int32)
    hs = []
    for noise in (False, True):
        tasks, keys = R.cell_batch(cells, jax.random.key(5), noise=noise)
        hs += list(np.asarray(jax.vmap(T.contact_heights)(tasks, keys)))
    flat = np.zeros((T.NX, T.NY), np.float32)
    floor = np.full((T.NX, T.NY), T.Z_BASE, np.float32)  # nothing to stand on
    ragged = flat.copy()
    ragged[::7, ::5] = 0.05
    for h in [*hs, flat, floor, ragged]:
        np.testing.assert_array_equal(T.column_boxes(h, 1024), _column_boxes_loop(h, 1024))


@pytest.mark.slow
def test_a_vmapped_c_rollout_is_the_flat_one(c_env1):
    """Under vmap (the Ind. baselines) the packed callbacks see the batch dimensions too:
    2 x 3 worlds vmapped return what the 6 worlds return in one call."""
    g, tasks, keys, cells = bench.world_batch(jax.random.key(4), 6, "random")
    policy_fn, params = bench.random_policy(c_env1, jax.random.key(1), 6, 0.05)
    run = R.make_rollout(c_env1, num_steps=8, policy_fn=policy_fn, params_axis=0)
    flat = run(g, tasks, keys, cells, params)
    split = jax.tree.map(lambda a: a.reshape((2, 3) + a.shape[1:]), (g, tasks, keys, cells, params))
    nested = jax.jit(jax.vmap(run))(*split)
    np.testing.assert_array_equal(np.asarray(nested.ret).reshape(-1), np.asarray(flat.ret))
    np.testing.assert_array_equal(np.asarray(nested.steps).reshape(-1), np.asarray(flat.steps))
