<mujoco model="drawer">
  <compiler angle="radian" />
  <default>
    <default class="board">
      <geom type="box" contype="1" conaffinity="6" condim="3" friction="0.8 0.005 0.0001" rgba="0.62 0.45 0.3 1" />
    </default>
  </default>
  <asset>
    <mesh name="drawer_handle_mesh" file="drawer_handle.obj" />
  </asset>
  <worldbody>
    <body name="drawer_cabinet" pos="0.024098075 0 0">
      <geom name="cabinet_bottom" class="board" size="0.12 0.11 0.005" pos="0 0 0.005" mass="1.0" />
      <geom name="cabinet_top" class="board" size="0.12 0.11 0.005" pos="0 0 0.135" mass="1.0" />
      <geom name="cabinet_back" class="board" size="0.005 0.11 0.06" pos="0.115 0 0.07" mass="0.5" />
      <geom name="cabinet_left" class="board" size="0.115 0.005 0.06" pos="-0.005 0.105 0.07" mass="0.5" />
      <geom name="cabinet_right" class="board" size="0.115 0.005 0.06" pos="-0.005 -0.105 0.07" mass="0.5" />
      <body name="drawer_box" pos="0 0 0">
        <joint name="drawer_slide" type="slide" axis="-1 0 0" range="0 0.12" limited="true" damping="4" armature="0.02" frictionloss="0.2" />
        <geom name="drawer_floor" class="board" size="0.105 0.095 0.003" pos="-0.005 0 0.015" mass="0.2" />
        <geom name="drawer_back" class="board" size="0.004 0.095 0.035" pos="0.096 0 0.053" mass="0.06" />
        <geom name="drawer_left" class="board" size="0.105 0.004 0.035" pos="-0.005 0.091 0.053" mass="0.06" />
        <geom name="drawer_right" class="board" size="0.105 0.004 0.035" pos="-0.005 -0.091 0.053" mass="0.06" />
        <geom name="drawer_front" class="board" size="0.005 0.108 0.062" pos="-0.125 0 0.07" mass="0.12" rgba="0.7 0.52 0.36 1" />
        <geom name="handle_standoff_l" class="board" size="0.015 0.005 0.005" pos="-0.145 0.035 0.1" mass="0.01" rgba="0.25 0.25 0.27 1" />
        <geom name="handle_standoff_r" class="board" size="0.015 0.005 0.005" pos="-0.145 -0.035 0.1" mass="0.01" rgba="0.25 0.25 0.27 1" />
        <geom name="handle_bar" type="mesh" mesh="drawer_handle_mesh" pos="-0.163 0 0.1" contype="1" conaffinity="6" condim="3" friction="1.2 0.005 0.0001" mass="0.03" rgba="0.25 0.25 0.27 1" />
        <site name="drawer_handle_site" pos="-0.163 0 0.1" size="0.005" />
      </body>
    </body>
  </worldbody>
</mujoco>