<!--
  Reach Alpha 5 (4 revolute axes E, D, C, B) with a Robotiq Hand-E style parallel gripper in place of
  the Alpha jaws, for AquaCap-MJX.

  Attach the body `alpha_base` at the vehicle's `arm_mount` site:
      arm = mujoco.MjSpec.from_file("models/alpha5_hande.xml")
      vehicle_spec.attach(arm, site=vehicle_spec.site("arm_mount"), prefix="")
  The frame of `alpha_base` is the Reach URDF m3_inline_link frame (base tube along -x, axis E along
  +z). All bodies are FLU-style right-handed frames; lengths in m, angles in rad.

  Kinematics (joint origins, axes, ranges, effort): Reach Robotics reach_robotics_sdk,
  ROS2/reach_alpha_description/urdf/alpha_5.urdf.xacro:
    axis_e  origin (0, 0, 0.014)                    axis +z   range 0 .. 6.3   effort 9 N m
    axis_d  origin (-0.02, 0, 0.033)                axis +y   range 0 .. 3.8   effort 9 N m
    axis_c  origin (-0.04, 0, -0.1453), yaw pi      axis +y   range 0 .. 3.5   effort 9 N m
    axis_b  origin (0.02, 0, 0.033), yaw 2.09439    axis -z   range 0 .. 6.2   effort 9 N m
    jaw base (tool flange) (0, 0, 0.09975) from axis B; URDF velocity limit 0.5 rad/s on every axis.
  Tube diameter 40 mm (URDF collision radius 0.020, confirmed by the STL extents).
  Link masses: the open model of reference/bluerov2.md (0.341, 0.194, 0.429, 0.115, 0.333 kg; the
  last includes the jaw base, kept as the gripper adaptor). Inertias: solid cylinders of the link
  sizes (own computation). Volumes for buoyancy: models/params/alpha5.toml.

  Hand-E: 0.94 kg total (base 0.864 + 2 x 0.038 fingers), body 99 mm tall, 21 mm wide fingers,
  25 mm stroke per finger (50 mm opening = hande_left + hande_right), max grip force 130 N.
  Joint value 0 = closed (finger faces meet on the axis), 0.025 = fully open.

  Contacts: every geom has contype = conaffinity = 0; the scene builder enables explicit pairs.
  Collision geoms are capsules (MJX supports capsule-capsule/-cylinder/-box/-plane), group 3; visual
  geoms are group 2, massless.
-->
<mujoco model="alpha5_hande">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <geom contype="0" conaffinity="0"/>
    <default class="arm_visual">
      <geom group="2" density="0" contype="0" conaffinity="0" material="arm_black"/>
    </default>
    <default class="arm_collision">
      <geom group="3" density="0" type="capsule" rgba="0.3 0.6 0.9 0.3"/>
    </default>
    <default class="arm_site">
      <site group="4" size="0.006" rgba="0 1 0 1"/>
    </default>
    <!-- Alpha 5 servo joints: gear ratio 1754:1 (axes E, D, C; Reach kinematic and dynamic
         properties V007, actuator table) makes them nearly non-backdrivable. Damping = effort /
         velocity limit (9 N m / 0.5 rad/s = 18 N m s/rad) caps a saturated move at the URDF speed;
         armature is a small share of the reflected rotor inertia, for conditioning at dt = 0.002 s. -->
    <default class="alpha_joint">
      <joint type="hinge" damping="18" armature="0.02" limited="true"/>
      <default class="alpha_wrist">
        <!-- axis B: gear ratio 340:1, much lighter output inertia -->
        <joint armature="0.002"/>
      </default>
    </default>
    <!-- Hand-E fingers: damping 400 N s/m caps a force-saturated finger at 65 N / 400 = 0.16 m/s,
         about the Hand-E's maximum closing speed (150 mm/s). Armature 1 kg stands for the reflected
         inertia of the (nearly non-backdrivable) drive; with the 38 g finger alone a 65 N squeeze
         sinks centimetres into soft contacts and squirts the object out (tested), with 1 kg the pads
         settle within 1 mm at the default solref. -->
    <default class="hande_finger">
      <joint type="slide" range="0 0.025" damping="400" armature="1.0" limited="true"/>
    </default>
  </default>

  <asset>
    <material name="arm_black" rgba="0.3 0.3 0.3 1"/>
    <material name="hande_body" rgba="0.15 0.16 0.18 1"/>
    <material name="hande_metal" rgba="0.7 0.72 0.75 1"/>
    <material name="hande_pad" rgba="0.1 0.1 0.1 1"/>
  </asset>

  <worldbody>
    <!-- ===== M3 inline base (fixed to the vehicle): 40 mm tube along -x, axis E at the origin ===== -->
    <body name="alpha_base">
      <inertial pos="-0.053 0 0" mass="0.341" diaginertia="6.82e-05 6.48e-04 6.48e-04"/>
      <geom name="alpha_base_col" class="arm_collision" fromto="-0.107 0 0 0 0 0" size="0.02"/>
      <geom class="arm_visual" type="cylinder" fromto="-0.127 0 0 0 0 0" size="0.02"/>
      <geom class="arm_visual" type="cylinder" fromto="0 0 -0.02 0 0 0.014" size="0.02"/>

      <!-- ===== axis E: base rotation (M2-1-1 module) ===== -->
      <body name="alpha_shoulder" pos="0 0 0.014">
        <joint name="alpha_e" class="alpha_joint" axis="0 0 1" range="0 6.3"/>
        <inertial pos="-0.01 0 0.0265" mass="0.194" diaginertia="6.48e-05 6.48e-05 3.88e-05"/>
        <geom name="alpha_shoulder_col" class="arm_collision" fromto="0 0 0.012 -0.02 0 0.033" size="0.02"/>
        <geom class="arm_visual" type="cylinder" fromto="0 0 0 0 0 0.02" size="0.02"/>
        <geom class="arm_visual" type="box" pos="-0.01 0 0.02" size="0.02 0.02 0.01"/>
        <geom class="arm_visual" type="cylinder" fromto="-0.02 -0.02 0.033 -0.02 0.02 0.033" size="0.02"/>

        <!-- ===== axis D: shoulder (M2 upper arm, 145.3 mm between D and C) ===== -->
        <body name="alpha_upper_arm" pos="-0.02 0 0.033">
          <joint name="alpha_d" class="alpha_joint" axis="0 1 0" range="0 3.8"/>
          <inertial pos="-0.02 0 -0.0727" mass="0.429" diaginertia="1.02e-03 1.02e-03 8.58e-05"/>
          <geom name="alpha_upper_arm_col" class="arm_collision" fromto="0 0 0 -0.04 0 -0.1453" size="0.02"/>
          <geom class="arm_visual" type="cylinder" fromto="-0.02 0 -0.01 -0.02 0 -0.135" size="0.02"/>
          <geom class="arm_visual" type="cylinder" fromto="0 -0.02 0 0 0.02 0" size="0.02"/>
          <geom class="arm_visual" type="cylinder" fromto="-0.04 -0.02 -0.1453 -0.04 0.02 -0.1453" size="0.02"/>

          <!-- ===== axis C: elbow (M2-1-3 module); origin yaw pi ===== -->
          <body name="alpha_elbow" pos="-0.04 0 -0.1453" quat="0 0 0 1">
            <joint name="alpha_c" class="alpha_joint" axis="0 1 0" range="0 3.5"/>
            <inertial pos="0.01 0 0.0065" mass="0.115" diaginertia="3.84e-05 3.84e-05 2.3e-05"/>
            <geom name="alpha_elbow_col" class="arm_collision" fromto="0 0 0 0.02 0 0.02" size="0.02"/>
            <geom class="arm_visual" type="box" pos="0.01 0 0.01" size="0.02 0.02 0.012"/>
            <geom class="arm_visual" type="cylinder" fromto="0.02 0 0.01 0.02 0 0.033" size="0.02"/>

            <!-- ===== axis B: wrist rotation (M1 forearm, 40 mm tube); origin yaw 2.09439 ===== -->
            <body name="alpha_forearm" pos="0.02 0 0.033" quat="0.5000022 0 0 0.8660241">
              <joint name="alpha_b" class="alpha_wrist" axis="0 0 -1" range="0 6.2"/>
              <!-- 0.333 kg: M1 module plus the Alpha jaw base, kept as the Hand-E adaptor -->
              <inertial pos="0 0 0.06" mass="0.333" diaginertia="3.69e-04 3.69e-04 6.66e-05"/>
              <geom name="alpha_forearm_col" class="arm_collision" fromto="0 0 0 0 0 0.1" size="0.02"/>
              <geom class="arm_visual" type="cylinder" fromto="0 0 0 0 0 0.09975" size="0.02"/>

              <!-- ===== Robotiq Hand-E style gripper on an 11 mm adaptor plate at the tool flange =====
                   Frame: z = approach, y = finger travel (left finger opens along +y),
                   x = finger width. -->
              <body name="hande_base" pos="0 0 0.11075">
                <inertial pos="0 0 0.046" mass="0.864" diaginertia="1.111e-03 9.23e-04 6.23e-04"/>
                <geom name="hande_body_col" class="arm_collision" fromto="0 0 0.028 0 0 0.071" size="0.028"/>
                <geom class="arm_visual" type="cylinder" fromto="0 0 -0.011 0 0 0" size="0.0375" material="hande_metal"/>
                <geom class="arm_visual" type="box" pos="0 0 0.0495" size="0.0275 0.0375 0.0495" material="hande_body"/>
                <site name="grasp_center" class="arm_site" pos="0 0 0.136"/>
                <!-- wrist camera on the side of the body (-x), tilted 19 deg toward the finger axis so
                     the pads and the grasp centre are in view; looks along the approach direction.
                     MuJoCo camera convention: view along -z, image up = +y. -->
                <camera name="wrist" pos="-0.04 0 0.085" xyaxes="0 -1 0 -0.9444968 0 0.3285206" fovy="70"/>
                <site name="wrist_camera" class="arm_site" pos="-0.04 0 0.085" xyaxes="0 -1 0 -0.9444968 0 0.3285206"/>

                <!-- fingers start on the top face of the body (z = 0.099); pads at 26.5..47.5 mm above it.
                     Collision pad: one capsule per finger along the APPROACH axis (z), its surface
                     at the pad face (y = 0 when closed), spanning the pad's 21 mm length; radius 2 mm,
                     so its straight part is 17 mm (+-8.5 mm about the pads' middle). With 4 mm it was 13 mm,
                     and a target closed on 5.3 mm off the middle (a perception error; -2..+6 mm over
                     transfer_red_shallow trials 0-9) slid past the straight part's end during the
                     carry's turns and left the fingers (trial 5, agent_results.md sample 16). Along z it
                     is straight, so a target off-centre along the approach feels a normal force
                     straight across the fingers (no wedge); across it (x) a round object and the
                     capsule cross, whose contact normal is the common perpendicular, again straight
                     across. A capsule along x (the pad's width) instead pinched the round target with
                     its round 6 mm cross-section along the approach: the normal tilted by the
                     target's offset, pushed it outwards and it left the fingers in 3-8 s. The pad
                     patch's resistance to spinning about the grasp axis is the pairs' torsional
                     friction (condim 4, sim/scene.py PAD_FRICTION). -->
                <body name="hande_left_finger" pos="0 0 0.099">
                  <joint name="hande_left" class="hande_finger" axis="0 1 0"/>
                  <inertial pos="0 0.006 0.027" mass="0.038" diaginertia="7.6e-06 8.5e-06 1.8e-06"/>
                  <geom name="finger_left_pad" class="arm_collision" fromto="0 0.002 0.0285 0 0.002 0.0455" size="0.002"/>
                  <geom class="arm_visual" type="box" pos="0 0.0075 0.01625" size="0.0105 0.0035 0.01025" material="hande_metal"/>
                  <geom class="arm_visual" type="box" pos="0 0.00325 0.037" size="0.0105 0.00325 0.0105" material="hande_pad"/>
                </body>
                <body name="hande_right_finger" pos="0 0 0.099">
                  <joint name="hande_right" class="hande_finger" axis="0 -1 0"/>
                  <inertial pos="0 -0.006 0.027" mass="0.038" diaginertia="7.6e-06 8.5e-06 1.8e-06"/>
                  <geom name="finger_right_pad" class="arm_collision" fromto="0 -0.002 0.0285 0 -0.002 0.0455" size="0.002"/>
                  <geom class="arm_visual" type="box" pos="0 -0.0075 0.01625" size="0.0105 0.0035 0.01025" material="hande_metal"/>
                  <geom class="arm_visual" type="box" pos="0 -0.00325 0.037" size="0.0105 0.00325 0.0105" material="hande_pad"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- Position servos. Arm: kp 30 N m/rad (a saturated 9 N m effort at 0.3 rad error; static sag
       under a 2.6 N m load about 0.09 rad), forcerange = URDF effort 9 N m, ctrlrange = joint range.
       Fingers: one servo per finger, kp 5000 N/m, 65 N each (130 N together, the Hand-E manual's
       maximum grip force; see alpha5.toml for the per-finger reading of that number). -->
  <actuator>
    <position name="alpha_e" joint="alpha_e" kp="30" ctrlrange="0 6.3" forcerange="-9 9"/>
    <position name="alpha_d" joint="alpha_d" kp="30" ctrlrange="0 3.8" forcerange="-9 9"/>
    <position name="alpha_c" joint="alpha_c" kp="30" ctrlrange="0 3.5" forcerange="-9 9"/>
    <position name="alpha_b" joint="alpha_b" kp="30" ctrlrange="0 6.2" forcerange="-9 9"/>
    <position name="hande_left" joint="hande_left" kp="5000" ctrlrange="0 0.025" forcerange="-65 65"/>
    <position name="hande_right" joint="hande_right" kp="5000" ctrlrange="0 0.025" forcerange="-65 65"/>
  </actuator>
</mujoco>
