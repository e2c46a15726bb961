"""Foot-terrain contact you can trust (docs/choices.md, "Contact"): MJX's column collider
against MuJoCo C's sphere-box contacts on the same boxes, contact by contact, over the
project's terrains; closed-form contacts; robots on the project's terrain against the same
surface as exact geometry (src/eetg_jax/fidelity.py)."""

import importlib.metadata
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from eetg_jax.envs.a1 import contact, terrain
from eetg_jax.envs.a1.env import A1Env  # installs the column collider

R = 0.02  # the foot's radius
_HALF = f"{(terrain.X_MAX - terrain.X_MIN) / 2} {(terrain.Y_MAX - terrain.Y_MIN) / 2}"
_RAMP = " ".join(map(str, terrain.RAMP_HALF))
BALL = f"""<body><freejoint/>
  <geom name="ball" type="sphere" size="{R}" contype="1" conaffinity="0"/></body>"""
# One free sphere of the foot's radius on the project's heightfield and ramp (MJX) ...
MJX_XML = f"""
<mujoco>
  <asset><hfield name="t" nrow="{terrain.NY}" ncol="{terrain.NX}"
    size="{_HALF} {terrain.Z_RANGE} 0.1"/></asset>
  <worldbody>
    <geom name="floor" type="hfield" hfield="t" pos="{(terrain.X_MIN + terrain.X_MAX) / 2}
      {(terrain.Y_MIN + terrain.Y_MAX) / 2} {terrain.Z_BASE}" contype="0" conaffinity="1"/>
    <geom name="ramp" type="box" size="{_RAMP}" pos="{terrain.RAMP_X0} 0 {terrain.RAMP_PARK_Z}"
      contype="0" conaffinity="1"/>
    {BALL}
  </worldbody>
</mujoco>"""


def c_xml(task, h) -> str:
    """... and on the C backend's geometry: the column boxes and the posed ramp."""
    boxes = terrain.column_boxes(np.asarray(h), 256)
    pos, quat = (" ".join(map(str, np.asarray(a, np.float64))) for a in terrain.ramp_pose(task))
    geoms = "".join(
        f'<geom type="box" pos="{b[0]} {b[1]} {b[2]}" size="{b[3]} {b[4]} {b[5]}" '
        'contype="0" conaffinity="1"/>'
        for b in boxes
    )
    return f"""<mujoco><worldbody>{geoms}
      <geom type="box" size="{_RAMP}" pos="{pos}" quat="{quat}" contype="0" conaffinity="1"/>
      {BALL}</worldbody></mujoco>"""


@pytest.fixture(scope="module")
def mjx_collide():
    """(task, heights, centres [N, 3]) -> MJX's contacts (dist, normal from the terrain to
    the sphere, pos), [N, slots] each: one compiled function for every terrain."""
    from mujoco import mjx

    m = mujoco.MjModel.from_xml_string(MJX_XML)
    mx = mjx.put_model(m, impl="jax")
    assert A1Env  # the import installed the collider
    fn = mjx._src.collision_driver._COLLISION_FUNC  # noqa: SLF001 (what install() sets)
    assert fn[(mjx._src.types.GeomType.HFIELD, mjx._src.types.GeomType.SPHERE)] is (
        contact._hfield_sphere  # noqa: SLF001
    )
    ramp, ball = m.geom("ramp").id, m.geom("ball").id

    @jax.jit
    def run(hfield, ramp_pos, ramp_quat, p):
        mw = mx.replace(
            hfield_data=hfield,
            geom_pos=mx.geom_pos.at[ramp].set(ramp_pos),
            geom_quat=mx.geom_quat.at[ramp].set(ramp_quat),
        )

        def one(p):
            d = mjx.make_data(mw).replace(qpos=jnp.concatenate([p, jnp.array([1.0, 0, 0, 0])]))
            c = mjx.collision(mw, mjx.kinematics(mw, d))._impl.contact
            # MuJoCo's normal points from geom1 to geom2: the ramp's pair has the ball first
            n = jnp.where((c.geom1 == ball)[:, None], -c.frame[:, 0], c.frame[:, 0])
            return c.dist, n, c.pos

        return jax.vmap(one)(p)

    def collide(task, h, p):
        rpos, rquat = terrain.ramp_pose(task)
        n = len(p)
        p = np.concatenate([p, np.full((-n % 256, 3), 10.0)])  # one shape: one compile
        out = run(terrain.to_hfield_data(jnp.asarray(h)), rpos, rquat, jnp.asarray(p, jnp.float32))
        return tuple(np.asarray(a, np.float64)[:n] for a in out)

    return collide


def c_collide(task, h, p) -> list[list[tuple[float, np.ndarray, np.ndarray]]]:
    """MuJoCo C's contacts (dist, normal from the terrain to the sphere, pos) per centre."""
    m = mujoco.MjModel.from_xml_string(c_xml(task, h))
    d = mujoco.MjData(m)
    out = []
    for c in p:
        d.qpos[:] = [*c, 1.0, 0.0, 0.0, 0.0]
        mujoco.mj_forward(m, d)
        sphere = int(mujoco.mjtGeom.mjGEOM_SPHERE)
        cs = []
        for i in range(d.ncon):  # copies: the contact buffer is reused by the next call
            k = d.contact[i]
            n = np.array(k.frame[:3]) * (-1.0 if m.geom_type[k.geom1] == sphere else 1.0)
            cs.append((float(k.dist), n, np.array(k.pos)))
        out.append(cs)
    return out


@pytest.fixture(scope="module")
def sphere_contacts(mjx_collide):
    """(heights, centre) -> MJX's live contacts (dist, normal, pos) on the columns."""
    flat = terrain.EnvTask(jnp.int32(1), jnp.float32(0.0))  # no ramp

    def contacts(h, p):
        dist, n, pos = (a[0] for a in mjx_collide(flat, h, [p]))
        live = dist < 0
        return dist[live], n[live], pos[live]

    return contacts


def _flat(z=0.0):
    return np.full((terrain.NX, terrain.NY), z, np.float32)


def test_flat_columns_give_one_upright_contact_anywhere(sphere_contacts):
    rng = np.random.default_rng(0)
    for _ in range(20):  # any position within a cell: edges of neighbours never count
        x, y = rng.uniform(0.0, 1.0), rng.uniform(-0.3, 0.3)
        dist, n, pos = sphere_contacts(_flat(), [x, y, 0.02 - 0.003])
        assert dist.shape == (1,)
        np.testing.assert_allclose(dist, -0.003, atol=1e-5)
        np.testing.assert_allclose(n[0], [0.0, 0.0, 1.0], atol=1e-6)
        np.testing.assert_allclose(pos[0], [x, y, -0.0015], atol=1e-5)


def test_a_higher_column_beside_the_sphere_gives_its_wall_contact(sphere_contacts):
    i = 50
    h = _flat()
    h[i + 1 :, :] = 0.1  # a 10 cm step up beyond column i
    wall = terrain.XS[i] + terrain.DX / 2
    x = wall - 0.015  # 5 mm into the wall, the sphere's bottom 2 mm into the tread
    dist, n, _ = sphere_contacts(h, [x, 0.0, 0.018])
    order = np.argsort(n[:, 2])
    np.testing.assert_allclose(dist[order], [-0.005, -0.002], atol=1e-5)
    np.testing.assert_allclose(n[order[0]], [-1.0, 0.0, 0.0], atol=1e-6)  # the riser
    np.testing.assert_allclose(n[order[1]], [0.0, 0.0, 1.0], atol=1e-6)  # the tread


def test_a_column_edge_gives_the_exact_sphere_box_normal(sphere_contacts):
    i = 50
    h = _flat(-1.0)
    h[: i + 1, :] = 0.0  # a cliff beyond column i (a beam's edge, a stair's nosing)
    edge = terrain.XS[i] + terrain.DX / 2
    c = np.array([edge + 0.01, 0.0, 0.01])  # the centre beyond the edge, below its top
    dist, n, _ = sphere_contacts(h, c)
    q = np.array([edge, 0.0, 0.0])  # the nearest point of the higher column's box
    np.testing.assert_allclose(dist, [np.linalg.norm(c - q) - 0.02], atol=1e-5)
    np.testing.assert_allclose(n[0], (c - q) / np.linalg.norm(c - q), atol=1e-5)


# ------------------------------------------- MJX against MuJoCo C, contact by contact
DEPTH_TOL = 1e-3  # m
ANGLE_TOL = 2.0  # degrees
LIVE_TOL = 1e-4  # m: a contact this shallow may be live in one engine only (float32 vs 64)
# The project's terrains: each type's extremes and a value between (noise keeps a beam
# >= 0.1 m); uneven squares from a fixed key.
PARITY_WORLDS = [
    (0, -11.5), (0, 5.0),
    (1, 0.1), (1, -0.1), (1, 0.037),
    (2, 0.1), (2, -0.1),
    (3, 0.25), (3, 0.1), (3, 0.75), (3, 0.333),
]  # fmt: skip
_XE = np.concatenate([[terrain.X_MIN], (terrain.XS[1:] + terrain.XS[:-1]) / 2, [terrain.X_MAX]])
_YE = np.concatenate([[terrain.Y_MIN], (terrain.YS[1:] + terrain.YS[:-1]) / 2, [terrain.Y_MAX]])


def parity_centres(task, h, rng, n_random=60, n_edge=120, n_border=30) -> np.ndarray:
    """Sphere centres [N, 3] over a world: anywhere on (and just past) the field, around
    column edges where the height changes (risers, nosings, beam edges along y, square
    sides) and their corners, and across the field's border. Heights run from 3 cm into
    the lowest surface the sphere reaches up to just above the highest, so centres inside
    a higher column (a foot driven into a riser or down a beam's side) are among them."""
    solid = np.where(h > terrain.Z_BASE + 1e-6, h, -np.inf)
    slope = int(task.env_type) == 0
    tan = np.tan(float(terrain.ramp_angle(task)))
    out = []

    def add(x, y):
        i = (_XE[1:] > x - R) & (_XE[:-1] < x + R)
        j = (_YE[1:] > y - R) & (_YE[:-1] < y + R)
        tops = solid[np.ix_(i, j)].ravel()
        if slope and x > terrain.RAMP_X0:
            tops = np.append(tops, (x - terrain.RAMP_X0) * tan)
        tops = tops[np.isfinite(tops)]
        if tops.size:
            out.append([x, y, rng.uniform(tops.min() + R - 0.03, tops.max() + R + 0.003)])

    for _ in range(n_random):
        add(rng.uniform(_XE[0] - 0.03, _XE[-1] + 0.03), rng.uniform(_YE[0] - 0.03, _YE[-1] + 0.03))
    ix, iy = np.nonzero(h[1:] != h[:-1])  # x-facing edges (risers, square sides)
    jx, jy = np.nonzero(h[:, 1:] != h[:, :-1])  # y-facing edges (the beam, square sides)
    edges = [(_XE[a + 1], terrain.YS[b]) for a, b in zip(ix, iy, strict=True)]
    edges += [(terrain.XS[a], _YE[b + 1]) for a, b in zip(jx, jy, strict=True)]
    quad = np.stack([h[:-1, :-1], h[1:, :-1], h[:-1, 1:], h[1:, 1:]], -1)
    cx, cy = np.nonzero((quad != quad[..., :1]).sum(-1) >= 2)  # 3 or 4 heights meet
    corners = [(_XE[a + 1], _YE[b + 1]) for a, b in zip(cx, cy, strict=True)]
    for k in range(n_edge if edges else 0):
        pts = corners if corners and k % 3 == 0 else edges
        x, y = pts[rng.integers(len(pts))]
        add(x + rng.uniform(-0.025, 0.025), y + rng.uniform(-0.025, 0.025))
    for k in range(n_border):
        a, b = rng.uniform(-0.03, 0.03), rng.uniform(0, 1)
        x = [_XE[0] + a, _XE[-1] + a, _XE[0] + b * 4, _XE[0] + b * 4][k % 4]
        y = [_YE[0] + b * 1.6, _YE[0] + b * 1.6, _YE[0] + a, _YE[-1] + a][k % 4]
        add(x, y)
    return np.array(out)


def match_contacts(mjx_c, c_c):
    """Pairs MJX's live contacts of one centre with C's by normal and depth: (worst depth
    error, worst normal angle (deg), worst position error, unmatched contacts deeper than
    LIVE_TOL)."""
    dist, n, pos = mjx_c
    mine = [(d, v, q) for d, v, q in zip(dist, n, pos, strict=True) if d < 0]
    theirs = [c for c in c_c if c[0] < 0]
    depth = angle = where = 0.0
    unmatched = 0
    for cd, cn, cp in theirs:
        best = None
        for k, (md, mn, mp) in enumerate(mine):
            cos = np.dot(cn, mn) / np.linalg.norm(cn) / np.linalg.norm(mn)
            a = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
            score = a + 1e3 * abs(md - cd)
            if best is None or score < best[0]:
                best = (score, k, a, abs(md - cd), float(np.linalg.norm(mp - cp)))
        if best is None:
            unmatched += cd < -LIVE_TOL
            continue
        mine.pop(best[1])
        angle, depth, where = max(angle, best[2]), max(depth, best[3]), max(where, best[4])
    unmatched += sum(md < -LIVE_TOL for md, _, _ in mine)
    return depth, angle, where, unmatched


def test_mjx_contacts_match_mujoco_c_contact_by_contact(mjx_collide):
    """MJX gives C's contacts box by box (docs/choices.md, "Contact"): a sphere foot at ~2,300
    places over the project's terrains has the same live contacts in MJX (the column
    collider) as in MuJoCo C (sphere-box on the column boxes, and the ramp in both): depths
    and positions within 1 mm, normals within 2 degrees. Measured 2026-12-17: 0 of 2,252
    centres mismatched, worst depth 3e-7 m, normal 0.007 deg, position 2e-6 m; the collider
    before (own column's top, higher neighbours only, a plateau past the border): 508
    mismatched, worst depth 1.02 m, normal 90 deg, position 0.5 m."""
    rng = np.random.default_rng(29)
    worst = np.zeros(3)
    bad, seen = [], dict(inside=0, three=0, y_facing=0, off_field=0, ramp=0)
    for t, param in PARITY_WORLDS:
        task = terrain.EnvTask(jnp.int32(t), jnp.float32(param))
        h = np.asarray(terrain.contact_heights(task, jax.random.key(7)))
        p = parity_centres(task, h, rng)
        mjx_c, c_c = mjx_collide(task, h, p), c_collide(task, h, p)
        for k in range(len(p)):
            *err, unmatched = match_contacts([a[k] for a in mjx_c], c_c[k])
            worst = np.maximum(worst, err)
            if unmatched or err[0] > DEPTH_TOL or err[1] > ANGLE_TOL or err[2] > DEPTH_TOL:
                bad.append((f"{terrain.ENV_TYPES[t]}={param}", p[k].round(4).tolist(), err))
            live = [c for c in c_c[k] if c[0] < 0]
            # C never touches more boxes than MJX has slots
            assert len(live) <= contact.NCON, (p[k], live)
            seen["inside"] += any(c[0] < -R for c in live)  # the centre inside a box
            seen["three"] += len(live) >= 3
            seen["y_facing"] += any(abs(c[1][1]) > 0.5 for c in live)
            off = not (_XE[0] <= p[k, 0] <= _XE[-1] and _YE[0] <= p[k, 1] <= _YE[-1])
            seen["off_field"] += off and bool(live)
            seen["ramp"] += t == 0 and any(abs(c[1][0]) > 0.01 and c[1][2] > 0.9 for c in live)
    assert not bad, f"{len(bad)} centres differ, e.g. {bad[:5]}"
    assert worst[0] < DEPTH_TOL and worst[1] < ANGLE_TOL and worst[2] < DEPTH_TOL, worst
    assert min(seen.values()) >= 10, seen  # the cases the test claims to cover occur


# Where the beam episodes part (experiments/engine_divergence.py, results/engine_divergence/
# NOTE.md; docs/choices.md, "Contact"): MJX (float32) and MuJoCo C at 30 / 30, TG 41 (a
# pronk) on parity world 72 (beam:12) and TG 29 (a bound) on world 78 (beam:18), part where a
# foot leaves or meets the beam's top: at the physics step where their states' gap jumps past
# 1e-4 the front right foot is 6 / 3 um into the top in C's state and 6 / 10 um above it in
# MJX's own (float32 rounding grown over 90-116 control steps), the last step of its stance
# in TG 41 (it was 0.7 mm deep a step before) and the first in TG 29. No foot is near an edge
# (0.13-0.17 m and 0.02-0.21 m from the centre line; the edges at 0.31 and 0.39 m). The four
# foot centres (m; FR, FL, RR, RL) at that step and the one before, in C's state and in
# MJX's: (TG, beam width, physics step, whose state).
PARTING_FEET = {
    (41, 0.6145037, 363, "c"): [
        (0.209931715, -0.142023592, 0.019267527),
        (0.211009679, 0.143862729, 0.018957295),
        (-0.150348217, -0.169367933, 0.017707927),
        (-0.148406034, 0.174858684, 0.019424862),
    ],
    (41, 0.6145037, 363, "mjx"): [
        (0.209929734, -0.142022744, 0.019280873),
        (0.211008579, 0.143861055, 0.018971000),
        (-0.150347546, -0.169366717, 0.017707638),
        (-0.148405656, 0.174859807, 0.019424420),
    ],
    (41, 0.6145037, 364, "c"): [
        (0.209167139, -0.141381550, 0.019994365),
        (0.210313712, 0.143323883, 0.019676364),
        (-0.150786987, -0.168972317, 0.018425440),
        (-0.148861793, 0.174472953, 0.019865512),
    ],
    (41, 0.6145037, 364, "mjx"): [
        (0.209163979, -0.141379386, 0.020005994),
        (0.210311472, 0.143321127, 0.019688465),
        (-0.150786281, -0.168971121, 0.018425185),
        (-0.148861378, 0.174474165, 0.019865103),
    ],
    (29, 0.7963855, 466, "c"): [
        (0.360528825, 0.019106182, 0.020344417),
        (0.377563564, 0.213476612, 0.019173288),
        (0.004337101, -0.085442061, 0.027957271),
        (0.020060841, 0.115038019, 0.019587300),
    ],
    (29, 0.7963855, 466, "mjx"): [
        (0.360495627, 0.019114975, 0.020357445),
        (0.377544731, 0.213479400, 0.019172132),
        (0.004303262, -0.085444406, 0.027972475),
        (0.020042732, 0.115039028, 0.019586876),
    ],
    (29, 0.7963855, 467, "c"): [
        (0.358617106, 0.020291973, 0.019996774),
        (0.377525677, 0.213697365, 0.019272294),
        (0.001382474, -0.085206209, 0.029951356),
        (0.020251707, 0.115159872, 0.019615921),
    ],
    (29, 0.7963855, 467, "mjx"): [
        (0.358582765, 0.020301908, 0.020009905),
        (0.377506793, 0.213700205, 0.019271366),
        (0.001347736, -0.085208036, 0.029967830),
        (0.020233572, 0.115160875, 0.019615568),
    ],
}
TOUCH_TOL = 1e-6  # m: depths agree within this, and a contact this deep is live in both
# (measured with the engines from one state over both episodes: depth within 1.6e-7 m)


def touch_mismatch(mjx_c, c_c, tol=TOUCH_TOL) -> list[tuple[str, float]]:
    """Live contacts deeper than ``tol`` in one engine with none in the other within ``tol``
    in depth and ANGLE_TOL in normal: what a foot at the top's level needs both engines to
    agree on (the contact-by-contact test lets a contact shallower than LIVE_TOL, 100 um,
    be one engine's only)."""
    dist, n, _ = mjx_c
    mine = [(d, v) for d, v in zip(dist, n, strict=True) if d < 0]
    theirs = [(d, v) for d, v, _ in c_c if d < 0]

    def alone(a, b, who):
        out = []
        for d, v in a:
            if d < -tol and not any(
                abs(d - d2) < tol
                and np.degrees(np.arccos(np.clip(np.dot(v, v2), -1.0, 1.0))) < ANGLE_TOL
                for d2, v2 in b
            ):
                out.append((who, float(d)))
        return out

    return alone(mine, theirs, "MJX only") + alone(theirs, mine, "C only")


def test_the_engines_touch_the_beam_alike_where_its_episodes_part(mjx_collide):
    """The contact-by-contact test at the poses where the beam episodes part (PARTING_FEET),
    and with the parting foot of C's pose lowered through the top from 20 um above to 20 um
    into it: both engines have the same live contacts down to 1 um deep and their depths within
    1 um (normals within 2 degrees). So where MJX and C part there, the contact set is one
    function of the pose in both: they part because their poses differ by a few um
    (float32 rounding), not because one engine has a contact the other lacks."""
    worlds: dict[float, list] = {}
    touching, lowered = {}, []
    for (tg, width, step, state), feet in PARTING_FEET.items():
        worlds.setdefault(width, []).extend(feet)
        if step in (364, 467):  # the parting step: the front right foot (FR) at the top
            touching[(tg, state)] = feet[0][2] - R  # the top is at 0 m: its depth
            if state == "c":  # FR of C's parting pose, lowered in 1 um steps
                lowered.append(
                    (width, [(*feet[0][:2], R + dz) for dz in np.linspace(2e-5, -2e-5, 41)])
                )
    # the claim of the comment: in C's state FR is a few um into the top, in MJX's above it
    assert all(-1e-5 < touching[(tg, "c")] < 0 < touching[(tg, "mjx")] < 1.5e-5 for tg in (41, 29))
    for width, centres in lowered:
        worlds[width] += centres
    checked = live = 0
    for width, centres in worlds.items():
        task = terrain.EnvTask(jnp.int32(3), jnp.float32(width))
        h = np.asarray(terrain.contact_heights(task, jax.random.key(0)))
        p = np.asarray(centres)
        mjx_c, c_c = mjx_collide(task, h, p), c_collide(task, h, p)
        for k in range(len(p)):
            mine = [a[k] for a in mjx_c]
            depth, angle, where, unmatched = match_contacts(mine, c_c[k])
            assert unmatched == 0 and depth < TOUCH_TOL and angle < ANGLE_TOL, (
                width,
                p[k],
                depth,
                angle,
            )
            assert where < DEPTH_TOL, (width, p[k], where)
            assert not touch_mismatch(mine, c_c[k]), (width, p[k], touch_mismatch(mine, c_c[k]))
            checked += 1
            live += sum(c[0] < 0 for c in c_c[k])
    assert checked == len(PARTING_FEET) * 4 + 2 * 41 and live >= 60, (checked, live)


def test_install_refuses_another_mujoco_mjx(monkeypatch):
    pyproject = (Path(__file__).parents[1] / "pyproject.toml").read_text()
    pin = re.search(r'"mujoco-mjx==([^"]+)"', pyproject)
    assert pin and pin.group(1) == contact.MJX_VERSION
    assert importlib.metadata.version("mujoco-mjx") == contact.MJX_VERSION
    monkeypatch.setattr(contact.importlib.metadata, "version", lambda name: "3.99.0")
    with pytest.raises(RuntimeError, match=r"mujoco-mjx 3\.99\.0 is installed.*3\.17\.0"):
        contact.install()


def test_only_the_project_heightfield_gets_the_columns(monkeypatch):
    """Any other heightfield keeps MJX's own collision (the table entry is process-wide)."""
    from mujoco import mjx

    project = mujoco.MjModel.from_xml_string(MJX_XML)
    other = mujoco.MjModel.from_xml_string(
        MJX_XML.replace(f'nrow="{terrain.NY}" ncol="{terrain.NX}"', 'nrow="5" ncol="5"')
    )
    assert contact.is_project_hfield(project, 0) and not contact.is_project_hfield(other, 0)
    calls = []

    def own(*args):
        calls.append(len(calls))
        return mjx_own(*args)

    mjx_own = contact._MJX_OWN  # noqa: SLF001
    monkeypatch.setattr(contact, "_MJX_OWN", own)
    for m, want in ((project, []), (other, [0])):
        mx = mjx.put_model(m, impl="jax")
        jax.eval_shape(lambda d, mx=mx: mjx.collision(mx, d), mjx.make_data(mx))  # traces only
        assert calls == want


def test_c_boxes_fill_the_columns_exactly():
    for t, p in ((1, 0.1), (1, -0.1), (2, 0.1), (3, 0.3)):
        task = terrain.EnvTask(jnp.int32(t), jnp.float32(p))
        h = np.asarray(terrain.contact_heights(task, jax.random.key(3)))
        boxes = terrain.column_boxes(h, 256)
        live = boxes[:, 2] > terrain.RAMP_PARK_Z + 1
        top = boxes[live, 2] + boxes[live, 5]
        # every column's centre lies in exactly one box whose top is the column's height
        X, Y = np.meshgrid(terrain.XS, terrain.YS, indexing="ij")
        # (<=: the outermost columns' centres lie on the field's border)
        inside = (np.abs(X[..., None] - boxes[live, 0]) <= boxes[live, 3] + 1e-6) & (
            np.abs(Y[..., None] - boxes[live, 1]) <= boxes[live, 4] + 1e-6
        )
        solid = h > terrain.Z_BASE + 1e-6
        assert np.all(inside.sum(-1)[solid] == 1) and np.all(inside.sum(-1)[~solid] == 0)
        np.testing.assert_allclose((inside * top).sum(-1)[solid], h[solid], atol=1e-6)


def test_the_ramp_is_the_slope():
    for deg in (-11.5, 5.0):
        task = terrain.EnvTask(jnp.int32(0), jnp.float32(deg))
        pos, quat = (np.asarray(a, np.float64) for a in terrain.ramp_pose(task))
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, quat)
        top = pos + mat.reshape(3, 3) @ np.array([0.0, 0.0, terrain.RAMP_HALF[2]])
        start = top - mat.reshape(3, 3) @ np.array([terrain.RAMP_HALF[0], 0.0, 0.0])
        np.testing.assert_allclose(start, [terrain.RAMP_X0, 0.0, 0.0], atol=1e-5)
        normal = mat.reshape(3, 3)[:, 2]
        assert np.rad2deg(np.arctan2(-normal[0], normal[2])) == pytest.approx(deg, abs=1e-4)
        h = np.asarray(terrain.contact_heights(task, jax.random.key(0)))
        assert np.all(h[terrain.XS <= terrain.RAMP_X0] == 0.0)  # the pad
        assert np.all(h[terrain.XS > terrain.RAMP_X0] == terrain.Z_BASE)  # the ramp's place


def test_c_poses_the_ramp_it_collides_with():
    """MuJoCo C compiled the parked ramp as sharing the world's frame; after posing it per
    world its rotation must still follow (the C backend's slopes stood on it)."""
    import copy

    from eetg_jax import rollout_c
    from eetg_jax.config import EnvConfig

    phys = rollout_c.CPhysics(EnvConfig(backend="c", c_threads=1))
    task = terrain.EnvTask(jnp.int32(0), jnp.float32(-11.5))
    world = terrain.terrain_vector(
        terrain.to_hfield_data(terrain.contact_heights(task, jax.random.key(0))), task
    )
    m = copy.deepcopy(phys.base)
    phys._set_terrain(m, np.asarray(world, np.float64))
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    want = np.zeros(9)
    mujoco.mju_quat2Mat(want, np.asarray(terrain.ramp_pose(task)[1], np.float64))
    np.testing.assert_allclose(d.geom_xmat[phys.ramp], want, atol=1e-6)


# --------------------------------------------------------------- robots (slow)
from eetg_jax import fidelity as F  # noqa: E402

TILT = F.World("incline -11.5 as gravity", "stairs=0", None, -11.5)


@pytest.fixture(scope="module")
def tilt_c():
    # small start velocities (0.01 m/s): the slide measured is the contact's, not the push's
    return F.run_world(TILT, (F.STAND, F.STEP), "c", "training", 3, 5.0, noise=0.01)


@pytest.mark.slow
def test_standing_on_an_11_5_degree_incline_holds_in_both_engines(tilt_c):
    """Gravity tilted by 11.5 degrees over flat columns is an 11.5 degree incline. The
    feet must hold (friction 1 > tan 11.5 = 0.2): MuJoCo's default contact softness let a
    standing robot creep 0.08 m downhill in 5 s; the goal is < 0.02 m."""
    mjx = F.run_world(TILT, (F.STAND, F.STEP), "mjx", "training", 3, 5.0, noise=0.01)
    for e in (tilt_c, mjx):
        stand = e[F.STAND]
        assert stand.upright.all()
        assert np.max(np.abs(stand.distance)) < 0.02, stand.distance
    # the engines agree on the stepping trot down the incline (the same starts)
    np.testing.assert_allclose(
        np.median(mjx[F.STEP].distance), np.median(tilt_c[F.STEP].distance), atol=0.03, rtol=0.1
    )


@pytest.mark.slow
def test_trot_on_flat_columns_matches_the_exact_plane_in_c(tilt_c):
    flat = F.run_world(F.World("flat", "stairs=0"), (F.TROT, F.STEP), "c", "training", 4, 2.0)
    plane = F.run_world(
        F.World("flat", "stairs=0", "plane"), (F.TROT, F.STEP), "c", "training", 4, 2.0
    )
    for t in (F.TROT, F.STEP):
        assert flat[t].upright.mean() == plane[t].upright.mean()
        np.testing.assert_allclose(flat[t].distance, plane[t].distance, atol=0.005)
    plane_tilt = F.run_world(
        F.World("plane", "stairs=0", "plane", -11.5),
        (F.STAND, F.STEP),
        "c",
        "training",
        3,
        5.0,
        noise=0.01,
    )
    np.testing.assert_allclose(plane_tilt[F.STAND].distance, tilt_c[F.STAND].distance, atol=0.005)
