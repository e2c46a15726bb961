"""Robots and their worlds. One sub-package per robot: its environment (``reset/step``),
its terrain generator and its kinematics live together (mujoco_playground's layout); its
MJCF files, their generator and the facts they come from live in ``models/<robot>/`` at the
top level, shipped inside the package as ``eetg_jax/models/<robot>/`` (pyproject.toml), so a
non-editable install works and there is one copy."""

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parents[1]  # .../eetg_jax


def model_dir(robot: str) -> Path:
    """``models/<robot>/``: the copy installed inside the package (a wheel), else the
    checkout's top-level folder (an editable install or ``PYTHONPATH=src``)."""
    installed = _PACKAGE / "models" / robot
    return installed if installed.is_dir() else _PACKAGE.parents[1] / "models" / robot
