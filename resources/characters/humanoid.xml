<!--
  SMP humanoid: the DeepMimic humanoid3d character (15 bodies, 45 kg) in MuJoCo, Z-up,
  facing +x, left = +y. Built from DeepMimic's data/characters/humanoid3d.txt: the same
  segment offsets, collision shapes, masses, PD gains and torque limits, with DeepMimic's
  Y-up axes mapped (x, y, z) -> (x, -z, y). Rest pose: standing, arms hanging down.

  Spherical joints are MuJoCo ball joints driven by three position actuators whose gear
  axes pick the x, y and z components of the joint's exponential map, so a PD target is
  an exp map (as in the paper) and the PD loop runs inside MuJoCo at every substep.
  Knees and elbows are hinges; wrists are fixed. Per-axis limits of the spherical joints
  live in core/character/humanoid.py (action bounds); the ball range is their cone.
-->
<mujoco model="smp_humanoid">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.00833333" integrator="implicitfast"/>
  <size memory="2M"/>

  <visual>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6"/>
    <quality shadowsize="2048"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".82 .84 .86" rgb2=".70 .72 .75" width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true" reflectance="0"/>
    <material name="body" rgba="0.4706 0.549 0.6863 1"/>
  </asset>

  <default>
    <joint armature="0.01" damping="0" limited="true"/>
    <geom contype="1" conaffinity="0" condim="3" friction="1 0.05 0.05" solimp=".9 .99 .003" solref=".015 1" material="body"/>
    <default class="chest"><joint armature="0.02"/><position kp="1000" kv="100" forcerange="-200 200"/></default>
    <default class="neck"><position kp="100" kv="10" forcerange="-50 50"/></default>
    <default class="hip"><joint armature="0.02"/><position kp="500" kv="50" forcerange="-200 200"/></default>
    <default class="knee"><joint armature="0.02"/><position kp="500" kv="50" forcerange="-150 150"/></default>
    <default class="ankle"><position kp="400" kv="40" forcerange="-90 90"/></default>
    <default class="shoulder"><joint armature="0.02"/><position kp="400" kv="40" forcerange="-100 100"/></default>
    <default class="elbow"><position kp="300" kv="30" forcerange="-60 60"/></default>
  </default>

  <worldbody>
    <light name="sun" directional="true" pos="0 0 6" dir="0.3 0.2 -1" diffuse="0.5 0.5 0.5"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" contype="0" conaffinity="1" condim="3"/>

    <body name="pelvis" pos="0 0 0.8814">
      <freejoint name="root"/>
      <geom name="pelvis" type="sphere" size="0.09" pos="0 0 0.07" mass="6"/>

      <body name="torso" pos="0 0 0.236151">
        <joint name="chest" class="chest" type="ball" range="0 1.2"/>
        <geom name="torso" type="sphere" size="0.11" pos="0 0 0.12" mass="14"/>

        <body name="head" pos="0 0 0.223894">
          <joint name="neck" class="neck" type="ball" range="0 1.0"/>
          <geom name="head" type="sphere" size="0.1025" pos="0 0 0.175" mass="2"/>
        </body>

        <body name="right_upper_arm" pos="-0.02405 -0.18311 0.2435">
          <joint name="right_shoulder" class="shoulder" type="ball" range="0 3.14"/>
          <geom name="right_upper_arm" type="capsule" fromto="0 0 -0.05 0 0 -0.23" size="0.045" mass="1.5"/>
          <body name="right_lower_arm" pos="0 0 -0.274788">
            <joint name="right_elbow" class="elbow" type="hinge" axis="0 1 0" range="-3.14 0"/>
            <geom name="right_lower_arm" type="capsule" fromto="0 0 -0.0525 0 0 -0.1875" size="0.04" mass="1"/>
            <body name="right_hand" pos="0 0 -0.258947">
              <geom name="right_hand" type="sphere" size="0.04" mass="0.5"/>
            </body>
          </body>
        </body>

        <body name="left_upper_arm" pos="-0.02405 0.18311 0.2435">
          <joint name="left_shoulder" class="shoulder" type="ball" range="0 3.14"/>
          <geom name="left_upper_arm" type="capsule" fromto="0 0 -0.05 0 0 -0.23" size="0.045" mass="1.5"/>
          <body name="left_lower_arm" pos="0 0 -0.274788">
            <joint name="left_elbow" class="elbow" type="hinge" axis="0 1 0" range="-3.14 0"/>
            <geom name="left_lower_arm" type="capsule" fromto="0 0 -0.0525 0 0 -0.1875" size="0.04" mass="1"/>
            <body name="left_hand" pos="0 0 -0.258947">
              <geom name="left_hand" type="sphere" size="0.04" mass="0.5"/>
            </body>
          </body>
        </body>
      </body>

      <body name="right_thigh" pos="0 -0.084887 0">
        <joint name="right_hip" class="hip" type="ball" range="0 2.57"/>
        <geom name="right_thigh" type="capsule" fromto="0 0 -0.06 0 0 -0.36" size="0.055" mass="4.5"/>
        <body name="right_shin" pos="0 0 -0.421546">
          <joint name="right_knee" class="knee" type="hinge" axis="0 1 0" range="0 3.14"/>
          <geom name="right_shin" type="capsule" fromto="0 0 -0.045 0 0 -0.355" size="0.05" mass="3"/>
          <body name="right_foot" pos="0 0 -0.40987">
            <joint name="right_ankle" class="ankle" type="ball" range="0 1.57"/>
            <geom name="right_foot" type="box" size="0.0885 0.045 0.0275" pos="0.045 0 -0.0225" mass="1"/>
          </body>
        </body>
      </body>

      <body name="left_thigh" pos="0 0.084887 0">
        <joint name="left_hip" class="hip" type="ball" range="0 2.57"/>
        <geom name="left_thigh" type="capsule" fromto="0 0 -0.06 0 0 -0.36" size="0.055" mass="4.5"/>
        <body name="left_shin" pos="0 0 -0.421546">
          <joint name="left_knee" class="knee" type="hinge" axis="0 1 0" range="0 3.14"/>
          <geom name="left_shin" type="capsule" fromto="0 0 -0.045 0 0 -0.355" size="0.05" mass="3"/>
          <body name="left_foot" pos="0 0 -0.40987">
            <joint name="left_ankle" class="ankle" type="ball" range="0 1.57"/>
            <geom name="left_foot" type="box" size="0.0885 0.045 0.0275" pos="0.045 0 -0.0225" mass="1"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="chest_x" joint="chest" class="chest" gear="1 0 0"/>
    <position name="chest_y" joint="chest" class="chest" gear="0 1 0"/>
    <position name="chest_z" joint="chest" class="chest" gear="0 0 1"/>
    <position name="neck_x" joint="neck" class="neck" gear="1 0 0"/>
    <position name="neck_y" joint="neck" class="neck" gear="0 1 0"/>
    <position name="neck_z" joint="neck" class="neck" gear="0 0 1"/>
    <position name="right_shoulder_x" joint="right_shoulder" class="shoulder" gear="1 0 0"/>
    <position name="right_shoulder_y" joint="right_shoulder" class="shoulder" gear="0 1 0"/>
    <position name="right_shoulder_z" joint="right_shoulder" class="shoulder" gear="0 0 1"/>
    <position name="right_elbow" joint="right_elbow" class="elbow"/>
    <position name="left_shoulder_x" joint="left_shoulder" class="shoulder" gear="1 0 0"/>
    <position name="left_shoulder_y" joint="left_shoulder" class="shoulder" gear="0 1 0"/>
    <position name="left_shoulder_z" joint="left_shoulder" class="shoulder" gear="0 0 1"/>
    <position name="left_elbow" joint="left_elbow" class="elbow"/>
    <position name="right_hip_x" joint="right_hip" class="hip" gear="1 0 0"/>
    <position name="right_hip_y" joint="right_hip" class="hip" gear="0 1 0"/>
    <position name="right_hip_z" joint="right_hip" class="hip" gear="0 0 1"/>
    <position name="right_knee" joint="right_knee" class="knee"/>
    <position name="right_ankle_x" joint="right_ankle" class="ankle" gear="1 0 0"/>
    <position name="right_ankle_y" joint="right_ankle" class="ankle" gear="0 1 0"/>
    <position name="right_ankle_z" joint="right_ankle" class="ankle" gear="0 0 1"/>
    <position name="left_hip_x" joint="left_hip" class="hip" gear="1 0 0"/>
    <position name="left_hip_y" joint="left_hip" class="hip" gear="0 1 0"/>
    <position name="left_hip_z" joint="left_hip" class="hip" gear="0 0 1"/>
    <position name="left_knee" joint="left_knee" class="knee"/>
    <position name="left_ankle_x" joint="left_ankle" class="ankle" gear="1 0 0"/>
    <position name="left_ankle_y" joint="left_ankle" class="ankle" gear="0 1 0"/>
    <position name="left_ankle_z" joint="left_ankle" class="ankle" gear="0 0 1"/>
  </actuator>
</mujoco>
