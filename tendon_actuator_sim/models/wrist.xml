<!-- A two-joint wrist driven by four tendons, one at each corner of the forearm, as the
     wrist's own muscles are (flexor carpi radialis and ulnaris, extensor carpi radialis
     and ulnaris): each tendon crosses both joints, so every actuator acts on both, with
     moment arms that MuJoCo computes from the routing and that change with the pose.

     The forearm is fixed and horizontal along +x, z up (the back of the hand), y towards
     the thumb (radial). Joints: wrist_deviation about +z (positive: radial, towards +y),
     then wrist_flexion about +y (positive: flexion, the palm going down, -z). Each
     tendon runs from the forearm's far end (x = -0.22 m) through a guide site (x = -0.10
     m) to its insertion on the hand 4 mm behind the joints' centre (x = -0.004 m, the
     carpus), 15 mm off both axes: 15 mm of moment arm at each joint in the neutral pose.
     Inserted behind the centre, each tendon's moment arm shrinks as the joint turns
     towards it and grows as it turns away (at full flexion a flexor's is 5 mm, an
     extensor's 13 mm), so co-contraction stiffens the wrist: +0.67 N m/rad on both joints
     at 40 N on all four tendons in the neutral pose, positive over the whole range
     (inserted 25 mm beyond the centre, as before, it was -1.5 N m/rad: no pose held
     under constant tensions). test/test_robot_posture.py pushes it and sees it return.

     Hand: 0.4 kg, centre of mass 70 mm beyond the joints; holding it level takes about
     0.4 * 9.81 * 0.07 = 0.27 N m of extension, 18 N of net extensor tension. Ranges
     +-1.0 rad (flexion) and +-0.35 rad (deviation); joint damping 0.03 N m s/rad (damping
     ratio ~0.36 of the flexion mode at 40 N co-contraction); contacts off, the joint
     limits are the stops. SI units, radians. -->
<mujoco model="wrist">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" gravity="0 0 -9.81" integrator="implicitfast"/>
  <default>
    <geom contype="0" conaffinity="0" rgba=".8 .6 .4 1"/>
    <site size="0.003" rgba=".9 .9 .9 1"/>
    <joint damping="0.03"/>
    <tendon width="0.0015" rgba=".9 .2 .2 1"/>
  </default>
  <worldbody>
    <light pos="0 -1 1" dir="0 1 -1"/>
    <body name="forearm">
      <geom type="capsule" fromto="-0.25 0 0  -0.03 0 0" size="0.025"/>
      <site name="fcr_origin" pos="-0.22 0.015 -0.015"/>
      <site name="fcu_origin" pos="-0.22 -0.015 -0.015"/>
      <site name="ecr_origin" pos="-0.22 0.015 0.015"/>
      <site name="ecu_origin" pos="-0.22 -0.015 0.015"/>
      <site name="fcr_guide" pos="-0.10 0.015 -0.015"/>
      <site name="fcu_guide" pos="-0.10 -0.015 -0.015"/>
      <site name="ecr_guide" pos="-0.10 0.015 0.015"/>
      <site name="ecu_guide" pos="-0.10 -0.015 0.015"/>
      <body name="carpus">
        <joint name="wrist_deviation" type="hinge" axis="0 0 1" range="-0.35 0.35"/>
        <inertial pos="0 0 0" mass="0.02" diaginertia="2e-6 2e-6 2e-6"/>
        <body name="hand">
          <joint name="wrist_flexion" type="hinge" axis="0 1 0" range="-1.0 1.0"/>
          <inertial pos="0.07 0 0" mass="0.4" diaginertia="2e-4 6e-4 6e-4"/>
          <geom type="box" pos="0.07 0 0" size="0.05 0.04 0.012"/>
          <site name="fcr_insertion" pos="-0.004 0.015 -0.015"/>
          <site name="fcu_insertion" pos="-0.004 -0.015 -0.015"/>
          <site name="ecr_insertion" pos="-0.004 0.015 0.015"/>
          <site name="ecu_insertion" pos="-0.004 -0.015 0.015"/>
        </body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <spatial name="fcr">
      <site site="fcr_origin"/>
      <site site="fcr_guide"/>
      <site site="fcr_insertion"/>
    </spatial>
    <spatial name="fcu">
      <site site="fcu_origin"/>
      <site site="fcu_guide"/>
      <site site="fcu_insertion"/>
    </spatial>
    <spatial name="ecr">
      <site site="ecr_origin"/>
      <site site="ecr_guide"/>
      <site site="ecr_insertion"/>
    </spatial>
    <spatial name="ecu">
      <site site="ecu_origin"/>
      <site site="ecu_guide"/>
      <site site="ecu_insertion"/>
    </spatial>
  </tendon>
</mujoco>
