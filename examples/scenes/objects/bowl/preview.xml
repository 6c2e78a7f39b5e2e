<mujoco model="preview_bowl">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true" />
  <option timestep="0.005" integrator="implicitfast" solver="Newton" iterations="5" ls_iterations="8" cone="pyramidal">
    <flag eulerdamp="disable" />
  </option>
  <custom>
    <numeric name="max_contact_points" data="4" />
  </custom>
  <asset>
    <mesh name="bowl_visual" file="visual.obj" />
    <mesh name="bowl_col0" file="collision_0.obj" />
    <mesh name="bowl_col1" file="collision_1.obj" />
    <mesh name="bowl_col2" file="collision_2.obj" />
    <mesh name="bowl_col3" file="collision_3.obj" />
    <mesh name="bowl_col4" file="collision_4.obj" />
    <mesh name="bowl_col5" file="collision_5.obj" />
    <mesh name="bowl_col6" file="collision_6.obj" />
    <mesh name="bowl_col7" file="collision_7.obj" />
    <mesh name="bowl_col8" file="collision_8.obj" />
    <mesh name="bowl_col9" file="collision_9.obj" />
    <mesh name="bowl_col10" file="collision_10.obj" />
    <mesh name="bowl_col11" file="collision_11.obj" />
    <mesh name="bowl_col12" file="collision_12.obj" />
    <mesh name="bowl_col13" file="collision_13.obj" />
    <mesh name="bowl_col14" file="collision_14.obj" />
    <mesh name="bowl_col15" file="collision_15.obj" />
  </asset>
  <worldbody>
    <light pos="0 -0.6 1.5" dir="0 0.4 -1" directional="true" />
    <geom name="table" type="plane" contype="1" conaffinity="6" size="1 1 0.05" condim="3" friction="0.8 0.005 0.0001" rgba="0.8 0.78 0.74 1" />
    <body name="bowl" pos="0 0 0">
      <freejoint name="bowl_joint" />
      <inertial pos="0 0 0.025303" mass="0.081414" diaginertia="0.000133754 0.000133754 0.000217528" />
      <geom name="bowl_visual" type="mesh" contype="0" conaffinity="0" mesh="bowl_visual" group="2" rgba="0.75 0.55 0.35 1" />
      <geom name="bowl_col0" type="mesh" contype="2" conaffinity="7" mesh="bowl_col0" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="bowl_col1" type="mesh" contype="2" conaffinity="7" mesh="bowl_col1" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="bowl_col2" type="mesh" contype="2" conaffinity="7" mesh="bowl_col2" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="bowl_col3" type="mesh" contype="2" conaffinity="7" mesh="bowl_col3" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="bowl_col4" type="mesh" contype="2" conaffinity="7" mesh="bowl_col4" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="bowl_col5" type="mesh" contype="2" conaffinity="7" mesh="bowl_col5" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="bowl_col6" type="mesh" contype="2" conaffinity="7" mesh="bowl_col6" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="bowl_col7" type="mesh" contype="2" conaffinity="7" mesh="bowl_col7" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="bowl_col8" type="mesh" contype="2" conaffinity="7" mesh="bowl_col8" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="bowl_col9" type="mesh" contype="2" conaffinity="7" mesh="bowl_col9" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="bowl_col10" type="mesh" contype="2" conaffinity="7" mesh="bowl_col10" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="bowl_col11" type="mesh" contype="2" conaffinity="7" mesh="bowl_col11" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="bowl_col12" type="mesh" contype="2" conaffinity="7" mesh="bowl_col12" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="bowl_col13" type="mesh" contype="2" conaffinity="7" mesh="bowl_col13" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="bowl_col14" type="mesh" contype="2" conaffinity="7" mesh="bowl_col14" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="bowl_col15" type="mesh" contype="2" conaffinity="7" mesh="bowl_col15" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.3 0.6 0.9 0.4" />
      <geom name="bowl_foot" type="box" contype="2" conaffinity="7" size="0.02625 0.02625 0.001" pos="0 0 0.001" group="3" condim="3" friction="1 0.005 0.0001" rgba="0.9 0.3 0.3 0.6" />
    </body>
  </worldbody>
</mujoco>