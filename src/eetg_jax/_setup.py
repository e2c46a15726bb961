"""Process setup that must happen before mujoco is first imported (imported by
``eetg_jax/__init__.py``; only the standard library here, so ``--help`` stays fast).

* ``MUJOCO_GL``: mujoco picks its OpenGL platform when it is imported, so the choice is
  made here: EGL where an NVIDIA GPU is present (``/dev/nvidia0`` or ``libEGL_nvidia``),
  OSMesa (software) otherwise. A value the user set is kept. ``require_gl()`` turns a
  missing library into one clear error naming the Debian package.
* ``XLA_FLAGS``: ``cap_cpu_isa()`` caps XLA's CPU code at AVX2 on x86-64
  (``--xla_cpu_max_isa``), read when JAX's CPU backend starts, so a CPU with AVX-512
  compiles the controller, observation and reward as an AVX2 one does: with or without FMA
  and AVX2, one episode's spawn pose already differs by an ulp and its return by 3 after
  5 s (experiments/isa_divergence.py, results/isa_divergence/). ``EETG_XLA_MAX_ISA`` picks
  another cap (``native``: none); a ``--xla_cpu_max_isa`` already in XLA_FLAGS is kept.
* ``quiet_optional_backends()``: MJX prints "Failed to import warp: ..." (twice) when its
  optional Warp backend is absent; that one message is dropped, nothing else.
"""

from __future__ import annotations

import contextlib
import ctypes.util
import glob
import os
import platform
import sys

# backend -> (the library mujoco loads, the Debian package that has it)
GL_LIBRARIES = {"egl": ("EGL", "libegl1"), "osmesa": ("OSMesa", "libosmesa6")}
_NVIDIA_EGL = (
    "/usr/lib/x86_64-linux-gnu/libEGL_nvidia.so*",
    "/usr/lib64/libEGL_nvidia.so*",
    "/usr/lib/libEGL_nvidia.so*",
    "/usr/lib/aarch64-linux-gnu/libEGL_nvidia.so*",
)
_QUIET_PREFIXES = ("Failed to import warp:", "Failed to import mujoco_warp:")


def has_gpu() -> bool:
    """An NVIDIA device node or its EGL vendor library (cheap checks, no subprocess)."""
    return os.path.exists("/dev/nvidia0") or any(glob.glob(p) for p in _NVIDIA_EGL)


def select_gl() -> str:
    """Sets MUJOCO_GL (and PYOPENGL_PLATFORM to match) unless the user set it; returns it."""
    gl = os.environ.get("MUJOCO_GL") or ("egl" if has_gpu() else "osmesa")
    os.environ["MUJOCO_GL"] = gl
    if gl in GL_LIBRARIES:
        os.environ.setdefault("PYOPENGL_PLATFORM", gl)
    return gl


DEFAULT_CPU_ISA = "AVX2"  # the widest set both this project's CPUs and CI's have in common
X86_64 = ("x86_64", "amd64")


def cap_cpu_isa() -> str | None:
    """Adds ``--xla_cpu_max_isa`` to XLA_FLAGS unless one is set; returns the cap in force
    (None: the CPU's own). Only takes effect before JAX's CPU backend starts."""
    flags = os.environ.get("XLA_FLAGS", "")
    for f in flags.split():
        if f.startswith("--xla_cpu_max_isa="):
            return f.split("=", 1)[1]
    isa = os.environ.get("EETG_XLA_MAX_ISA", DEFAULT_CPU_ISA)
    if isa.lower() == "native":
        return None
    if "EETG_XLA_MAX_ISA" not in os.environ and platform.machine().lower() not in X86_64:
        return None  # AVX2 names an x86 set: an ARM CPU (e.g. a laptop's) keeps its own
    os.environ["XLA_FLAGS"] = f"{flags} --xla_cpu_max_isa={isa}".strip()
    return isa


class GLUnavailableError(RuntimeError):
    """The OpenGL library of MUJOCO_GL is not installed."""


def require_gl() -> str:
    """The selected backend, or GLUnavailableError naming the Debian package to install."""
    gl = os.environ.get("MUJOCO_GL", "")
    if gl not in GL_LIBRARIES:
        return gl  # glfw / glx / a user choice: mujoco reports its own errors
    lib, package = GL_LIBRARIES[gl]
    if ctypes.util.find_library(lib) is None:
        other = "egl" if gl == "osmesa" else "osmesa"
        raise GLUnavailableError(
            f"rendering with MUJOCO_GL={gl} needs lib{lib}, which is not installed: "
            f"apt-get install {package} "
            f"(or set MUJOCO_GL={other} and install {GL_LIBRARIES[other][1]})"
        )
    return gl


class _LineFilter:
    """A text stream that drops whole lines starting with one of ``prefixes``."""

    def __init__(self, stream, prefixes):
        self.stream, self.prefixes, self.buf = stream, prefixes, ""

    def write(self, s: str) -> int:
        self.buf += s
        *lines, self.buf = self.buf.split("\n")
        for line in lines:
            if not line.startswith(self.prefixes):
                self.stream.write(line + "\n")
        return len(s)

    def flush(self) -> None:
        if self.buf and not self.buf.startswith(self.prefixes):
            self.stream.write(self.buf)
        self.buf = ""
        self.stream.flush()

    def __getattr__(self, name):
        return getattr(self.stream, name)


@contextlib.contextmanager
def quiet_optional_backends():
    """Drops MJX's "Failed to import warp" lines printed while this block imports it."""
    saved = sys.stdout
    sys.stdout = filt = _LineFilter(saved, _QUIET_PREFIXES)
    try:
        yield
    finally:
        filt.flush()
        sys.stdout = saved
