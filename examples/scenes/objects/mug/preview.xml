<mujoco model="preview_mug">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true" />
  <option timestep="0.005" integrator="implicitfast" solver="Newton" iterations="5" ls_iterations="8" cone="pyramidal">
    <flag eulerdamp="disable" />
  </option>
  <custom>
    <numeric name="max_contact_points" data="4" />
  </custom>
  <asset>
    <mesh name="mug_visual" file="visual.obj" />
    <mesh name="mug_col0" file="collision_0.obj" />
    <mesh name="mug_col1" file="collision_1.obj" />
    <mesh name="mug_col2" file="collision_2.obj" />
    <mesh name="mug_col3" file="collision_3.obj" />
    <mesh name="mug_col4" file="collision_4.obj" />
    <mesh name="mug_col5" file="collision_5.obj" />
    <mesh name="mug_col6" file="collision_6.obj" />
    <mesh name="mug_col7" file="collision_7.obj" />
    <mesh name="mug_col8" file="collision_8.obj" />
    <mesh name="mug_col9" file="collision_9.obj" />
    <mesh name="mug_col10" file="collision_10.obj" />
    <mesh name="mug_col11" file="collision_11.obj" />
    <mesh name="mug_col12" file="collision_12.obj" />
    <mesh name="mug_col13" file="collision_13.obj" />
    <mesh name="mug_col14" file="collision_14.obj" />
    <mesh name="mug_col15" file="collision_15.obj" />
  </asset>
  <worldbody>
    <light pos="0 -0.6 1.5" dir="0 0.4 -1" directional="true" />
    <geom name="table" type="plane" contype="1" conaffinity="6" size="1 1 0.05" condim="3" friction="0.8 0.005 0.0001" rgba="0.8 0.78 0.74 1" />
    <body name="mug" pos="0 0 0">
      <freejoint name="mug_joint" />
      <inertial pos="-0.008996 -0 0.035579" mass="0.062801" diaginertia="7.1456e-05 7.81952e-05 6.06193e-05" />
      <geom name="mug_visual" type="mesh" contype="0" conaffinity="0" mesh="mug_visual" group="2" rgba="0.75 0.55 0.35 1" />
      <geom name="mug_col0" type="mesh" contype="2" conaffinity="7" mesh="mug_col0" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="mug_col1" type="mesh" contype="2" conaffinity="7" mesh="mug_col1" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="mug_col2" type="mesh" contype="2" conaffinity="7" mesh="mug_col2" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="mug_col3" type="mesh" contype="2" conaffinity="7" mesh="mug_col3" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="mug_col4" type="mesh" contype="2" conaffinity="7" mesh="mug_col4" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="mug_col5" type="mesh" contype="2" conaffinity="7" mesh="mug_col5" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="mug_col6" type="mesh" contype="2" conaffinity="7" mesh="mug_col6" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="mug_col7" type="mesh" contype="2" conaffinity="7" mesh="mug_col7" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="mug_col8" type="mesh" contype="2" conaffinity="7" mesh="mug_col8" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="mug_col9" type="mesh" contype="2" conaffinity="7" mesh="mug_col9" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="mug_col10" type="mesh" contype="2" conaffinity="7" mesh="mug_col10" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="mug_col11" type="mesh" contype="2" conaffinity="7" mesh="mug_col11" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="mug_col12" type="mesh" contype="2" conaffinity="7" mesh="mug_col12" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="mug_col13" type="mesh" contype="2" conaffinity="7" mesh="mug_col13" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="mug_col14" type="mesh" contype="2" conaffinity="7" mesh="mug_col14" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="mug_col15" type="mesh" contype="2" conaffinity="7" mesh="mug_col15" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="mug_foot" type="box" contype="2" conaffinity="7" size="0.01706 0.017 0.001" pos="0 0 0.001" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.9 0.3 0.3 0.6" />
    </body>
  </worldbody>
</mujoco>