"""Rendering out of the box: the GL backend picked before mujoco loads, a small video
with frames that are not blank, a scene whose looks changed but whose physics did not,
and a drawn terrain that is the surface the feet collide with (depth against rays cast
at MuJoCo C's column boxes and ramp)."""

import copy
import os
import re
import subprocess
import sys

import imageio.v2 as imageio
import jax
import mujoco
import numpy as np
import pytest

from eetg_jax import _setup, render, rollout_c, tg
from eetg_jax.envs.a1 import terrain
from eetg_jax.envs.a1.env import MODELS_DIR
from eetg_jax.render import render_rollout

_PHYSICS_FIELDS = (
    "geom_size",
    "geom_pos",
    "geom_friction",
    "geom_solref",
    "geom_solimp",
    "geom_contype",
    "geom_conaffinity",
    "geom_condim",
    "body_mass",
    "body_inertia",
    "dof_damping",
    "jnt_range",
    "actuator_gainprm",
    "actuator_biasprm",
    "hfield_size",
    "hfield_nrow",
    "hfield_ncol",
)


def _cell_world(cell: int):
    task = terrain.cell_task(np.int32(cell))
    return jax.tree.map(lambda a: np.asarray(a)[None], task)


@pytest.mark.slow
@pytest.mark.gl
@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_render_writes_frames_that_are_not_blank(env, tmp_path, suffix):
    out = str(tmp_path / f"walk{suffix}")
    tasks = _cell_world(56)
    x = tg.parse_tg("swing=0.08,turn=0,lift=0.05,y=0,gait=trot")
    info = render_rollout(
        env,
        x,
        tasks,
        jax.random.key(1),
        np.int32(56),
        out,
        fps=15,
        width=96,
        height=64,
        num_steps=12,
    )
    assert info["frames"] == 4 and os.path.getsize(out) > 500
    frames = np.asarray(imageio.mimread(out))
    assert frames.shape[1:3] == (64, 96)
    for f in frames:  # sky, floor and robot: many distinct colours, not one flat colour
        assert f.std() > 10 and len(np.unique(f.reshape(-1, 3), axis=0)) > 50
    top, bottom = frames[0][:10].mean(axis=(0, 1)), frames[0][-10:].mean(axis=(0, 1))
    assert top[2] > top[0]  # a blue sky above
    assert np.abs(top - bottom).sum() > 30  # a floor of another colour below


def test_the_scene_changed_looks_not_physics():
    """scene.xml with its sky, textures, materials, lights and visual block removed
    compiles to the same physics."""
    xml = (MODELS_DIR / "scene.xml").read_text()
    bare = re.sub(r"<visual>.*?</visual>", "", xml, flags=re.S)
    bare = re.sub(r"<(texture|material|light)\b[^>]*/>", "", bare)
    bare = re.sub(r'\s(material)="[^"]*"', "", bare)
    assets = {"a1.xml": (MODELS_DIR / "a1.xml").read_bytes()}
    dressed = mujoco.MjModel.from_xml_path(str(MODELS_DIR / "scene.xml"))
    plain = mujoco.MjModel.from_xml_string(bare, assets)
    assert dressed.ntex >= 2 and dressed.nlight >= 2 and plain.ntex == 0
    for name in _PHYSICS_FIELDS:
        np.testing.assert_array_equal(getattr(dressed, name), getattr(plain, name), err_msg=name)
    for name in (
        "timestep",
        "iterations",
        "ls_iterations",
        "integrator",
        "disableflags",
        "cone",
        "solver",
    ):
        assert getattr(dressed.opt, name) == getattr(plain.opt, name), name


def test_gl_backend_is_chosen_before_mujoco_and_a_user_choice_wins():
    code = (
        "import os, eetg_jax, eetg_jax.envs.a1.env; "
        "print(os.environ['MUJOCO_GL'], os.environ.get('PYOPENGL_PLATFORM'))"
    )
    base = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    auto = subprocess.run(
        [sys.executable, "-c", code], env=base, capture_output=True, text=True, check=True
    )
    want = "egl" if _setup.has_gpu() else "osmesa"
    assert auto.stdout.split() == [want, want]
    assert "Failed to import warp" not in auto.stdout + auto.stderr
    user = subprocess.run(
        [sys.executable, "-c", code],
        env={**base, "MUJOCO_GL": "glfw"},
        capture_output=True,
        text=True,
        check=True,
    )
    assert user.stdout.split() == ["glfw", "None"]


def test_a_missing_gl_library_names_the_debian_package(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    monkeypatch.setattr(_setup.ctypes.util, "find_library", lambda name: None)
    with pytest.raises(_setup.GLUnavailableError, match="apt-get install libosmesa6"):
        _setup.require_gl()
    monkeypatch.setenv("MUJOCO_GL", "egl")
    with pytest.raises(_setup.GLUnavailableError, match="apt-get install libegl1"):
        _setup.require_gl()


def test_the_warp_filter_keeps_other_lines(capsys):
    with _setup.quiet_optional_backends():
        print("Failed to import warp:", "No module named 'warp'")
        print("a real message")
        print("Failed to import mujoco_warp: x")
    assert capsys.readouterr().out == "a real message\n"


# ------------------------------------------------- the drawn surface is the physics' one
def _world(cell: int) -> np.ndarray:
    """A cell's terrain vector, as the env spawns it (contact heights and the ramp)."""
    task = terrain.cell_task(np.int32(cell))
    h = terrain.to_hfield_data(terrain.contact_heights(task, jax.random.key(0)))
    return np.asarray(terrain.terrain_vector(h, task), np.float64)


def _depth(m, cam, width=64, height=48):
    """Depth image [H, W] (m along the view axis) of ``m`` with the robot out of sight,
    and the pixel rays' origin and unit directions [H, W, 3] (pixel centres)."""
    m.vis.quality.offsamples = 0  # one sample at each pixel's centre, as a ray
    d = mujoco.MjData(m)
    d.qpos[:] = m.qpos0
    d.qpos[2] = 50.0
    mujoco.mj_kinematics(m, d)
    mujoco.mj_camlight(m, d)
    with mujoco.Renderer(m, height, width) as r:
        r.enable_depth_rendering()
        r.update_scene(d, camera=cam)
        depth = r.render().copy()
        g = mujoco.mjv_averageCamera(r.scene.camera[0], r.scene.camera[1])  # mono: the mean eye
    fwd, up = np.asarray(g.forward, float), np.asarray(g.up, float)
    half_w = g.frustum_width or g.frustum_top * width / height  # 0: from the aspect
    xs = g.frustum_center + half_w * ((np.arange(width) + 0.5) / width * 2 - 1)
    ys = g.frustum_top - (g.frustum_top - g.frustum_bottom) * (np.arange(height) + 0.5) / height
    rays = fwd * g.frustum_near + np.cross(fwd, up) * xs[None, :, None] + up * ys[:, None, None]
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    depth[depth > 0.9 * g.frustum_far] = np.inf  # the sky
    return depth, np.asarray(g.pos, float), rays, fwd


def _physics_depth(env, world, pos, rays, fwd):
    """The same rays cast at MuJoCo C's collision model of the world (its column boxes and
    the ramp, rollout_c.CPhysics; the heightfield, out of contact there, moved away)."""
    phys = rollout_c.physics_for(env.config)
    mc = copy.deepcopy(phys.base)
    phys._set_terrain(mc, world)
    mc.geom_pos[mc.geom("floor").id] = [0.0, 0.0, -100.0]
    d = mujoco.MjData(mc)
    d.qpos[:] = mc.qpos0
    d.qpos[2] = 50.0
    mujoco.mj_kinematics(mc, d)
    gid = np.zeros(1, np.int32)
    dist = np.array([mujoco.mj_ray(mc, d, pos, v, None, 1, -1, gid) for v in rays.reshape(-1, 3)])
    z = dist.reshape(rays.shape[:2]) * (rays @ fwd)
    return np.where(dist.reshape(rays.shape[:2]) < 0, np.inf, z)


def _camera(lookat, distance, azimuth, elevation):
    cam = mujoco.MjvCamera()
    cam.lookat[:], cam.distance, cam.azimuth, cam.elevation = lookat, distance, azimuth, elevation
    return cam


# cell, camera (lookat, distance, azimuth, elevation): risers seen from below the flight
# (they face -x), beam edges (y-facing, 2 cm samples), the pad's end on both slopes, squares
_VIEWS = {
    "stairs +0.1 m": (39, ([0.9, 0.0, 0.25], 1.2, 20.0, -25.0)),
    "stairs -0.1 m": (20, ([0.9, 0.0, -0.2], 1.2, 160.0, -25.0)),
    "beam 0.25 m": (60, ([0.6, 0.1, 0.0], 1.0, 120.0, -35.0)),
    "slope +11.5 deg": (19, ([0.34, 0.0, 0.0], 1.0, 200.0, -20.0)),
    "slope -11.5 deg": (0, ([0.34, 0.0, -0.05], 1.0, 160.0, -20.0)),
    "uneven 0.1 m": (59, ([1.0, 0.0, 0.0], 1.5, 150.0, -40.0)),
}


@pytest.mark.gl
@pytest.mark.parametrize("view", list(_VIEWS))
def test_the_drawn_surface_is_the_one_the_feet_touch(env, view):
    """Each pixel's drawn depth is where its ray meets MuJoCo C's column boxes and ramp
    (within 1 mm on 99.5 % of the pixels: a ray at a pixel's centre may graze an edge);
    MuJoCo's own heightfield drawing (triangles between samples) is off on risers and beam
    edges by centimetres."""
    cell, cam = _VIEWS[view]
    world = _world(cell)
    m, mesh = render.render_model(env)
    render.load_surface(m, mesh, world)
    depth, pos, rays, fwd = _depth(m, _camera(*cam))
    want = _physics_depth(env, world, pos, rays, fwd)
    hit = np.isfinite(want)
    assert hit.mean() > 0.5 and (np.isfinite(depth) == hit).mean() > 0.995
    both = hit & np.isfinite(depth)
    assert (np.abs(depth[both] - want[both]) < 1e-3).mean() > 0.995
    if view.startswith(("stairs", "beam")):  # the heightfield as MuJoCo draws it
        m0 = copy.deepcopy(env.mj_model)
        terrain.load_terrain_vector(m0, world, m0.geom("ramp").id)
        old, *_ = _depth(m0, _camera(*cam))
        assert (np.abs(old[both] - want[both]) > 1e-2).mean() > 0.03


@pytest.mark.gl
@pytest.mark.parametrize("cell", [0, 19])
def test_a_slope_has_no_pit_and_no_notch_at_the_pad_end(env, cell):
    """From beside the field (looking +y), the slope world's side is solid from the
    surface (pad, then the ramp's top edge as posed) down to the field's floor: every ray
    that meets the side's plane below the surface meets it there, without a gap at the
    pad's end. MuJoCo's drawing of the env's model (the ramp a 0.5 m slab over the empty
    heightfield) has one."""
    world = _world(cell)
    th = np.deg2rad(float(terrain.cell_param(np.int32(cell))))
    cam = _camera([terrain.RAMP_X0, terrain.Y_MIN, -0.6], 2.5, 90.0, 0.0)

    def side_hits(m):
        depth, pos, rays, fwd = _depth(m, cam)
        t = (terrain.Y_MIN - pos[1]) / rays[..., 1]  # where each ray meets the side's plane
        p = pos + rays * t[..., None]
        run = p[..., 0] - terrain.RAMP_X0
        surface = np.where(run > 0, run * np.tan(th), 0.0)
        below = (
            (np.abs(run) < 0.6) & (p[..., 2] < surface - 0.01) & (p[..., 2] > terrain.Z_BASE + 0.01)
        )
        at_side = np.abs(depth - t * (rays @ fwd)) < 1e-3
        return below, at_side

    m, mesh = render.render_model(env)
    render.load_surface(m, mesh, world)
    below, at_side = side_hits(m)
    assert below.sum() > 200 and at_side[below].all()
    m0 = copy.deepcopy(env.mj_model)
    terrain.load_terrain_vector(m0, world, m0.geom("ramp").id)
    below0, at_side0 = side_hits(m0)
    assert (~at_side0[below0]).mean() > 0.2
