<!-- An elbow driven by an antagonistic pair of tendons: biceps (flexor) and triceps
     (extensor), the actuator names of config/two_actuators.yaml and config/elbow.yaml.

     The upper arm is fixed and vertical; the forearm turns about the elbow's hinge (axis
     -y, so a positive angle raises the hand), angle 0 with the forearm horizontal. Both
     tendons come down the upper arm and wrap a pulley of radius 20 mm fixed to the
     forearm on the elbow's axis, on opposite sides: while wrapped, each has a moment arm
     of exactly 20 mm, whatever the angle (tendon_actuator_sim/robot.py does not assume
     this; the tests of doc/robot.md check it against the model's own Jacobian).

     Forearm and hand: 1.0 kg, centre of mass 150 mm from the axis, inertia about the axis
     0.03 kg m^2 (a 0.3 m rod's 0.0075 about its centre plus m l^2). Holding it horizontal
     takes m g l = 1.471 N m, a tension difference of 73.6 N. Joint range +-1.2 rad,
     viscous joint damping 0.05 N m s/rad. Contacts are off: the joint limit is the stop.
     Units SI, angles in radians. -->
<mujoco model="elbow">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" gravity="0 0 -9.81" integrator="implicitfast"/>
  <default>
    <geom contype="0" conaffinity="0" rgba=".8 .6 .4 1"/>
    <site size="0.004" rgba=".9 .9 .9 1"/>
    <tendon width="0.002" rgba=".9 .2 .2 1"/>
  </default>
  <worldbody>
    <light pos="0 -1 1" dir="0 1 -1"/>
    <body name="upper_arm">
      <geom type="capsule" fromto="0 0 0.30  0 0 0.03" size="0.025"/>
      <site name="biceps_origin" pos="0.012 0 0.28"/>
      <site name="triceps_origin" pos="-0.012 0 0.28"/>
      <site name="biceps_side" pos="0.03 0 -0.03"/>
      <site name="triceps_side" pos="-0.03 0 -0.03"/>
      <body name="forearm">
        <joint name="elbow" type="hinge" axis="0 -1 0" range="-1.2 1.2" damping="0.05"/>
        <inertial pos="0.15 0 0" mass="1.0" diaginertia="0.0075 0.0075 0.0005"/>
        <geom name="pulley" type="cylinder" fromto="0 -0.01 0  0 0.01 0" size="0.02"
              rgba=".3 .9 .3 .5"/>
        <geom type="capsule" fromto="0.03 0 0  0.30 0 0" size="0.02"/>
        <site name="biceps_insertion" pos="-0.025 0 -0.021"/>
        <site name="triceps_insertion" pos="0.025 0 -0.021"/>
      </body>
    </body>
  </worldbody>
  <tendon>
    <spatial name="biceps">
      <site site="biceps_origin"/>
      <geom geom="pulley" sidesite="biceps_side"/>
      <site site="biceps_insertion"/>
    </spatial>
    <spatial name="triceps">
      <site site="triceps_origin"/>
      <geom geom="pulley" sidesite="triceps_side"/>
      <site site="triceps_insertion"/>
    </spatial>
  </tendon>
</mujoco>
