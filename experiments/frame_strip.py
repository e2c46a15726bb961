"""One image of what a run's robot does: for each cell, `render --run` (policy on, or
`CELL/tg` for the elite TG alone), and the frames at 0, 1, ..., 5 s side by side, one row
per cell.

    python experiments/frame_strip.py results/eetg-paper-s0 docs/img/eetg-paper-s0-frames.jpg \
        slope:2 stairs:5 stairs:19 uneven:15 beam:10 beam:10/tg

Each render's JSON line (distance walked, fell, the TG) is printed.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
from PIL import Image

FRAME_STEPS = (0, 30, 60, 90, 120, 150)  # 30 fps: 0, 1, ..., 5 s


def main(run: str, out: str, cells: list[str]) -> None:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for spec in cells:
            cell, _, mode = spec.partition("/")
            clip = Path(tmp) / f"{cell.replace(':', '_')}_{mode or 'policy'}.mp4"
            cmd = [sys.executable, "-m", "eetg_jax", "render", "--run", run, "--env", cell]
            cmd += ["--out", str(clip), "--width", "320", "--height", "240"]
            cmd += ["--no-policy"] if mode == "tg" else []
            proc = subprocess.run(cmd, capture_output=True, text=True, check=True)
            print(spec, proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else "")
            frames = imageio.mimread(clip, memtest=False)
            rows.append(np.concatenate([frames[min(i, len(frames) - 1)] for i in FRAME_STEPS], 1))
    img = Image.fromarray(np.concatenate(rows, 0))
    img.resize((img.width // 2, img.height // 2)).convert("RGB").save(out, quality=82)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], sys.argv[3:])
