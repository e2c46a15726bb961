"""The run report: one self-contained RUN_DIR/report.html (inline CSS, JS, SVG and
base64 clips: it opens with no network). ``gather`` reads a run directory (no JAX),
``page`` turns what it read into HTML; the clips are rendered by cli/report.py.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from eetg_jax.envs.a1 import terrain
from eetg_jax.run_io import history_value, read_history

# (key, label, colour map, fixed (lo, hi) or None, format)
LAYERS = (
    ("fitness", "fitness of the cell's TG (MAP-Elites)", "viridis", None, ".2f"),
    ("return", "return under evaluation (median; TG + policy)", "viridis", None, ".2f"),
    ("return_tg", "return under evaluation, TG alone (median)", "viridis", None, ".2f"),
    ("distance", "distance walked under evaluation (median, m)", "viridis", None, ".2f"),
    ("fall", "fall rate under evaluation", "Reds", (0.0, 1.0), ".2f"),
)
# history panels: (title, columns); a phase shows those it has values for. The return
# panel's fixed-set columns (the controller on one set of episodes, the same at every
# chunk: algorithms/fixed_eval.py) are its main lines; the chunks' population statistics
# (over whatever cells that chunk drew) are drawn thin beside them.
PANELS = (
    ("QD score", ("qd_score",)),
    ("coverage", ("coverage",)),
    ("max fitness", ("max_fitness",)),
    (
        "return",
        (
            "fixed_eval/mean_return",
            "fixed_eval/tg_mean_return",
            "ars/mean_return",
            "ars/max_return",
            "cma/mean_return",
            "cma/max_return",
        ),
    ),
)
POPULATION_LABELS = {
    "ars/mean_return": "population mean, this chunk's cells",
    "ars/max_return": "population max, this chunk's cells",
    "cma/mean_return": "population mean, this chunk's cells",
    "cma/max_return": "population max, this chunk's cells",
}
EMPTY = "#d9d9d9"


def cell_params() -> np.ndarray:
    """The 80 cells' nominal parameter values (type-major)."""
    v = np.arange(terrain.NUM_VARIANTS)
    return np.concatenate([terrain.PARAM_LOW[t] + terrain.CELL_WIDTH[t] * v for t in range(4)])


def _num(x: float, fmt: str = ".2f") -> str:
    """format(x, fmt) without a negative zero."""
    out = format(x, fmt)
    return out[1:] if out.startswith("-") and float(out) == 0 else out


def _read_json(path: Path, notes: list[str]) -> dict | None:
    if not path.is_file():
        return None
    try:
        out = json.loads(path.read_text())
        return out if isinstance(out, dict) else None
    except (json.JSONDecodeError, UnicodeDecodeError):
        notes.append(f"{path.name} is damaged (not JSON) and was left out")
        return None


def evaluation_arrays(run: Path) -> dict[str, np.ndarray] | None:
    """evaluation.npz as float arrays [80, R] (older files: ``policy`` for returns)."""
    path = run / "evaluation.npz"
    if not path.is_file():
        return None
    with np.load(path) as data:
        out = {k: np.asarray(data[k], np.float64) for k in data.files}
    if "returns" not in out and "policy" in out:
        out["returns"] = out.pop("policy")
    return out if "returns" in out else None


def gather(run_dir, notes: list[str] | None = None) -> dict[str, Any]:
    """What the page shows, read from the run directory: config, summary, history rows,
    evaluation arrays and the heatmap layers. Missing pieces are None (the page says so)."""
    from eetg_jax.driver import read_config_json

    run = Path(run_dir)
    notes = [] if notes is None else notes
    config = read_config_json(run / "config.json")
    summary = _read_json(run / "summary.json", notes)
    ev = evaluation_arrays(run)
    values: dict[str, np.ndarray] = {}
    fitness = (summary or {}).get("elite_fitness")
    if fitness is not None:
        values["fitness"] = np.array([np.nan if f is None else f for f in fitness], np.float64)
    if ev is not None:
        values["return"] = np.median(ev["returns"], axis=1)
        if "tg_only" in ev:
            values["return_tg"] = np.median(ev["tg_only"], axis=1)
        if "distance_x" in ev:
            values["distance"] = np.median(ev["distance_x"], axis=1)
        if "fell" in ev:
            values["fall"] = np.mean(ev["fell"], axis=1)
    return {
        "run": run,
        "config": config,
        "summary": summary,
        "rows": read_history(run),
        "evaluation": ev,
        "values": values,
        "notes": notes,
    }


# ------------------------------------------------------------------ pieces of the page
def _colours(v: np.ndarray, cmap: str, fixed) -> tuple[list[str], float, float]:
    import matplotlib
    from matplotlib.colors import to_hex

    ok = np.isfinite(v)
    lo, hi = fixed or ((float(v[ok].min()), float(v[ok].max())) if ok.any() else (0.0, 1.0))
    hi = hi if hi > lo else lo + 1e-9
    cm = matplotlib.colormaps[cmap]
    rgb = cm(np.clip((np.nan_to_num(v) - lo) / (hi - lo), 0, 1))
    hexes = [to_hex(c) if f else EMPTY for c, f in zip(rgb, ok, strict=True)]
    return hexes, lo, hi


def _ink(hexcol: str) -> str:
    r, g, b = (int(hexcol[i : i + 2], 16) for i in (1, 3, 5))
    return "#111" if 0.299 * r + 0.587 * g + 0.114 * b > 140 else "#fff"


def layers(values: dict[str, np.ndarray]) -> list[dict]:
    """The heatmap layers present: colours, texts and hover titles of the 80 cells."""
    import matplotlib
    from matplotlib.colors import to_hex

    out = []
    for key, label, cmap, fixed, fmt in LAYERS:
        if key not in values:
            continue
        v = values[key]
        colours, lo, hi = _colours(v, cmap, fixed)
        cm = matplotlib.colormaps[cmap]
        stops = ", ".join(to_hex(cm(x)) for x in np.linspace(0, 1, 6))
        out.append(
            {
                "key": key,
                "label": label,
                "colors": colours,
                "ink": [_ink(c) for c in colours],
                "text": [_num(x, fmt) if math.isfinite(x) else "" for x in v],
                "title": [
                    f"{label}: {_num(x, fmt)}" if math.isfinite(x) else f"{label}: empty" for x in v
                ],
                "lo": _num(lo, fmt),
                "hi": _num(hi, fmt),
                "gradient": f"linear-gradient(to right, {stops})",
            }
        )
    return out


def curves_svg(rows: list[dict]) -> list[tuple[str, str]]:
    """(phase, inline SVG) of each phase's training curves against episodes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from eetg_jax import plots
    from eetg_jax.algorithms.fixed_eval import controller_label, fixed_label

    phases = list(dict.fromkeys(str(r["phase"]) for r in rows))
    label = fixed_label(rows)
    out = []
    for phase in phases:
        pr = [r for r in rows if str(r["phase"]) == phase]
        x_all = [float(history_value(r, "evaluations")) for r in pr]

        def col(name, pr=pr):
            vals = [history_value(r, name) for r in pr]
            return [float(v) if v not in ("", None) else np.nan for v in vals]

        panels = [(t, [(c, col(c)) for c in cs if np.isfinite(col(c)).any()]) for t, cs in PANELS]
        policy = bool(np.isfinite(col("fixed_eval/tg_mean_return")).any())
        fixed = {
            "fixed_eval/mean_return": f"{controller_label(phase, policy)}, {label}",
            "fixed_eval/tg_mean_return": f"TGs alone, {label}",
        }
        panels = [(t, series) for t, series in panels if series]
        if not panels:
            continue
        with plt.rc_context({"svg.fonttype": "none", "font.size": 8}):
            fig, axes = plt.subplots(1, len(panels), figsize=(3.0 * len(panels), 2.2))
            for ax, (title, series) in zip(np.atleast_1d(axes), panels, strict=True):
                for name, y_all in series:
                    x, y = plots.finite_points(x_all, y_all)
                    if name in fixed:  # the main lines
                        style = dict(marker="o", ms=2.5, lw=2.0, ls=":" if "tg_" in name else "-")
                        ax.plot(x, y, label=fixed[name], **style)
                    elif name in POPULATION_LABELS:
                        ax.plot(x, y, ls="--", lw=0.9, alpha=0.7, label=POPULATION_LABELS[name])
                    else:
                        ax.plot(x, y, marker="o", ms=2.5, lw=1.2, label=name.replace("_", " "))
                ax.set_title(f"{phase}: {title}")
                ax.set_xlabel("episodes")
                ax.grid(alpha=0.3)
                if len(series) > 1 or any(n in fixed for n, _ in series):
                    ax.legend(fontsize=7)
            fig.tight_layout()
            buf = io.StringIO()
            fig.savefig(buf, format="svg")
            plt.close(fig)
        svg = buf.getvalue()
        out.append((phase, svg[svg.index("<svg") :]))
    return out


def _curves_note(rows: list[dict]) -> str:
    """What the curves measure, and the fixed set's cost."""
    from eetg_jax.algorithms.fixed_eval import cost, cost_note

    note = cost_note(cost(rows))
    if not note:
        return (
            "Population statistics only (this run was written before the fixed evaluation "
            "set): each chunk's mean is over the cells that chunk drew."
        )
    return (
        "Main lines: the current controller (ARS: the mean policy, no perturbation, with "
        "its TGs) on one fixed set of episodes, the same cells, noise and keys at every "
        "chunk; dashed: the chunk's own population over the cells it drew. " + note
    )


def _median_per_type(a: np.ndarray) -> list[float]:
    r = a.reshape(terrain.NUM_TYPES, terrain.NUM_VARIANTS, -1)
    return [float(np.median(r[i])) for i in range(terrain.NUM_TYPES)]


def _mean_per_type(a: np.ndarray) -> list[float]:
    r = a.reshape(terrain.NUM_TYPES, terrain.NUM_VARIANTS, -1)
    return [float(np.mean(r[i])) for i in range(terrain.NUM_TYPES)]


def evaluation_table(ev: dict[str, np.ndarray] | None) -> str:
    """The evaluation per type: median return with the policy and TG alone, distance,
    fall rate."""
    if ev is None:
        return (
            '<p class="none" id="no-evaluation">No evaluation yet: run <code>python -m eetg_jax '
            "evaluate RUN_DIR</code>, then <code>report</code> again.</p>"
        )
    cols = [("median return", _median_per_type(ev["returns"]))]
    if "tg_only" in ev:
        cols.append(("median return, TG alone", _median_per_type(ev["tg_only"])))
    if "distance_x" in ev:
        cols.append(("median distance (m)", _median_per_type(ev["distance_x"])))
    if "fell" in ev:
        cols.append(("fall rate", _mean_per_type(ev["fell"])))
    if "tg_only_fell" in ev:
        cols.append(("fall rate, TG alone", _mean_per_type(ev["tg_only_fell"])))
    head = "".join(f"<th>{html.escape(c)}</th>" for c, _ in cols)
    body = "".join(
        f"<tr><th>{t}</th>" + "".join(f"<td>{_num(v[i])}</td>" for _, v in cols) + "</tr>"
        for i, t in enumerate(terrain.ENV_TYPES)
    )
    reps = ev["returns"].shape[1]
    return (
        f'<table id="evaluation"><tr><th>type</th>{head}</tr>{body}</table>'
        f'<p class="small">80 cells x {reps} replication(s), noise on the environment '
        "parameter (the paper's protocol).</p>"
    )


def _budget(data: dict) -> tuple[str, str]:
    """(the run's facts as chips, the budget table: planned / done per kind and phase)."""
    s, cfg, rows = data["summary"] or {}, data["config"], data["rows"]
    ep = s.get("episodes", {})
    planned = ep.get("planned", {})
    kinds = (
        ("TG optimisation", "tg_optimisation", cfg.get("tg_episodes")),
        ("policy optimisation", "policy_optimisation", cfg.get("policy_episodes")),
    )
    trs = "".join(
        f"<tr><th>{label}</th><td>{planned.get(k, budget if budget is not None else '')}</td>"
        f"<td>{ep.get(k, '')}</td></tr>"
        for label, k, budget in kinds
    )
    per_phase, prev = {}, 0.0
    for r in rows:
        e = float(history_value(r, "evaluations") or 0)
        p = per_phase.setdefault(str(r["phase"]), [0, 0.0, 0.0])
        p[0], p[1] = p[0] + 1, p[1] + e - prev
        p[2] += float(history_value(r, "wall_seconds") or 0)
        prev = e
    trs += "".join(
        f'<tr class="phase"><th>phase {html.escape(n)}</th><td>{c} chunks</td>'
        f"<td>{e:.0f}</td><td>{w:.1f} s</td></tr>"
        for n, (c, e, w) in per_phase.items()
    )
    state = "finished" if s else "not finished (no summary.json): the numbers are so far"
    facts = [
        ("algorithm", str(cfg.get("algorithm", "?"))),
        ("device", str(s.get("device", "?"))),
        ("wall time", f"{s['wall_seconds']} s" if "wall_seconds" in s else "?"),
        ("episodes/s", str(s.get("episodes_per_second", "?"))),
        ("seed", str(cfg.get("seed", "?"))),
        ("run", state),
    ]
    chips = "".join(f'<span class="chip"><b>{k}</b> {html.escape(v)}</span>' for k, v in facts)
    return (
        f'<div class="chips">{chips}</div>',
        '<table id="budget"><tr><th>episodes</th><th>planned</th><th>done</th><th>wall</th></tr>'
        f"{trs}</table>",
    )


def _grid(lays: list[dict], clips: dict) -> str:
    params = cell_params()
    head = "".join(f"<th>{v}</th>" for v in range(terrain.NUM_VARIANTS))
    rows = []
    first = lays[0] if lays else None
    for t, name in enumerate(terrain.ENV_TYPES):
        unit = terrain.PARAM_UNITS[t]
        tds = []
        for v in range(terrain.NUM_VARIANTS):
            c = t * terrain.NUM_VARIANTS + v
            p = f"{params[c]:.3g}"
            colour = first["colors"][c] if first else EMPTY
            ink = first["ink"][c] if first else "#111"
            text = first["text"][c] if first else ""
            cls = "cell clip" if str(c) in clips else "cell"
            tds.append(
                f'<td class="{cls}" data-cell="{c}" style="background:{colour};color:{ink}">'
                f'<span class="v">{text}</span><span class="p">{p}</span></td>'
            )
        lo, hi = terrain.PARAM_LOW[t], terrain.PARAM_HIGH[t]
        rows.append(
            f'<tr><th class="rowlabel">{name}<br><span class="small">{lo:g}..{hi:g} {unit}'
            f"</span></th>{''.join(tds)}</tr>"
        )
    return f'<table id="grid"><tr><th></th>{head}</tr>{"".join(rows)}</table>'


def _script_json(obj) -> str:
    return json.dumps(obj).replace("</", "<\\/")


def page(data: dict, clips: dict[str, str], tgs: list[str] | None, clip_note: str) -> str:
    """The whole HTML page. ``clips``: cell (str) -> data URI; ``tgs``: the 80 cells'
    TG specs (hover titles) or None."""
    lays = layers(data["values"])
    cfg = data["config"]
    name = html.escape(data["run"].name)
    options = "".join(
        f'<option value="{i}">{html.escape(x["label"])}</option>' for i, x in enumerate(lays)
    )
    selector = (
        f'<label>show <select id="layer">{options}</select></label>'
        if lays
        else '<p class="none">No per-cell numbers: no repertoire and no evaluation yet.</p>'
    )
    curves = curves_svg(data["rows"]) if data["rows"] else []
    curves_html = (
        "".join(
            f'<div class="curve" data-phase="{html.escape(p)}">{svg}</div>' for p, svg in curves
        )
        if curves
        else '<p class="none">No training history yet (history.csv).</p>'
    )
    if curves:
        note = html.escape(_curves_note(data["rows"]))
        curves_html += f'<p class="small" id="fixed-eval-cost">{note}</p>'
    notes = "".join(f'<p class="note">{html.escape(n)}</p>' for n in data["notes"])
    meta = {
        "params": [f"{p:.3g}" for p in cell_params()],
        "units": list(terrain.PARAM_UNITS),
        "types": list(terrain.ENV_TYPES),
        "tgs": tgs,
        "layers": [
            {k: x[k] for k in ("colors", "ink", "text", "title", "lo", "hi", "gradient", "label")}
            for x in lays
        ],
    }
    chips, budget = _budget(data)
    return TEMPLATE.format(
        title=f"{html.escape(str(cfg.get('algorithm', 'run')))} run report: {name}",
        css=CSS,
        js=JS,
        notes=notes,
        chips=chips,
        budget=budget,
        selector=selector,
        grid=_grid(lays, clips),
        clip_note=html.escape(clip_note),
        evaluation=evaluation_table(data["evaluation"]),
        curves=curves_html,
        config=html.escape(json.dumps(cfg, indent=2)),
        data=_script_json(meta),
        clips=_script_json(clips),
    )


def data_uri(path: Path) -> str:
    mime = {".mp4": "video/mp4", ".webp": "image/webp", ".gif": "image/gif"}[path.suffix]
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:18px 24px;color:#222;background:#fafafa}
h1{font-size:20px;margin:0 0 8px}h2{font-size:16px;margin:18px 0 6px}
.chips{margin:4px 0 8px}.chip{display:inline-block;background:#e8eef6;border-radius:10px;
padding:2px 9px;margin:0 6px 4px 0;font-size:12px}
table{border-collapse:collapse}#budget td,#budget th,#evaluation td,#evaluation th{
border:1px solid #ccc;padding:2px 8px;text-align:right;font-size:12px}
#budget th:first-child,#evaluation th:first-child{text-align:left}.phase{color:#555}
#grid{table-layout:fixed}#grid th{font-size:10px;color:#666;font-weight:normal}
#grid .rowlabel{text-align:right;padding-right:6px;font-size:12px;color:#222;width:88px}
.cell{width:40px;height:38px;text-align:center;border:1px solid #fff;cursor:default;
padding:0;font-size:10px;line-height:1.15}.cell.clip{cursor:pointer}
.cell.clip .v{text-decoration:underline}
.cell:hover{outline:2px solid #000}.cell.sel{outline:3px solid #e6007e}
.cell .v{display:block;font-weight:600}.cell .p{display:block;font-size:8px;opacity:.75}
.legend{display:inline-block;width:220px;height:12px;vertical-align:middle;margin:0 6px;
border:1px solid #aaa}.row{display:flex;gap:28px;flex-wrap:wrap;align-items:flex-start}
#clip{width:320px;height:240px;background:#222;display:block}.clipbox{width:330px}
.small{font-size:11px;color:#666}.none,.note{color:#a33}
.curves{display:flex;flex-wrap:wrap;gap:12px}.curve svg{height:auto;max-width:100%}
pre{background:#f0f0f0;padding:8px;font-size:11px;max-height:400px;overflow:auto}
"""

JS = """
const D = JSON.parse(document.getElementById('report-data').textContent);
const CLIPS = JSON.parse(document.getElementById('report-clips').textContent);
const cells = Array.from(document.querySelectorAll('#grid .cell'));
const video = document.getElementById('clip');
let layer = 0;
function caption(c) {
  const t = Math.floor(c / 20), v = c % 20;
  let s = `cell ${c}: ${D.types[t]} #${v} (${D.params[c]} ${D.units[t]})`;
  if (D.layers.length) s += ' - ' + D.layers[layer].title[c];
  if (D.tgs) s += ' - TG ' + D.tgs[c];
  return s;
}
function show(i) {
  layer = i;
  const L = D.layers[i];
  if (!L) return;
  cells.forEach((el, c) => {
    el.style.background = L.colors[c]; el.style.color = L.ink[c];
    el.querySelector('.v').textContent = L.text[c];
    el.title = caption(c) + (CLIPS[c] ? '\\n(click: play its clip)' : '');
  });
  document.getElementById('legend').style.background = L.gradient;
  document.getElementById('lo').textContent = L.lo;
  document.getElementById('hi').textContent = L.hi;
}
function play(c) {
  if (!CLIPS[c]) return;
  cells.forEach(el => el.classList.remove('sel'));
  cells[c].classList.add('sel');
  video.src = CLIPS[c];
  video.dataset.cell = c;
  document.getElementById('clip-caption').textContent = caption(c);
  video.play().catch(() => {});
}
video.addEventListener('loadeddata', () => {
  document.body.dataset.clipLoaded = video.dataset.cell;
});
video.addEventListener('error', () => { document.body.dataset.clipError = '1'; });
cells.forEach((el, c) => el.addEventListener('click', () => play(c)));
const sel = document.getElementById('layer');
if (sel) sel.addEventListener('change', () => show(+sel.value));
show(0);
const keys = Object.keys(CLIPS).map(Number);
if (keys.length) {
  const L = D.layers[0];
  const score = c => (L && L.text[c] !== '') ? parseFloat(L.text[c]) : -Infinity;
  play(keys.reduce((a, b) => score(b) > score(a) ? b : a, keys[0]));
}
"""

TEMPLATE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>{css}</style></head>
<body>
<h1>{title}</h1>
{notes}
{chips}
<div class="row">
<div><h2>The 4 x 20 grid</h2>
<div>{selector} <span id="lo"></span><span id="legend" class="legend"></span>
<span id="hi"></span></div>
<p class="small">hover: value, parameter and TG; click: play the cell's clip; grey: empty cell;
small number: the cell's parameter</p>
{grid}</div>
<div class="clipbox"><h2>Clip</h2><video id="clip" muted loop autoplay playsinline controls></video>
<p id="clip-caption" class="small">{clip_note}</p></div>
</div>
<div class="row">
<div><h2>Evaluation per type</h2>{evaluation}</div>
<div><h2>Budget</h2>{budget}</div>
</div>
<h2>Training curves</h2>
<div class="curves" id="curves">{curves}</div>
<h2>Configuration</h2>
<details id="config"><summary>config.json</summary><pre>{config}</pre></details>
<script type="application/json" id="report-data">{data}</script>
<script type="application/json" id="report-clips">{clips}</script>
<script>{js}</script>
</body></html>
"""
