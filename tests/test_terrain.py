"""Terrain read back from the generated heights: angle, step height, squares, beam."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eetg_jax.envs.a1 import terrain


def _h(env_type, param, seed=0):
    task = terrain.EnvTask(jnp.int32(env_type), jnp.float32(param))
    return np.asarray(terrain.heights(task, jax.random.key(seed)))


@pytest.mark.parametrize("deg", [-11.5, -3.0, 5.0, 11.5])
def test_slope_has_the_right_angle(deg):
    h = _h(0, deg)
    sel = terrain.XS > terrain.START_PAD + 0.1
    fit = np.polyfit(terrain.XS[sel], h[sel, 40], 1)[0]
    assert abs(np.rad2deg(np.arctan(fit)) - deg) < 0.05
    assert np.allclose(h[np.abs(terrain.XS) < terrain.START_PAD], 0.0)  # flat start pad
    assert np.ptp(h[:, 10:70], axis=1).max() < 1e-6  # no cross slope


@pytest.mark.parametrize("step", [-0.1, -0.04, 0.05, 0.1])
def test_stairs_step_height_and_direction(step):
    h = _h(1, step)[:, 40]
    d = np.diff(h)
    risers = d[np.abs(d) > 1e-6]
    np.testing.assert_allclose(risers, step, atol=1e-6)
    flight = terrain.XS[terrain.XS >= terrain.START_PAD]
    assert len(risers) == int(
        np.ceil((flight[-1] - terrain.START_PAD) / terrain.STAIR_TREAD + 1e-6)
    )
    # descending (negative) starts the robot on top: everything ahead is lower
    ahead = h[terrain.XS > terrain.START_PAD + 0.01]
    assert np.all(np.sign(ahead) == np.sign(step))


@pytest.mark.parametrize("hmax", [-0.1, 0.03, 0.1])
def test_uneven_squares_are_uniform_in_zero_to_max(hmax):
    h = _h(2, hmax, seed=3)
    far = np.abs(terrain.XS) > terrain.START_PAD + 0.2
    vals = h[far]
    assert np.all(vals * np.sign(hmax) >= -1e-7) and np.all(np.abs(vals) <= abs(hmax) + 1e-7)
    ix, _ = map(np.asarray, terrain.square_index(jnp.asarray(terrain.XS), 0.0))
    _, iy = map(np.asarray, terrain.square_index(0.0, jnp.asarray(terrain.YS)))
    squares = {}
    for i in np.where(far)[0]:
        for j in range(terrain.NY):
            squares.setdefault((ix[i], iy[j]), set()).add(float(h[i, j]))
    assert all(len(v) == 1 for v in squares.values())  # one height per square
    u = np.array([next(iter(v)) for v in squares.values()]) / hmax
    assert 0.35 < u.mean() < 0.65 and u.max() > 0.85 and u.min() < 0.15  # ~U(0, 1)
    assert not np.allclose(_h(2, hmax, seed=4), h)  # the key changes the terrain


@pytest.mark.parametrize("width", [0.25, 0.5, 0.75])
def test_beam_width_and_drop(width):
    h = _h(3, width)
    top = h[50] > -0.5
    measured = top.sum() * terrain.DY
    assert abs(measured - width) <= terrain.DY + 1e-6
    assert np.all(h[50][~top] == -terrain.BEAM_DROP)
    assert np.all(np.abs(terrain.YS[top]) <= width / 2 + 1e-6)


def test_cell_params_and_noise():
    np.testing.assert_allclose(
        terrain.cell_param(jnp.arange(20)), np.linspace(-11.5, 11.5, 20), atol=1e-5
    )
    np.testing.assert_allclose(terrain.cell_param(jnp.array([60, 79])), [0.25, 0.75], atol=1e-6)
    keys = jax.random.split(jax.random.key(1), 4000)
    p = jax.vmap(lambda k: terrain.cell_task(jnp.int32(30), k, noise=True).param)(keys)
    assert abs(float(np.std(p)) - terrain.CELL_WIDTH[1]) < 0.1 * terrain.CELL_WIDTH[1]
    assert abs(float(np.mean(p)) - float(terrain.cell_param(jnp.int32(30)))) < 0.001


def test_hfield_layout_round_trip():
    h = _h(0, 8.0)
    data = np.asarray(terrain.to_hfield_data(jnp.asarray(h)))
    back = terrain.from_hfield_data(data)
    np.testing.assert_allclose(back, h, atol=1e-5)


def test_parse_env_errors():
    assert terrain.parse_env("stairs:19")[2] == 39
    assert terrain.parse_env("slope=-5.0")[:2] == (0, -5.0)
    with pytest.raises(ValueError, match="unknown environment type 'lava'"):
        terrain.parse_env("lava:3")
    with pytest.raises(ValueError, match=r"bad cell index '20' for beam; allowed: 0..19"):
        terrain.parse_env("beam:20")
    with pytest.raises(ValueError, match=r"beam=0.1 out of range \[0.25, 0.75\]"):
        terrain.parse_env("beam=0.1")
