"""``report RUN_DIR``: one self-contained RUN_DIR/report.html (html_report.py) with clips
of cells' TGs (and the run's policy), cached under RUN_DIR/report_media/. Without the
OpenGL library the clips need, the page is written without them and one line on stderr
names the package that adds them.

The clips' defaults: 320 x 240 pixels, the whole episode (the run's
``env.episode_seconds``), a frame every 4 control steps (15 fps: a 2 Hz gait gets 7
frames a cycle), for CLIPS_PER_TYPE cells of each type (the parameter range's ends and
evenly between; ``--clips-per-type 20``: all 80). The cost is the frame count times the
cost of a frame: the old default (80 clips of 2 s at 160 x 120) drew 80 x 31 frames; the
whole 5 s episode at 15 fps is 76 frames a clip, so 80 of them would cost about 2.5 times
as many frames, each about a quarter dearer to draw and twice as dear to encode at
320 x 240 (docs/cli.md has the measurements).
CLIPS_PER_TYPE cells keep ``make eetg``'s report stage where it was; fewer frames a second
would make a gait unreadable (at 7.5 fps a 2 Hz trot is 4 frames a cycle)."""

from __future__ import annotations

import dataclasses
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from eetg_jax.cli.common import Parser, float_in, int_in, run_dir_arg

CLIP_FORMAT = 2  # bump when the clips' look changes: cached ones are redrawn (2: the physics'
# columns and ramp, render.terrain_surface)
WIDTH, HEIGHT, EVERY = 320, 240, 4  # the clips' defaults (see the module docstring)
CLIPS_PER_TYPE = 8


def clip_cells(per_type: int) -> list[int]:
    """The cells that get a clip: ``per_type`` variants of each type, the range's ends and
    evenly between (all 20: every cell)."""
    from eetg_jax.envs.a1.terrain import NUM_TYPES, NUM_VARIANTS

    variants = sorted({round(v) for v in np.linspace(0, NUM_VARIANTS - 1, per_type)})
    return [t * NUM_VARIANTS + v for t in range(NUM_TYPES) for v in variants]


def _latest_checkpoint(run: Path) -> int | None:
    d = run / "checkpoints"
    steps = [int(p.name) for p in d.iterdir() if p.name.isdigit()] if d.is_dir() else []
    return max(steps) if steps else None


def _encode_mp4(frames, path: Path, fps: float) -> None:
    """H.264 MP4 (yuv420p plays in every browser); written beside, then moved in place."""
    import imageio.v2 as imageio

    tmp = path.with_name(path.stem + ".tmp.mp4")
    with warnings.catch_warnings():  # JAX warns on any fork; ffmpeg's is a fork + exec
        warnings.filterwarnings("ignore", "os.fork", RuntimeWarning)
        imageio.mimwrite(
            tmp,
            frames,
            format="FFMPEG",
            fps=fps,
            codec="libx264",
            quality=None,
            macro_block_size=8,
            pixelformat="yuv420p",
            ffmpeg_params=["-crf", "30", "-preset", "slow"],
            ffmpeg_log_level="error",
        )
    tmp.replace(path)


def render_clips(
    run: Path,
    seconds: float | None,
    width: int,
    height: int,
    every: int,
    stages,
    per_type: int = CLIPS_PER_TYPE,
) -> dict:
    """The clips of ``clip_cells(per_type)`` (one batched rollout, nominal cell parameters,
    ``seconds`` long: None, the whole episode) and the 80 cells' TG specs; reused from
    report_media/clips.json when the run and the settings match."""
    from eetg_jax import driver

    media = run / "report_media"
    index_path = media / "clips.json"
    _, cfg = driver.load_run_config(run)
    has_policy = getattr(cfg, "policy_episodes", 0) > 0
    seconds = float(cfg.env.episode_seconds if seconds is None else seconds)
    clip_at = clip_cells(per_type)
    key = {
        "format": CLIP_FORMAT,
        "checkpoint": _latest_checkpoint(run),
        "seconds": seconds,
        "size": [width, height],
        "every": every,
        "cells": clip_at,
        "policy": has_policy,
    }
    if index_path.is_file():
        try:
            index = json.loads(index_path.read_text())
            if index.get("key") == key and all((media / f).is_file() for f in index["files"]):
                return index
        except (json.JSONDecodeError, KeyError, TypeError):
            pass  # a damaged index: draw again
    import jax

    from eetg_jax import render, scoring, tg
    from eetg_jax import rollout as R
    from eetg_jax._setup import require_gl
    from eetg_jax.envs.a1.env import A1Env

    require_gl()  # before the compile: without a GL library the page has no clips
    stages.stage("restoring the run")
    cfg, genotypes, params, net, _ = driver.grid_controllers(run)
    # the run's own engine (config.json names it): the clips show the physics it trained in
    env = A1Env(dataclasses.replace(cfg.env, episode_seconds=seconds))
    cells = jax.numpy.asarray(clip_at, dtype=jax.numpy.int32)
    tasks, keys = R.cell_batch(cells, jax.random.key(cfg.seed), noise=False)
    n = len(clip_at)
    stages.stage(f"rolling out the {n} clips (one batched rollout; compiles first)")
    qpos, _, hfield = render.trajectories(
        env,
        genotypes[cells],
        tasks,
        keys,
        cells,
        scoring.policy_fn(net) if has_policy else None,
        jax.tree.map(lambda a: a[cells], params) if has_policy else None,
        stride=every,
    )
    media.mkdir(exist_ok=True)
    fps = 1.0 / (every * env.config.ctrl_dt)
    files = []
    frames = render.draw_worlds(env, qpos, hfield, width, height, fast=True)
    for i, (c, clip) in enumerate(zip(clip_at, frames, strict=True)):
        stages.stage("drawing clips", i + 1, n)
        files.append(f"cell_{c:02d}.mp4")
        _encode_mp4(clip, media / files[-1], fps)
    index = {
        "key": key,
        "cells": clip_at,
        "files": files,
        "tgs": [tg.format_tg(np.asarray(g)) for g in np.asarray(genotypes)],
    }
    tmp = index_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(index, indent=1))
    tmp.replace(index_path)
    return index


def write_report(
    run_dir,
    video: bool = True,
    seconds: float | None = None,
    width: int = WIDTH,
    height: int = HEIGHT,
    every: int = EVERY,
    progress: bool = True,
    per_type: int = CLIPS_PER_TYPE,
) -> dict:
    """Writes RUN_DIR/report.html; returns its path, size and what it holds."""
    from eetg_jax import html_report
    from eetg_jax._setup import GLUnavailableError
    from eetg_jax.envs.a1.terrain import NUM_CELLS
    from eetg_jax.utils import Stages

    run = Path(run_dir)
    t0 = time.time()
    data = html_report.gather(run)  # a damaged run is a one-line error before any progress
    with Stages("report", enabled=progress) as stages:
        clips, tgs, note, no_gl = {}, None, "Click a cell to play its clip.", None
        if not video:
            note = "No clips (report --no-video)."
        elif _latest_checkpoint(run) is None:
            note = "No clips: the run has no checkpoint yet."
        else:
            try:
                index = render_clips(run, seconds, width, height, every, stages, per_type)
            except GLUnavailableError as e:  # the page without clips, and one line saying why
                note, no_gl = f"No clips: {e}.", str(e)
            else:
                clips = {
                    str(c): html_report.data_uri(run / "report_media" / f)
                    for c, f in zip(index["cells"], index["files"], strict=True)
                }
                tgs = index["tgs"]
                if len(clips) < NUM_CELLS:
                    note = (
                        f"Click an underlined cell to play its clip ({len(clips)} of the "
                        f"{NUM_CELLS} cells: report --clips-per-type 20 draws them all)."
                    )
        stages.stage("writing report.html")
        text = html_report.page(data, clips, tgs, note)
        out = run / "report.html"
        tmp = run / "report.html.tmp"
        tmp.write_text(text)
        tmp.replace(out)
    if no_gl:  # after the progress line is gone
        print(f"report: written without clips: {no_gl}", file=sys.stderr)
    return {
        "report": str(out),
        "bytes": out.stat().st_size,
        "clips": len(clips),
        "evaluation": data["evaluation"] is not None,
        "wall_seconds": round(time.time() - t0, 1),
    }


def main(argv):
    p = Parser(
        prog="eetg_jax report",
        description="Write one self-contained RUN_DIR/report.html: config and budget, the 4 x 20 "
        "grid as heatmaps (fitness, return, distance, fall rate) where a click plays the cell's "
        "clip, training curves and the evaluation per type. Opens with no network.",
    )
    p.add_argument("run_dir", type=run_dir_arg)
    p.add_argument("--no-video", action="store_true", help="no clips (no rollout, no rendering)")
    p.add_argument(
        "--seconds",
        type=float_in("--seconds", 0.0, 30.0, lo_open=True),
        default=None,
        help="clip length (s, up to 30; default: the whole episode, the run's env.episode_seconds)",
    )
    p.add_argument(
        "--width",
        type=int_in("--width", 16, 1920),
        default=WIDTH,
        help=f"clip pixels (default {WIDTH})",
    )
    p.add_argument(
        "--height",
        type=int_in("--height", 16, 1080),
        default=HEIGHT,
        help=f"clip pixels (default {HEIGHT})",
    )
    p.add_argument(
        "--every",
        type=int_in("--every", 1, 60),
        default=EVERY,
        help=f"one frame every this many control steps (default {EVERY}: 15 fps)",
    )
    p.add_argument(
        "--clips-per-type",
        type=int_in("--clips-per-type", 1, 20),
        default=CLIPS_PER_TYPE,
        help=f"cells of each type that get a clip: the parameter range's ends and evenly between "
        f"(default {CLIPS_PER_TYPE}; 20: all 80 cells)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    args = p.parse_args(argv)
    if args.width % 2 or args.height % 2:
        p.error(f"--width {args.width} / --height {args.height}: H.264 needs even sizes")
    info = write_report(
        args.run_dir,
        not args.no_video,
        args.seconds,
        args.width,
        args.height,
        args.every,
        progress=not args.no_progress,
        per_type=args.clips_per_type,
    )
    print(json.dumps(info))
