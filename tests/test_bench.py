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
            "--c-bare-rounds",
            "1",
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
    (bare,) = result["c_vs_bare"]  # the C path against bare mujoco.rollout
    assert bare["batch"] == 4 and bare["physics_steps"] == 4 * 6 * 4 and bare["threads"] >= 1
    for key in ("bare_one_call", "project_tg", "bare_per_step", "project_policy"):
        assert bare[f"{key}_steps_per_s"] > 0 and len(bare["times_s"][key]) == 1
    assert bare["tg_ratio"] > 0 and bare["policy_ratio"] > 0
    (fall,) = result["fall_through"]
    assert fall["solver_iterations"] == 2 and fall["steps_per_s"] > 0
    assert 0.0 <= fall["fall_through_rate"] <= 1.0
    printed = capsys.readouterr().out
    assert "physics steps/s" in printed and "TG / bare" in printed
    # each row is printed as it is measured (what a command killed mid-bench leaves)
    rows = [
        json.loads(ln[len("bench row: ") :])
        for ln in printed.splitlines()
        if ln.startswith("bench row: ")
    ]
    assert [r["steps_per_s"] for r in rows if r["backend"] == "mjx"] == [row["steps_per_s"]]


def test_ground_height_is_the_column_or_the_ramp():
    import jax
    import jax.numpy as jnp
    import numpy as np

    from eetg_jax.envs.a1 import terrain

    bump = jnp.zeros((terrain.NX, terrain.NY)).at[40, 40].set(0.1)  # one raised column
    flat = terrain.EnvTask(jnp.int32(1), jnp.float32(0.0))
    inside = terrain.XS[40] + 0.4 * terrain.DX, terrain.YS[40] - 0.4 * terrain.DY
    outside = terrain.XS[40] + 0.6 * terrain.DX, terrain.YS[40]
    assert float(terrain.ground_height(bump, flat, *inside)) == np.float32(0.1)
    assert float(terrain.ground_height(bump, flat, *outside)) == 0.0
    slope = terrain.EnvTask(jnp.int32(0), jnp.float32(8.0))
    h = terrain.contact_heights(slope, jax.random.key(0))
    x = 2.0
    np.testing.assert_allclose(
        float(terrain.ground_height(h, slope, x, 0.3)),
        (x - terrain.RAMP_X0) * np.tan(np.deg2rad(8.0)),
        atol=1e-5,
    )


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
            SimpleNamespace(
                data=SimpleNamespace(qpos=qpos),
                hfield=hfield,
                task=terrain.EnvTask(jnp.int32(1), jnp.float32(0.0)),
            )
        )
        return float(foot), float(trunk)

    foot, trunk = gaps(0.2486 + 0.02)  # feet resting on the ground
    np.testing.assert_allclose([foot, trunk], [0.02, 0.2686], atol=1e-3)
    foot, _ = gaps(0.2486 - 0.03)  # feet 3 cm into it
    assert foot < -0.015
