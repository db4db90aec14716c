<!-- arm7: a 7-DOF industrial arm of the KUKA LBR iiwa 14 kind, written by hand for diffik
     from primitives (cylinders, capsules, spheres).

     Kinematics (zero pose: the arm points straight up along world z, a singular pose):
       base to shoulder (joint2 axis)   0.360 m
       shoulder to elbow (joint4 axis)  0.420 m
       elbow to wrist (joint6 axis)     0.400 m
       wrist to flange                  0.126 m, plus a 0.024 m tool: the `tip` site is
                                        0.150 m past the wrist center, 1.330 m above the base.
     Joint axes z, y, z, y, z, y, z; joints 1, 3, 5, 7 turn about the link axis and the
     spherical shoulder (1-2-3) and wrist (5-6-7) have intersecting axes, as on the iiwa.
     Joint ranges (deg): +-170, +-120, +-170, +-120, +-170, +-120, +-175, written in radians.
     Velocity limits (deg/s): 85, 85, 100, 75, 130, 135, 135, stored in radians per second
     in the custom numeric `diffik_vmax` (read by diffik.velocity_limit).
     Masses [kg]: base 6.0 (fixed), links 5.0, 5.0, 3.8, 3.8, 2.6, 2.0, 0.7 + tool 0.3:
     23.2 kg moving, 29.2 kg in all (an iiwa 14 weighs about 30 kg). Inertias follow from
     the geoms (uniform density within each geom).
     Actuators: one position servo per joint, ctrlrange = joint range; the links carry
     gravcomp="1" (the robot's own gravity compensation, as a real iiwa controller does), so
     the servos track without a gravity offset while gravity stays on for everything else.
     The keyframe `home` bends the elbow away from the singular zero pose.
     Links have contype = conaffinity = 0: no self-collision. Angles are radians. -->
<mujoco model="arm7">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" gravity="0 0 -9.81" integrator="implicitfast"/>
  <custom>
    <!-- 85, 85, 100, 75, 130, 135, 135 deg/s in rad/s. -->
    <numeric name="diffik_vmax"
             data="1.4835298642 1.4835298642 1.7453292520 1.3089969390 2.2689280276 2.3561944902 2.3561944902"/>
  </custom>
  <default>
    <joint type="hinge" damping="0.5" armature="0.1"/>
    <geom contype="0" conaffinity="0" rgba="0.95 0.55 0.15 1"/>
    <default class="grey">
      <geom rgba="0.6 0.6 0.62 1"/>
    </default>
    <default class="joint_housing">
      <geom type="cylinder" rgba="0.25 0.25 0.27 1"/>
    </default>
  </default>
  <visual>
    <global offwidth="640" offheight="640"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.5 0.5 0.5"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.85 0.85 0.85" rgb2="0.75 0.75 0.75"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.1"/>
  </asset>
  <worldbody>
    <light name="key" pos="1.5 -1.5 3" dir="-0.5 0.5 -1" directional="true"/>
    <light name="top" pos="0 0 4" dir="0 0 -1"/>
    <camera name="front" pos="1.95 -1.65 1.25" xyaxes="0.646 0.763 0 -0.205 0.174 0.963"/>
    <camera name="side" pos="0 -3.2 0.8" xyaxes="1 0 0 0 0 1"/>
    <geom name="floor" type="plane" size="3 3 0.1" material="grid"
          rgba="0.5 0.5 0.5 1" contype="1" conaffinity="1"/>

    <body name="base" pos="0 0 0">
      <geom name="base" class="grey" type="cylinder" size="0.11 0.0785" pos="0 0 0.0785"
            mass="6.0"/>

      <body name="link1" pos="0 0 0.1575" gravcomp="1">
        <joint name="joint1" axis="0 0 1" range="-2.9670597284 2.9670597284"/>
        <geom name="link1" type="cylinder" size="0.08 0.09" pos="0 0 0.09" mass="4.0"/>
        <geom name="shoulder" class="joint_housing" size="0.085 0.07" pos="0 0 0.2025"
              euler="1.5707963268 0 0" mass="1.0"/>

        <body name="link2" pos="0 0 0.2025" gravcomp="1">
          <joint name="joint2" axis="0 1 0" range="-2.0943951024 2.0943951024"/>
          <geom name="link2" type="capsule" fromto="0 0 0.02 0 0 0.21" size="0.075"
                mass="5.0"/>

          <body name="link3" pos="0 0 0.21" gravcomp="1">
            <joint name="joint3" axis="0 0 1" range="-2.9670597284 2.9670597284"/>
            <geom name="link3" type="cylinder" size="0.07 0.09" pos="0 0 0.09" mass="3.0"/>
            <geom name="elbow" class="joint_housing" size="0.075 0.065" pos="0 0 0.21"
                  euler="1.5707963268 0 0" mass="0.8"/>

            <body name="link4" pos="0 0 0.21" gravcomp="1">
              <joint name="joint4" axis="0 1 0" range="-2.0943951024 2.0943951024"/>
              <geom name="link4" type="capsule" fromto="0 0 0.02 0 0 0.2" size="0.068"
                    mass="3.8"/>

              <body name="link5" pos="0 0 0.2" gravcomp="1">
                <joint name="joint5" axis="0 0 1" range="-2.9670597284 2.9670597284"/>
                <geom name="link5" type="cylinder" size="0.062 0.085" pos="0 0 0.085"
                      mass="2.0"/>
                <geom name="wrist" class="joint_housing" size="0.065 0.06" pos="0 0 0.2"
                      euler="1.5707963268 0 0" mass="0.6"/>

                <body name="link6" pos="0 0 0.2" gravcomp="1">
                  <joint name="joint6" axis="0 1 0" range="-2.0943951024 2.0943951024"/>
                  <geom name="link6" type="sphere" size="0.065" mass="2.0"/>
                  <geom name="link6_neck" class="grey" type="cylinder" size="0.05 0.0325"
                        pos="0 0 0.0675" mass="0"/>

                  <body name="link7" pos="0 0 0.1" gravcomp="1">
                    <joint name="joint7" axis="0 0 1" range="-3.0543261910 3.0543261910"/>
                    <geom name="link7" class="grey" type="cylinder" size="0.045 0.013"
                          pos="0 0 0.013" mass="0.7"/>
                    <!-- The flange is 0.126 m past the wrist center (joint6 axis). -->
                    <site name="flange" pos="0 0 0.026" size="0.01" rgba="0.2 0.2 0.9 1"/>
                    <geom name="tool" type="cylinder" size="0.015 0.012" pos="0 0 0.038"
                          rgba="0.1 0.1 0.1 1" mass="0.3"/>
                    <!-- Tool tip: 0.150 m past the wrist center; z along the tool. -->
                    <site name="tip" pos="0 0 0.05" size="0.012" rgba="1 0.3 0.2 1"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="servo1" joint="joint1" kp="3000" kv="150"
              ctrlrange="-2.9670597284 2.9670597284"/>
    <position name="servo2" joint="joint2" kp="3000" kv="150"
              ctrlrange="-2.0943951024 2.0943951024"/>
    <position name="servo3" joint="joint3" kp="2000" kv="80"
              ctrlrange="-2.9670597284 2.9670597284"/>
    <position name="servo4" joint="joint4" kp="2000" kv="80"
              ctrlrange="-2.0943951024 2.0943951024"/>
    <position name="servo5" joint="joint5" kp="1000" kv="30"
              ctrlrange="-2.9670597284 2.9670597284"/>
    <position name="servo6" joint="joint6" kp="1000" kv="30"
              ctrlrange="-2.0943951024 2.0943951024"/>
    <position name="servo7" joint="joint7" kp="500" kv="15"
              ctrlrange="-3.0543261910 3.0543261910"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0.6 0 -1.2 0 0.9 0"
         ctrl="0 0.6 0 -1.2 0 0.9 0"/>
  </keyframe>
</mujoco>
