<!--
  Franka Emika Panda for radar-mjx, written by this project from the published kinematic and
  inertial facts of the arm (link offsets, joint axes and limits, masses, inertias).

  Frames: the base (link0) sits at the world origin on the table top (z = 0), x forward, z up.
  Collision: only the hand and the two finger pads collide (contype 4 = robot); arm links are
  visual capsules with contype = conaffinity = 0, so there is no self-collision and the arm
  never touches objects, as in MJX-oriented Panda models.
  Actuation: position servos on the seven arm joints (kp/kv per joint); one actuator drives the
  left finger and an equality keeps the right finger symmetric (opening 0 .. 0.08 m).
  The TCP site `tcp` sits between the finger pads, 0.1034 m along the hand z axis.
  This file is a fragment: scene.py inserts it into a full scene with the table and objects.
-->
<mujoco model="radar_panda">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <default class="arm">
      <joint type="hinge" axis="0 0 1" armature="0.1" damping="40" range="-2.8973 2.8973"/>
      <position forcerange="-100 100" ctrlrange="-2.8973 2.8973"/>
      <geom type="capsule" contype="0" conaffinity="0" group="1" density="0" rgba="0.92 0.93 0.94 1"/>
      <default class="wrist">
        <joint damping="2"/>
        <position forcerange="-12 12"/>
      </default>
      <default class="finger">
        <joint type="slide" axis="0 1 0" range="0 0.04" damping="10" armature="0.2"/>
      </default>
      <default class="pad">
        <geom type="box" size="0.0095 0.0076 0.0105" contype="4" conaffinity="3" condim="4"
              friction="1.5 0.002 0.0001" solimp="0.99 0.995 0.01" solref="0.01 1" density="0"
              rgba="0.2 0.2 0.2 1" group="0"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="link0" gravcomp="1" childclass="arm">
      <inertial mass="0.629769" pos="-0.041018 -0.00014 0.049974"
                fullinertia="0.00315 0.00388 0.004285 8.2904e-7 0.00015 8.2299e-6"/>
      <geom name="link0_vis" fromto="0 0 0.02 0 0 0.26" size="0.06"/>
      <body name="link1" gravcomp="1" pos="0 0 0.333">
        <inertial mass="4.970684" pos="0.003875 0.002081 -0.04762"
                  fullinertia="0.70337 0.70661 0.009117 -0.000139 0.006772 0.019169"/>
        <joint name="joint1"/>
        <geom name="link1_vis" fromto="0 0 -0.07 0 0 0.0" size="0.06"/>
        <body name="link2" gravcomp="1" quat="0.70710678 -0.70710678 0 0">
          <inertial mass="0.646926" pos="-0.003141 -0.02872 0.003495"
                    fullinertia="0.007962 0.02811 0.025995 -0.003925 0.010254 0.000704"/>
          <joint name="joint2" range="-1.7628 1.7628"/>
          <geom name="link2_vis" fromto="0 0 0 0 -0.25 0" size="0.06"/>
          <body name="link3" gravcomp="1" pos="0 -0.316 0" quat="0.70710678 0.70710678 0 0">
            <inertial mass="3.228604" pos="0.027518 0.039252 -0.066502"
                      fullinertia="0.037242 0.036155 0.01083 -0.004761 -0.011396 -0.012805"/>
            <joint name="joint3"/>
            <geom name="link3_vis" fromto="0 0 -0.1 0.08 0 0" size="0.055"/>
            <body name="link4" gravcomp="1" pos="0.0825 0 0" quat="0.70710678 0.70710678 0 0">
              <inertial mass="3.587895" pos="-0.05317 0.104419 0.027454"
                        fullinertia="0.025853 0.019552 0.028323 0.007796 -0.001332 0.008641"/>
              <joint name="joint4" range="-3.0718 -0.0698"/>
              <geom name="link4_vis" fromto="0 0 0 -0.08 0.1 0" size="0.055"/>
              <body name="link5" gravcomp="1" pos="-0.0825 0.384 0" quat="0.70710678 -0.70710678 0 0">
                <inertial mass="1.225946" pos="-0.011953 0.041065 -0.038437"
                          fullinertia="0.035549 0.029474 0.008627 -0.002117 -0.004037 0.000229"/>
                <joint name="joint5" class="wrist"/>
                <geom name="link5_vis" fromto="0 0 -0.26 0 0 -0.02" size="0.05"/>
                <body name="link6" gravcomp="1" quat="0.70710678 0.70710678 0 0">
                  <inertial mass="1.666555" pos="0.060149 -0.014117 -0.010517"
                            fullinertia="0.001964 0.004354 0.005433 0.000109 -0.001158 0.000341"/>
                  <joint name="joint6" class="wrist" range="-0.0175 3.7525"/>
                  <geom name="link6_vis" fromto="0 0 -0.02 0.088 0 0" size="0.045"/>
                  <body name="link7" gravcomp="1" pos="0.088 0 0" quat="0.70710678 0.70710678 0 0">
                    <inertial mass="0.73552" pos="0.010517 -0.004252 0.061597"
                              fullinertia="0.012516 0.010027 0.004815 -0.000428 -0.001196 -0.000741"/>
                    <joint name="joint7" class="wrist"/>
                    <geom name="link7_vis" fromto="0 0 -0.02 0 0 0.08" size="0.04"/>
                    <body name="hand" gravcomp="1" pos="0 0 0.107" quat="0.92387953 0 0 -0.38268343">
                      <inertial mass="0.73" pos="-0.01 0 0.03" diaginertia="0.001 0.0025 0.0017"/>
                      <!-- Hand collision: one capsule across the finger axis (y), robot class. -->
                      <geom name="hand_col" type="capsule" fromto="0 -0.07 0.03 0 0.07 0.03" size="0.025"
                            contype="4" conaffinity="3" condim="3" friction="0.6 0.005 0.0001" group="0"
                            rgba="0.92 0.93 0.94 1"/>
                      <site name="tcp" pos="0 0 0.1034" size="0.006" rgba="1 0.2 0.2 1" group="2"/>
                      <body name="left_finger" gravcomp="1" pos="0 0 0.0584">
                        <inertial mass="0.015" pos="0 0 0" diaginertia="2.375e-6 2.375e-6 7.5e-7"/>
                        <joint name="finger_joint1" class="finger"/>
                        <geom name="left_finger_vis" type="box" size="0.0095 0.008 0.022" pos="0 0.012 0.022"/>
                        <geom name="left_pad" class="pad" pos="0 0.0076 0.045"/>
                      </body>
                      <body name="right_finger" gravcomp="1" pos="0 0 0.0584" quat="0 0 0 1">
                        <inertial mass="0.015" pos="0 0 0" diaginertia="2.375e-6 2.375e-6 7.5e-7"/>
                        <joint name="finger_joint2" class="finger"/>
                        <geom name="right_finger_vis" type="box" size="0.0095 0.008 0.022" pos="0 0.012 0.022"/>
                        <geom name="right_pad" class="pad" pos="0 0.0076 0.045"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <equality>
    <joint name="finger_coupling" joint1="finger_joint1" joint2="finger_joint2" solimp="0.95 0.99 0.001" solref="0.005 1"/>
  </equality>

  <actuator>
    <position name="act_joint1" class="arm" joint="joint1" kp="1000" kv="20"/>
    <position name="act_joint2" class="arm" joint="joint2" kp="1000" kv="20" ctrlrange="-1.7628 1.7628"/>
    <position name="act_joint3" class="arm" joint="joint3" kp="750" kv="4"/>
    <position name="act_joint4" class="arm" joint="joint4" kp="750" kv="4" ctrlrange="-3.0718 -0.0698"/>
    <position name="act_joint5" class="wrist" joint="joint5" kp="300" kv="2"/>
    <position name="act_joint6" class="wrist" joint="joint6" kp="300" kv="2" ctrlrange="-0.0175 3.7525"/>
    <position name="act_joint7" class="wrist" joint="joint7" kp="300" kv="2"/>
    <!-- Per-finger opening target in metres (0 closed .. 0.04 open); 20 N per cm of squeeze, capped at 40 N. -->
    <position name="act_gripper" joint="finger_joint1" kp="2000" kv="60" ctrlrange="0 0.04" forcerange="-40 40"/>
  </actuator>
</mujoco>
