"""EETG in JAX / MuJoCo MJX. Importing the package picks the OpenGL backend of mujoco's
renderer before mujoco is imported (``_setup.py``: EGL with a GPU, OSMesa otherwise;
an exported MUJOCO_GL wins) and caps XLA's CPU instruction set at AVX2 before JAX's CPU
backend starts, so a CPU with AVX-512 compiles as one with AVX2 only does
(``_setup.cap_cpu_isa``; docs/choices.md, "The same numbers on any x86-64 CPU")."""

from eetg_jax._setup import cap_cpu_isa as _cap_cpu_isa
from eetg_jax._setup import select_gl as _select_gl

_select_gl()
_cap_cpu_isa()
