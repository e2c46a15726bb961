"""Small shared helpers (not jitted)."""

from __future__ import annotations

import os
import platform
import sys
import threading
import time
from pathlib import Path
from typing import Any

import jax


def enable_compile_cache(path: str | os.PathLike | None = None) -> None:
    """Keeps MJX compiles between processes (JAX's persistent compilation cache).

    EETG_COMPILE_CACHE=0 turns it off; the default folder is .cache/jax under the working
    directory (the repository root for make and pytest; no path into the installed package).
    """
    if os.environ.get("EETG_COMPILE_CACHE", "1") == "0":
        return
    path = Path(path or os.environ.get("EETG_COMPILE_CACHE_DIR", Path.cwd() / ".cache" / "jax"))
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


# ------------------------------------------------------------------ where a result was made
def _cpu_model() -> str:
    """The CPU's model name: /proc/cpuinfo's first ``model name`` line (Linux on x86), else
    the architecture. platform.processor() is left out: on Linux and macOS it runs
    ``uname -p`` in a subprocess, and on Linux it mostly answers the architecture anyway."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("model name"):
                    name = line.partition(":")[2].strip()
                    if name:
                        return name
    except OSError:
        pass
    return platform.machine() or "unknown"


def machine() -> dict[str, Any]:
    """The machine a result was made on, written beside it (summary.json, evaluation.json,
    adaptation.json, bench and experiment JSONs): CPU model, logical cores, OS platform,
    the accelerator JAX runs on and how many. Timings mean little without it, and a
    device kind of "cpu" alone does not say which CPU. Cheap: one file read, no subprocess
    (JAX's backend starts if it has not yet)."""
    return {
        "cpu": _cpu_model(),
        "cores": os.cpu_count() or 0,
        "platform": platform.platform(),
        "accelerator": jax.devices()[0].device_kind,
        "devices": jax.device_count(),
        # XLA's CPU code is compiled for this instruction set (eetg_jax._setup.cap_cpu_isa)
        "xla_cpu_max_isa": _xla_cpu_max_isa(),
        # a CPU's numbers can move with the code as much as with the chip: XLA's (jax), the
        # physics (mujoco) and the C library's sin/cos/exp (glibc)
        "software": _software(),
    }


def _software() -> dict[str, str]:
    from importlib import metadata

    out = {"python": platform.python_version(), "libc": " ".join(platform.libc_ver()).strip()}
    for dist in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "-"
    return out


def _xla_cpu_max_isa() -> str:
    for f in os.environ.get("XLA_FLAGS", "").split():
        if f.startswith("--xla_cpu_max_isa="):
            return f.split("=", 1)[1]
    return "native"


def machine_name(m: Any) -> str:
    """One line naming a result's machine, from either form a file holds: a string (files
    written before ``machine()``: platform.platform() or a label), or ``machine()``'s dict
    (its optional "name", a label given on the command line, first)."""
    if isinstance(m, str):
        return m
    if not isinstance(m, dict):
        return "?"
    if m.get("name"):
        return str(m["name"])
    cpu = f"{m.get('cpu', '?')}, {m.get('cores', '?')} cores"
    acc, n = m.get("accelerator"), m.get("devices", 1)
    if acc and acc != "cpu":
        return f"{n} x {acc} ({cpu})" if n and n > 1 else f"{acc} ({cpu})"
    return cpu


# ------------------------------------------------------------------ --quiet and the progress line
_QUIET = [False]


def set_quiet(on: bool) -> None:
    """--quiet: no progress line and no informational prints (the CLI drops stdout)."""
    _QUIET[0] = bool(on)


def quiet() -> bool:
    return _QUIET[0]


class QuietStdout:
    """sys.stdout while a command runs: forwards to the real stream unless --quiet."""

    def __init__(self, stream):
        self._stream = stream

    def write(self, s: str) -> int:
        return len(s) if quiet() else self._stream.write(s)

    def flush(self) -> None:
        self._stream.flush()

    def __getattr__(self, name):
        return getattr(self._stream, name)


class StatusLine:
    """One line on stderr rewritten in place (``\\r``, padded over a longer old line),
    ended by ``close``. Off when disabled or under --quiet. ``tick`` > 0 redraws the
    last text every ``tick`` s with the seconds elapsed, so a line stays live through
    one long jitted call (a compile, an evaluation)."""

    def __init__(self, enabled: bool = True, tick: float = 0.0):
        self.enabled = enabled and not quiet()
        self._width, self._text, self._t0 = 0, "", time.time()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = None
        if self.enabled and tick > 0:
            self._thread = threading.Thread(target=self._ticker, args=(tick,), daemon=True)
            self._thread.start()

    def _ticker(self, tick: float) -> None:
        while not self._stop.wait(tick):
            self._draw()

    def _draw(self) -> None:
        with self._lock:
            if not self._text:
                return
            line = self._text + (f"  {time.time() - self._t0:.0f} s" if self._thread else "")
            sys.stderr.write("\r" + line + " " * max(0, self._width - len(line)))
            sys.stderr.flush()
            self._width = len(line)

    def show(self, text: str) -> None:
        if self.enabled:
            self._text = text
            self._draw()

    def close(self, clear: bool = False) -> None:
        """Ends the line (``clear``: blanks it instead, e.g. before an error message)."""
        self._stop.set()
        if self.enabled and self._width:
            with self._lock:
                sys.stderr.write("\r" + " " * self._width + "\r" if clear else "\n")
                sys.stderr.flush()
                self._width = 0


def bar(done: float, total: float, width: int = 24) -> str:
    """``[#####-----]`` of done / total."""
    frac = min(done / max(total, 1), 1.0) if total else 0.0
    n = int(frac * width)
    return "[" + "#" * n + "-" * (width - n) + "]"


class Stages:
    """A command's progress line over named stages: ``stage(text)`` shows
    ``<label>: <text>`` (optionally ``i/n``) with the elapsed seconds ticking."""

    def __init__(self, label: str, enabled: bool = True, tick: float = 1.0):
        self.label, self.line = label, StatusLine(enabled, tick)

    def stage(self, text: str, done: int | None = None, total: int | None = None) -> None:
        count = f"{bar(done or 0, total, 16)} {done or 0}/{total} " if total else ""
        self.line.show(f"{self.label}: {count}{text}")

    def close(self, clear: bool = False) -> None:
        self.line.close(clear)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc):
        self.close(clear=exc_type is not None)  # an error's message then starts the line
