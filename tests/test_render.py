"""Rendering out of the box: the GL backend picked before mujoco loads, a small video
with frames that are not blank, and a scene whose looks changed but whose physics did not."""

import os
import re
import subprocess
import sys

import imageio.v2 as imageio
import jax
import mujoco
import numpy as np
import pytest

from eetg_jax import _setup, tg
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
