"""Small shared helpers (not jitted)."""

from __future__ import annotations

import os
from pathlib import Path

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
