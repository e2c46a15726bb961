"""``report RUN_DIR``: one self-contained report.html of a real (tiny) EETG run, checked
as text and, after its scripts ran, in headless Chromium (DOM and a screenshot); runs
without a repertoire, without an evaluation or with a damaged history.csv get a page too."""

import contextlib
import io
import json
import re
import shutil
import subprocess
import time

import numpy as np
import pytest

from eetg_jax import cli

# 15-step episodes, 2 MAP-Elites chunks of 8, 2 ARS iterations of 4 rollouts, 1 replication;
# trained, evaluated and drawn on the MuJoCo C backend (no MJX physics to compile).
TINY = (
    "env.backend=c",
    "env.episode_seconds=0.25",
    "me.batch_size=8",
    "tg_episodes=56",
    "me_chunk=1",
    "ars.num_directions=2",
    "ars.top_directions=1",
    "policy_episodes=8",
    "ars_chunk=1",
    "eval_replications=1",
    "eval_batch=80",
)
SETS = [a for s in TINY for a in ("--set", s)]
# A clip in all 80 cells (the default is 8 a type), at the default size and length (320 x 240,
# the whole 0.25 s episode: 4 frames); every report of a copied run passes it too, so the
# cached clips match.
CLIP = ["--clips-per-type", "20"]


def _cli(argv):
    """(exit code, stdout, stderr) of the CLI run in-process."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli.main(argv)
        except SystemExit as e:
            code = e.code
    return code, out.getvalue(), err.getvalue()


def _ok(argv):
    code, out, err = _cli(argv)
    assert code == 0 and "Traceback" not in err, err[-2000:]
    return out, err


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A trained tiny run: its page before the evaluation, then with it (clips rendered,
    then the same page again from the cached clips)."""
    root = tmp_path_factory.mktemp("report")
    run = root / "eetg-tiny"
    _ok(["eetg", "--run-dir", str(run), "--no-evaluate", "--quiet", *SETS])
    _ok(["report", str(run), "--no-video", "--quiet"])
    before = (run / "report.html").read_text()
    _ok(["evaluate", str(run), "--quiet"])
    t0 = time.time()
    out, err = _ok(["report", str(run), *CLIP])
    first = time.time() - t0
    t0 = time.time()
    out2, _ = _ok(["report", str(run), *CLIP])
    return {
        "root": root,
        "run": run,
        "before_evaluation": before,
        "info": json.loads(out),
        "info_cached": json.loads(out2),
        "seconds": (first, time.time() - t0),
        "stderr": err,
    }


@pytest.mark.slow  # the tiny run and its 80 clips: about a minute
@pytest.mark.gl
def test_the_page_holds_grid_clips_curves_and_evaluation(tiny):
    page = (tiny["run"] / "report.html").read_text()
    assert tiny["info"]["clips"] == 80 and tiny["info"]["evaluation"]
    assert len(re.findall(r'<td class="cell[^"]*" data-cell="\d+"', page)) == 80
    assert page.count("data:video/mp4;base64,") == 80
    for layer in ("fitness of the cell", "return under evaluation", "TG alone", "distance", "fall"):
        assert layer in page, layer
    assert '<table id="evaluation">' in page and '<table id="budget">' in page
    assert len(re.findall(r'<div class="curve" data-phase="(map_elites|ars)"><svg', page)) == 2
    assert '<details id="config">' in page and "&quot;batch_size&quot;: 8" in page
    # self-contained: nothing fetched (the SVG namespace is a name, not a fetch)
    assert not re.search(r'(src|href)\s*=\s*"(https?:)?//', page) and "<link" not in page
    assert tiny["info"]["bytes"] < 5e6
    assert "report: [################] 80/80 drawing clips" in tiny["stderr"]  # progress line


@pytest.mark.slow  # the tiny run and its 80 clips: about a minute
@pytest.mark.gl
def test_a_second_report_reuses_the_clips(tiny):
    first, second = tiny["seconds"]
    assert tiny["info_cached"]["clips"] == 80 and second < max(10.0, first / 3), (first, second)
    index = json.loads((tiny["run"] / "report_media" / "clips.json").read_text())
    assert len(index["files"]) == 80 and index["key"]["policy"] and len(index["tgs"]) == 80


@pytest.mark.slow  # the tiny run and its 80 clips: about a minute
@pytest.mark.gl
@pytest.mark.filterwarnings("ignore:os.fork")  # imageio reads the MP4 through ffmpeg
def test_the_clips_are_320_x_240_and_the_whole_episode(tiny):
    import imageio.v2 as imageio

    index = json.loads((tiny["run"] / "report_media" / "clips.json").read_text())
    assert index["key"]["size"] == [320, 240] and index["key"]["seconds"] == 0.25
    frames = imageio.mimread(tiny["run"] / "report_media" / index["files"][0], memtest=False)
    # 15 control steps, a frame every 4th from the reset state: 0, 4, 8, 12
    assert len(frames) == 4 and frames[0].shape == (240, 320, 3)


def test_the_default_clips_are_8_cells_a_type_with_both_ends():
    from eetg_jax.cli import report

    cells = report.clip_cells(report.CLIPS_PER_TYPE)
    assert report.CLIPS_PER_TYPE == 8 and len(cells) == 32
    assert cells[:8] == [0, 3, 5, 8, 11, 14, 16, 19] and cells[8:16] == [c + 20 for c in cells[:8]]
    assert report.clip_cells(20) == list(range(80)) and report.clip_cells(1) == [0, 20, 40, 60]


@pytest.mark.slow  # needs the tiny run, and rolls out 32 clips
@pytest.mark.gl
def test_a_default_report_has_clips_in_8_cells_a_type(tiny, tmp_path):
    from eetg_jax.cli import report

    run = tmp_path / "eetg-tiny"
    shutil.copytree(tiny["run"], run)
    info = json.loads(_ok(["report", str(run), "--no-progress"])[0])
    page = (run / "report.html").read_text()
    cells = report.clip_cells(report.CLIPS_PER_TYPE)
    assert info["clips"] == len(cells) == page.count("data:video/mp4;base64,")
    clickable = re.findall(r'<td class="cell clip" data-cell="(\d+)"', page)
    assert [int(c) for c in clickable] == cells


@pytest.mark.slow  # the tiny run and its 80 clips: about a minute
def test_a_run_without_evaluation_says_so(tiny):
    page = tiny["before_evaluation"]
    assert 'id="no-evaluation"' in page and "No evaluation yet" in page
    assert "No clips (report --no-video)." in page and "data:video" not in page
    assert "fitness of the cell" in page  # the repertoire is there already


@pytest.mark.slow  # the tiny run
def test_without_a_gl_library_the_page_has_no_clips_and_names_the_package(
    tiny, tmp_path, monkeypatch
):
    """`make eetg` on a machine without libOSMesa / EGL: report.html without clips, one
    line naming the package that adds them, exit status 0."""
    import ctypes.util

    run = tmp_path / "run"
    shutil.copytree(tiny["run"], run, ignore=shutil.ignore_patterns("report_media", "report.html"))
    real = ctypes.util.find_library
    monkeypatch.setattr(
        ctypes.util, "find_library", lambda name: None if name in ("OSMesa", "EGL") else real(name)
    )
    code, out, err = _cli(["report", str(run), "--no-progress"])
    assert code == 0, err
    assert json.loads(out)["clips"] == 0
    page = (run / "report.html").read_text()
    assert "data:video" not in page and "No clips: rendering with MUJOCO_GL=" in page
    assert re.search(r"apt-get install lib(osmesa6|egl1)", page)
    line = "report: written without clips: rendering with MUJOCO_GL="
    assert err.startswith(line) and err.count("\n") == 1 and "apt-get install lib" in err, err
    assert '<table id="evaluation">' in page  # the rest of the page is all there


def _chromium():
    return shutil.which("chromium") or shutil.which("chromium-browser")


def _browser(tmp_path, *args):
    return subprocess.run(
        [
            _chromium(),
            "--headless",
            "--disable-gpu",
            "--no-sandbox",
            f"--user-data-dir={tmp_path / 'profile'}",
            "--virtual-time-budget=3000",
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=180,
    )


@pytest.mark.slow  # the tiny run and its 80 clips: about a minute
@pytest.mark.gl
@pytest.mark.browser
def test_the_page_in_headless_chromium(tiny, tmp_path):
    from PIL import Image

    url = (tiny["run"] / "report.html").as_uri()
    dom = _browser(tmp_path, "--dump-dom", url).stdout
    assert len(re.findall(r'<td class="cell[^"]*" data-cell="\d+"', dom)) == 80
    # the scripts ran: the first layer's titles, and the best cell's clip decoded
    assert len(re.findall(r'title="cell \d+: ', dom)) == 80
    video = re.search(r'<video id="clip"[^>]*src="(data:video/mp4;base64,[^"]*)"', dom)
    assert video and len(video.group(1)) > 2000
    assert re.search(r'<body[^>]*data-clip-loaded="\d+"', dom), "the clip did not load"
    assert "data-clip-error" not in dom
    assert '<table id="evaluation">' in dom and dom.count("<svg") >= 2
    shot = tmp_path / "report.png"
    _browser(tmp_path, f"--screenshot={shot}", "--window-size=1400,1000", url)
    img = np.asarray(Image.open(shot).convert("RGB"), np.float32)
    assert img.shape == (1000, 1400, 3) and img.std() > 20  # not a blank page


def test_a_run_without_repertoire_or_checkpoint_gets_what_it_has(tmp_path):
    """A PMTG (Enc.)-like directory: config, history of its ARS phase and an evaluation,
    no repertoire, no checkpoint."""
    from eetg_jax import driver
    from eetg_jax.config import to_dict

    run = tmp_path / "pmtg_enc-small-s0"
    run.mkdir()
    cfg = {"algorithm": "pmtg_enc", **to_dict(driver.resolve_config("pmtg_enc", "small"))}
    (run / "config.json").write_text(json.dumps(cfg))
    (run / "history.csv").write_text(
        "phase,chunk,evaluations,ars/mean_return,ars/max_return,wall_seconds\n"
        "ars,0,64,-0.5,-0.2,1.0\nars,1,128,0.1,0.4,1.0\n"
    )
    rng = np.random.default_rng(0)
    np.savez(
        run / "evaluation.npz",
        returns=rng.normal(size=(80, 2)),
        distance_x=rng.uniform(size=(80, 2)),
        fell=rng.uniform(size=(80, 2)) < 0.2,
    )
    out, err = _ok(["report", str(run)])
    page = (run / "report.html").read_text()
    assert json.loads(out)["clips"] == 0 and "No clips: the run has no checkpoint yet." in page
    assert "fitness of the cell" not in page and "return under evaluation" in page
    assert '<div class="curve" data-phase="ars"><svg' in page  # ars/ columns read as bare ones
    assert "TG alone" not in page and "report: writing report.html" in err


@pytest.mark.slow  # needs the tiny run
@pytest.mark.parametrize("how", ["torn", "corrupt", "missing"])
def test_a_damaged_history_is_recovered_by_report_table_and_resume(tiny, tmp_path, how):
    root = tmp_path / "runs"
    run = root / "eetg-tiny"
    shutil.copytree(tiny["run"], run)  # the clips come along: report stays cheap
    path = run / "history.csv"
    data = path.read_bytes()
    if how == "torn":
        path.write_bytes(data[:-9])
    elif how == "corrupt":
        head, rest = data.split(b"\n", 1)
        path.write_bytes(head + b"\n\xff\xfe not a row\n" + rest)
    else:
        path.unlink()
    _, err = _ok(["report", str(run), "--no-progress", *CLIP])
    assert f"warning: {path}" in err and "Traceback" not in err
    if how != "torn":  # the rows come from the checkpoint
        assert "using the 4 rows of checkpoint 4" in err
    page = (run / "report.html").read_text()
    assert len(re.findall(r'<div class="curve" data-phase="(map_elites|ars)"><svg', page)) == 2
    _ok(["table", "--runs-root", str(root), "--results", str(tmp_path / "results"), "-q"])
    assert (tmp_path / "results" / "table1.md").exists()
    if how == "torn":  # evaluate reads no history: it works as before
        _ok(["evaluate", str(run), "-q"])
    _, err = _ok(["eetg", "--run-dir", str(run), "--resume", "--no-evaluate", "-q", *SETS])
    assert "rewrote it from the checkpoint (4 rows)" in err
    assert path.read_bytes() == (tiny["run"] / "history.csv").read_bytes()
    assert len(list(run.glob("history.csv.damaged-*"))) == (how != "missing")
