<!--
  tfbot: a differential-drive (unicycle) robot with a pan camera, for tfservo.

  Frames (see docs/design.rst, Frames and signs):
    base        F_m: origin at the midpoint of the wheel axle, x forward (i_m), y left (j_m), z up.
    pan_link    on a vertical hinge at g_ms = (d, lateral) in F_m; pan angle xi, counter-clockwise positive.
    pan_camera  optical centre ON the pan axis; a MuJoCo camera looks along its local -z with +y up, so
                xyaxes="0 -1 0 0 0 1" makes the optical axis i_s = +x of pan_link (horizontal).

  This file and scene.xml are the single source of truth for the physical robot: masses, wheel radius 0.10 m,
  track 0.40 m, wheel and pan actuators (gains, speed and torque limits), friction, camera height 0.45 m, and
  the physics step (scene.xml). tfservo reads them from the compiled model. A scenario's `physics:` section may
  override some of them; tfservo.worlds.mujoco_world applies those with mujoco.MjSpec, never by editing this
  text. What a scenario defines - the camera mount g_ms = (d, lateral) (here d = 0.51 m), the image size and
  field of view (here fovy for 640x480 at fovx = 90 deg) - is edited the same way. Lengths m, masses kg, angles
  rad (fovy: degrees, MuJoCo convention).
-->
<mujoco model="tfbot">
  <compiler angle="radian" autolimits="true"/>

  <custom>
    <!-- Named geometric parameters, each shaping several elements: wheel_radius the wheel geoms, the base height
         (also in the keyframe "home") and the caster offset; track_width the wheel bodies at y = +-track/2;
         camera_height the pan unit's height (h - wheel_radius above the axle), the mast and the markers. The
         elements below must agree with them (tfservo checks it when it loads the model). -->
    <numeric name="wheel_radius" data="0.1"/>
    <numeric name="track_width" data="0.4"/>
    <numeric name="camera_height" data="0.45"/>
  </custom>

  <default>
    <default class="tfbot">
      <joint damping="0" armature="0"/>
      <default class="visual">
        <geom contype="0" conaffinity="0" group="2" density="0" material="body_grey"/>
      </default>
      <default class="collision">
        <!-- Robot geoms collide with the floor only: contype 1 meets the floor's conaffinity 1, and robot
             geoms do not accept each other (conaffinity 0). -->
        <geom contype="1" conaffinity="0" group="3" density="0"/>
      </default>
      <default class="wheel">
        <!-- Positive rotation about +y rolls the wheel forward (+x). armature: rotor inertia through the gearbox. -->
        <joint type="hinge" axis="0 1 0" damping="0" armature="0.002"/>
        <default class="wheel_collision">
          <!-- The tyre touches the floor at one point under the hub: a sphere of the wheel radius is the limit
               of a narrow tyre (a cylinder, even 8 mm wide, makes two rim contacts per wheel and scrubs ~0.3 %
               of the yaw rate on spot turns). It meets nothing but the floor. Rubber on floor; its priority
               over the floor makes these friction values the contact's. -->
          <geom type="sphere" size="0.1" contype="1" conaffinity="0" group="3"
                density="0" friction="1.0 0.005 0.0001" priority="1" condim="3"/>
        </default>
        <default class="wheel_visual">
          <geom type="cylinder" size="0.1 0.02" zaxis="0 1 0" contype="0" conaffinity="0" group="2"
                density="0" material="tyre"/>
        </default>
        <default class="wheel_motor">
          <!-- Velocity loop of the motor driver: torque = kv (omega_cmd - omega), saturated at 5 N m (about 2/3
               of a wheel's traction limit, mu N r = 1 x 75 N x 0.1 m ~ 7.5 N m at rest); time constant
               I_wheel,eff / kv ~ 3 ms. Speed command limit 20 rad/s (2 m/s). -->
          <velocity kv="40" ctrlrange="-20 20" forcerange="-5 5"/>
        </default>
      </default>
      <default class="caster">
        <!-- Passive caster modelled as a frictionless ball: condim 1 and a priority above the floor's. -->
        <geom type="sphere" size="0.03" contype="1" conaffinity="0" group="3" density="0"
              condim="1" friction="0 0 0" priority="2"/>
      </default>
      <default class="pan">
        <!-- Servo on the integrated setpoint xi_ref = int v_xi dt, clamped to actrange (the pan range, 2.8 rad);
             the joint stop is 0.05 rad beyond it. kv about critical for the pan inertia. -->
        <joint type="hinge" axis="0 0 1" range="-2.85 2.85" damping="0.005" armature="0.001"/>
        <intvelocity kp="10" kv="0.25" ctrlrange="-3 3" actrange="-2.8 2.8" forcerange="-2 2"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="body_grey" rgba="0.55 0.55 0.57 1" specular="0.2" shininess="0.2"/>
    <material name="dark" rgba="0.15 0.15 0.15 1" specular="0.1"/>
    <material name="tyre" rgba="0.08 0.08 0.08 1" specular="0.05"/>
  </asset>

  <worldbody>
    <body name="base" pos="0 0 0.1" childclass="tfbot">
      <freejoint name="root"/>
      <!-- Chassis 14 kg + battery 4 kg near the axle; COM ahead of the axle so the caster carries ~1/4. -->
      <inertial pos="0.11 0 0.02" mass="18" diaginertia="0.16 0.45 0.55"/>
      <geom name="chassis" class="visual" type="box" pos="0.15 0 0.02" size="0.30 0.15 0.06"/>
      <geom name="mast" class="visual" type="cylinder" pos="0.51 0 0.2" size="0.02 0.12" material="dark"/>
      <geom name="caster_visual" class="visual" type="sphere" pos="0.42 0 -0.07" size="0.03" material="dark"/>
      <geom name="caster" class="caster" pos="0.42 0 -0.07"/>
      <site name="base_site" pos="0 0 0" size="0.01" group="4"/>

      <body name="wheel_left" pos="0 0.2 0">
        <inertial pos="0 0 0" mass="1.0" diaginertia="0.0026 0.005 0.0026"/>
        <joint name="wheel_left" class="wheel"/>
        <geom name="wheel_left_visual" class="wheel_visual"/>
        <geom name="wheel_left_collision" class="wheel_collision"/>
      </body>
      <body name="wheel_right" pos="0 -0.2 0">
        <inertial pos="0 0 0" mass="1.0" diaginertia="0.0026 0.005 0.0026"/>
        <joint name="wheel_right" class="wheel"/>
        <geom name="wheel_right_visual" class="wheel_visual"/>
        <geom name="wheel_right_collision" class="wheel_collision"/>
      </body>

      <!-- Pan unit: hinge axis vertical through g_ms = (d, lateral); the optical centre lies on it. -->
      <body name="pan_link" pos="0.51 0 0.35">
        <inertial pos="-0.03 0 0" mass="0.4" diaginertia="5e-4 5e-4 5e-4"/>
        <joint name="pan" class="pan"/>
        <!-- Housing entirely behind the optical centre (x < -0.01) so it never enters the view. -->
        <geom name="camera_housing" class="visual" type="box" pos="-0.045 0 0" size="0.035 0.035 0.03"
              material="dark"/>
        <camera name="pan_camera" pos="0 0 0" xyaxes="0 -1 0 0 0 1" fovy="73.7397952917"
                resolution="640 480"/>
        <site name="camera_site" pos="0 0 0" size="0.005" group="4"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <velocity name="wheel_left_motor" class="wheel_motor" joint="wheel_left"/>
    <velocity name="wheel_right_motor" class="wheel_motor" joint="wheel_right"/>
    <intvelocity name="pan_servo" class="pan" joint="pan"/>
  </actuator>

  <sensor>
    <jointpos name="wheel_left_pos" joint="wheel_left"/>
    <jointpos name="wheel_right_pos" joint="wheel_right"/>
    <jointvel name="wheel_left_vel" joint="wheel_left"/>
    <jointvel name="wheel_right_vel" joint="wheel_right"/>
    <jointpos name="pan_pos" joint="pan"/>
    <jointvel name="pan_vel" joint="pan"/>
    <framepos name="base_pos" objtype="site" objname="base_site"/>
    <framequat name="base_quat" objtype="site" objname="base_site"/>
  </sensor>
</mujoco>
