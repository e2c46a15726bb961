"""EETG in JAX / MuJoCo MJX. Importing the package picks the OpenGL backend of mujoco's
renderer before mujoco is imported (``_setup.py``: EGL with a GPU, OSMesa otherwise;
an exported MUJOCO_GL wins)."""

from eetg_jax._setup import select_gl as _select_gl

_select_gl()
