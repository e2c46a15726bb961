"""The C backend's physics loop in C (``c_rollout.c``), built on first use against the
installed MuJoCo and loaded with ctypes.

``rollout_c.CPhysics`` steps its worlds either through ``mujoco.rollout`` in calls of
``C_CALL_STEPS`` physics steps (the state and a rebuilt warm start carried between calls in
numpy), or through this kernel, which runs the same sequence of MuJoCo calls for a whole
segment in one C call: bit for bit the same states (``tests/test_c_kernel.py``), without a
Python round trip and a thread-pool dispatch per control step, and with each world's model
in cache for all its steps (docs/benchmarks.md, "The C path against bare
mujoco.rollout").

The shared library is compiled once per source, MuJoCo build and compiler into
``$EETG_KERNEL_DIR`` (default ``~/.cache/eetg_jax/kernels``) with the system C compiler
(``$CC``, default ``cc``). Without a compiler, or with ``EETG_C_KERNEL=0``, ``load``
returns None and the C backend uses ``mujoco.rollout`` (same numbers, slower).
"""

from __future__ import annotations

import ctypes
import functools
import glob
import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import mujoco
import numpy as np

SOURCE = Path(__file__).with_name("c_rollout.c")
FLAGS = ("-O2", "-fPIC", "-shared", "-std=c11", "-ffp-contract=off", "-fno-fast-math")


def _mujoco_paths() -> tuple[Path, Path]:
    """(include dir, libmujoco) of the installed mujoco package."""
    root = Path(mujoco.__file__).parent
    libs = sorted(glob.glob(str(root / "libmujoco.so*"))) or sorted(
        glob.glob(str(root / "libmujoco*.dylib"))
    )
    if not libs:
        raise FileNotFoundError(f"no libmujoco next to {mujoco.__file__}")
    return root / "include", Path(libs[0])


def _build(out_dir: Path) -> Path:
    include, lib = _mujoco_paths()
    cc = os.environ.get("CC", "cc")
    if shutil.which(cc) is None:
        raise FileNotFoundError(f"C compiler {cc!r} not found")
    key = hashlib.sha256(
        SOURCE.read_bytes()
        + str(lib.resolve()).encode()
        + mujoco.__version__.encode()
        + cc.encode()
        + " ".join(FLAGS).encode()
    ).hexdigest()[:16]
    target = out_dir / f"c_rollout_{key}.so"
    if target.exists():
        return target
    out_dir.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=out_dir)  # then an atomic rename
    os.close(fd)
    cmd = [cc, *FLAGS, f"-I{include}", "-o", tmp, str(SOURCE), str(lib), "-pthread"]
    cmd.append(f"-Wl,-rpath,{lib.parent}")
    try:
        subprocess.run(cmd, check=True, capture_output=True, text=True)
        os.replace(tmp, target)
    except subprocess.CalledProcessError as e:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{e.stderr}") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target


class Kernel:
    """``eetg_rollout`` of c_rollout.c: nroll worlds for nstep physics steps."""

    def __init__(self, path: Path):
        self.path = path
        self.lib = ctypes.CDLL(str(path))
        f = self.lib.eetg_rollout
        ptr = ctypes.c_void_p
        f.argtypes = [ptr, ptr, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_int]
        f.argtypes += [ptr] * 5 + [ctypes.c_double]
        f.restype = ctypes.c_int
        self.fn = f
        g = self.lib.eetg_step_packed
        g.argtypes = [ptr, ptr] + [ctypes.c_int] * 6 + [ptr, ctypes.c_int, ptr, ctypes.c_int]
        g.argtypes += [ptr, ctypes.c_double, ctypes.c_double] + [ptr] * 5
        g.restype = ctypes.c_int
        self.packed_fn = g

    def rollout(
        self,
        model_ptrs: np.ndarray,
        data_ptrs: np.ndarray,
        state0: np.ndarray,
        warm0: np.ndarray,
        ctrl: np.ndarray,
        call_steps: int,
        dt: float,
        state: np.ndarray,
        sens: np.ndarray,
    ) -> None:
        """Fills ``state`` [n, T, nstate] and ``sens`` [n, T, nsensordata] (C-contiguous
        float64, as every input) from n worlds' models (``MjModel._address``, uintp [n]),
        the threads' datas (uintp [nthread]), state0 [n, nstate], warm0 [n, nv] and ctrl
        [n, T, nu]."""
        n, t = ctrl.shape[:2]
        arrays = (model_ptrs, data_ptrs, state0, warm0, ctrl, state, sens)
        for a in arrays:  # the C side reads raw pointers: nothing else will do
            assert a.flags.c_contiguous, "kernel arrays must be C-contiguous"
        assert model_ptrs.dtype == np.uintp and data_ptrs.dtype == np.uintp
        assert state0.shape[0] == warm0.shape[0] == model_ptrs.shape[0] == n
        assert state.shape[:2] == (n, t) and sens.shape[:2] == (n, t)
        self.fn(
            model_ptrs.ctypes.data,
            data_ptrs.ctypes.data,
            data_ptrs.shape[0],
            n,
            t,
            call_steps,
            state0.ctypes.data,
            warm0.ctypes.data,
            ctrl.ctypes.data,
            state.ctypes.data,
            sens.ctypes.data,
            dt,
        )

    def step_packed(
        self,
        model_ptrs: np.ndarray,
        data_ptrs: np.ndarray,
        x: np.ndarray,
        out: np.ndarray,
        nsteps: int,
        substeps: int,
        call_steps: int,
        template_state: np.ndarray,
        t0: float,
        dt: float,
        scratch: tuple[np.ndarray, ...],
    ) -> None:
        """``CPhysics.step_packed`` for n worlds: x [n, n_in] float32 rows in, out [n, n_out]
        float32 rows (all but the torque columns) filled; scratch = (state0 [n, nstate],
        warm0 [n, nv], ctrl [n, T, nu], state [n, T, nstate], sens [n, T, nsensordata])
        float64, T = nsteps x substeps; sens holds the live worlds' sensors after."""
        n = x.shape[0]
        state0, warm0, ctrl, state, sens = scratch
        arrays = (model_ptrs, data_ptrs, x, out, template_state, *scratch)
        for a in arrays:
            assert a.flags.c_contiguous, "kernel arrays must be C-contiguous"
        assert x.dtype == out.dtype == np.float32 and model_ptrs.shape[0] == n
        assert all(a.shape[0] == n and a.dtype == np.float64 for a in scratch)
        assert ctrl.shape[1] == state.shape[1] == sens.shape[1] == nsteps * substeps
        self.packed_fn(
            model_ptrs.ctypes.data,
            data_ptrs.ctypes.data,
            data_ptrs.shape[0],
            n,
            nsteps,
            substeps,
            call_steps,
            ctrl.shape[2],
            x.ctypes.data,
            x.shape[1],
            out.ctypes.data,
            out.shape[1],
            template_state.ctypes.data,
            t0,
            dt,
            state0.ctypes.data,
            warm0.ctypes.data,
            ctrl.ctypes.data,
            state.ctypes.data,
            sens.ctypes.data,
        )


@functools.cache
def load() -> Kernel | None:
    """The built kernel, or None (``EETG_C_KERNEL=0``, or it cannot be built: a warning
    says why, once)."""
    if os.environ.get("EETG_C_KERNEL", "1") == "0":
        return None
    out = Path(os.environ.get("EETG_KERNEL_DIR", Path.home() / ".cache" / "eetg_jax" / "kernels"))
    try:
        return Kernel(_build(out))
    except (OSError, RuntimeError) as e:
        warnings.warn(
            f"the C backend's kernel could not be built ({e}); stepping through "
            "mujoco.rollout instead (the same numbers, slower)",
            stacklevel=2,
        )
        return None
