<!-- The A1 on a per-world heightfield. hfield_data is overwritten for every world
     (src/eetg_jax/terrain.py gives the grid: x -1..3 m, 101 samples; y -0.8..0.8 m,
     81 samples; value 0 is z = -1.5 m, value 1 is z = +1.0 m). -->
<mujoco model="a1_terrain">
  <include file="a1.xml"/>
  <!-- Solver chosen by measurement (docs/model.md): Newton, 2 iterations, 4 line-search
       iterations, no Euler damping, 240 Hz. -->
  <option timestep="0.004166666666666667" iterations="2" ls_iterations="4" integrator="Euler">
    <flag eulerdamp="disable"/>
  </option>
  <visual>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6"/>
  </visual>
  <asset>
    <hfield name="terrain" nrow="81" ncol="101" size="2.0 0.8 2.5 0.1"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.35 0.45 0.55" rgb2="0.45 0.55 0.65" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.0"/>
  </asset>
  <worldbody>
    <light pos="1 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="hfield" hfield="terrain" pos="1.0 0 -1.5" contype="0" conaffinity="1" condim="3" material="grid"/>
  </worldbody>
</mujoco>
