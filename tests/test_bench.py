"""The benchmark runs end to end at a tiny size and writes its JSON."""

import json

import pytest

from eetg_jax import bench
from eetg_jax.cli import bench as bench_cli


@pytest.mark.slow
def test_bench_writes_rates_for_mjx_mujoco_c_and_fall_through(tmp_path, capsys):
    out = tmp_path / "bench.json"
    bench_cli.main(
        [
            "--batch-sizes",
            "4",
            "--seconds",
            "0.1",
            "--rollouts",
            "policy",
            "--repeats",
            "1",
            "--fall-through",
            "--solver-iterations",
            "2",
            "--c-min-steps",
            "2000",
            "--json",
            str(out),
        ]
    )
    result = json.loads(out.read_text())
    assert result["environment"]["device_kind"]
    assert result["config"]["episode_steps"] == 6
    (row,) = result["mjx"]
    assert row["mode"] == "policy" and row["batch"] == 4 and row["steps_per_s"] > 0
    assert row["physics_steps"] == 4 * 6 * 4
    assert result["mujoco_c"]["steps_per_s"] > 0
    (fall,) = result["fall_through"]
    assert fall["solver_iterations"] == 2 and fall["steps_per_s"] > 0
    assert 0.0 <= fall["fall_through_rate"] <= 1.0
    assert "physics steps/s" in capsys.readouterr().out


def test_surface_lower_bound_is_exact_on_planes_and_below_both_triangulations():
    import jax.numpy as jnp
    import numpy as np

    from eetg_jax.envs.a1 import terrain

    X, Y = np.meshgrid(terrain.XS, terrain.YS, indexing="ij")
    plane = jnp.asarray(0.1 * X - 0.05 * Y)
    x, y = jnp.float32(0.51), jnp.float32(0.013)
    np.testing.assert_allclose(
        bench.surface_lower_bound(plane, x, y), 0.1 * x - 0.05 * y, atol=1e-6
    )
    bump = jnp.zeros_like(plane).at[40, 40].set(0.1)  # one raised sample
    xc, yc = terrain.XS[40] + terrain.DX / 2, terrain.YS[40] + terrain.DY / 2
    assert float(bench.surface_lower_bound(bump, xc, yc)) == 0.0  # one diagonal misses it
    assert float(terrain.height_at(bump, xc, yc)) > 0.0


def test_clearance_sees_a_foot_through_flat_ground():
    from types import SimpleNamespace

    import jax.numpy as jnp
    import numpy as np

    from eetg_jax.envs.a1 import kinematics, terrain

    hfield = terrain.to_hfield_data(jnp.zeros((terrain.NX, terrain.NY)))  # z = 0 everywhere

    def gaps(trunk_z):
        qpos = jnp.concatenate(
            [jnp.array([0.0, 0.0, trunk_z, 1.0, 0.0, 0.0, 0.0]), kinematics.STAND_ANGLES]
        )
        foot, trunk = bench._clearance(
            SimpleNamespace(data=SimpleNamespace(qpos=qpos), hfield=hfield)
        )
        return float(foot), float(trunk)

    foot, trunk = gaps(0.2486 + 0.02)  # feet resting on the ground
    np.testing.assert_allclose([foot, trunk], [0.02, 0.2686], atol=1e-3)
    foot, _ = gaps(0.2486 - 0.03)  # feet 3 cm into it
    assert foot < -0.015
