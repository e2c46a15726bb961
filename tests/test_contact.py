"""Foot-terrain contact you can trust (issue 21): the heightfield's columns in MJX against
closed-form sphere-box contacts and against MuJoCo C's boxes; robots on the project's
terrain against the same surface as exact geometry (src/eetg_jax/fidelity.py)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from eetg_jax.envs.a1 import contact, terrain
from eetg_jax.envs.a1.env import A1Env  # installs the column collider

# One free sphere of the foot's radius on the project's heightfield grid.
SPHERE_XML = f"""
<mujoco>
  <asset><hfield name="t" nrow="{terrain.NY}" ncol="{terrain.NX}" size="2.0 0.8 2.5 0.1"/></asset>
  <worldbody>
    <geom name="floor" type="hfield" hfield="t" pos="1.0 0 -1.5" contype="0" conaffinity="1"/>
    <body>
      <freejoint/><geom name="ball" type="sphere" size="0.02" contype="1" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>"""


@pytest.fixture(scope="module")
def sphere_contacts():
    from mujoco import mjx

    m = mujoco.MjModel.from_xml_string(SPHERE_XML)
    mx = mjx.put_model(m, impl="jax")
    assert A1Env  # the import installed the collider
    fn = mjx._src.collision_driver._COLLISION_FUNC  # noqa: SLF001 (what install() sets)
    assert fn[(mjx._src.types.GeomType.HFIELD, mjx._src.types.GeomType.SPHERE)] is (
        contact.hfield_sphere_columns
    )

    @jax.jit
    def run(h, p):
        d = mjx.make_data(mx).replace(qpos=jnp.concatenate([p, jnp.array([1.0, 0, 0, 0])]))
        d = mjx.forward(mx.replace(hfield_data=terrain.to_hfield_data(h)), d)
        c = d._impl.contact
        return c.dist, c.frame[:, 0], c.pos

    def contacts(h, p):
        dist, n, pos = (np.asarray(a) for a in run(jnp.asarray(h), jnp.asarray(p, jnp.float32)))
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
