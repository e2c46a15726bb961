<!-- The A1 on a per-world heightfield. hfield_data is overwritten for every world
     (src/eetg_jax/envs/a1/terrain.py gives the grid: x -1..3 m, 101 samples; y -0.8..0.8 m,
     81 samples; value 0 is z = -1.5 m, value 1 is z = +1.0 m). The feet collide with the
     samples as flat-topped columns (envs/a1/contact.py in MJX, boxes in MuJoCo C), and a
     slope's incline is the ramp box, posed per world (terrain.ramp_pose). -->
<mujoco model="a1_terrain">
  <include file="a1.xml"/>
  <!-- Solver chosen by measurement (docs/model.md, docs/choices.md "Contact"): Newton,
       3 iterations, 6 line-search iterations, no Euler damping, 240 Hz. -->
  <!-- impratio 5: friction rows 5x stiffer than normal ones, with solref 0.01 on the feet
       and terrain, so a standing robot does not creep downhill (docs/choices.md). -->
  <option timestep="0.004166666666666667" iterations="3" ls_iterations="6" integrator="Euler"
    impratio="5">
    <flag eulerdamp="disable"/>
  </option>
  <!-- Everything below up to the floor geom is visual only (sky, floor texture, lights):
       no contact, geometry or solver setting; tests/test_render.py checks that. -->
  <visual>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.25 0.25 0.25" diffuse="0.35 0.35 0.35" specular="0.05 0.05 0.05"/>
    <quality shadowsize="4096"/>
    <map haze="0.2" fogstart="6" fogend="14"/>
    <rgba haze="0.75 0.85 0.95 1"/>
  </visual>
  <asset>
    <hfield name="terrain" nrow="81" ncol="101" size="2.0 0.8 2.5 0.1"/>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.45 0.65 0.9" rgb2="0.95 0.97 1.0" width="512" height="3072"/>
    <!-- 10 cm squares (4 m x 1.6 m heightfield / texrepeat 20 x 8, two squares per repeat
         is 10 cm each way): distance walked can be read off the floor. -->
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.80 0.74" rgb2="0.55 0.60 0.66" mark="edge" markrgb="0.3 0.3 0.32" width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="20 8" reflectance="0.05"/>
  </asset>
  <worldbody>
    <light name="sun" pos="1 -1 4" dir="-0.2 0.3 -1" directional="true" castshadow="true" diffuse="0.75 0.73 0.68" specular="0.2 0.2 0.2"/>
    <light name="fill" pos="-1 1 3" dir="0.3 -0.3 -1" directional="true" castshadow="false" diffuse="0.25 0.27 0.32"/>
    <geom name="floor" type="hfield" hfield="terrain" pos="1.0 0 -1.5" contype="0" conaffinity="1" condim="3" solref="0.01 1" material="grid"/>
    <!-- A slope's incline (3.2 m x 1.6 m top face); parked at z = -10 in other worlds. -->
    <geom name="ramp" type="box" size="1.6 0.8 0.25" pos="0.34 0 -10" contype="0" conaffinity="1" condim="3" solref="0.01 1" material="grid"/>
  </worldbody>
</mujoco>
