# The dual-arm 6-DOF master device of the seed paper (Chen et al., 2001), Tables 1 and 2,
# read as design.md §1 says: axes (x, z, y, y, x, z), types (R, R, P, R, R, R); the two-number
# vectors of Table 2 read as (0, 0, v). Units: kg, kg m^2, m, rad, N m (N for the prismatic joint).
#
# One correction: Table 1 prints link 2's inertia as (0.05, 0.07, 0.01), which breaks the triangle
# inequality (0.05 + 0.01 < 0.07) that every rigid body obeys, so no link has it and the loader
# refuses it. We read the lost character as Jzz = 0.02 (0.05 + 0.02 = 0.07: the thinnest body the
# numbers allow); see README "The seed's example".
#
# The right arm is the left one mirrored in the device's x-z plane (reflection S = diag(1, -1, 1)):
# revolute axes -S u, prismatic axes S u, vectors S r, inertia S J S, base S xyz. With that choice
# equal joint positions give mirror-image postures and equal torques.
#
# Effort limits are not in the paper: about 2.5x the largest gravity torque over all angles and
# |q3| <= 0.2 m (measured: 33.1 N m, 23.8 N m, 74.6 N); the wrist has no gravity load (its COMs sit on
# the wrist point), so 5 N m, a small motor's size. Friction is off (no data); add per joint:
#   friction: {viscous: 0.01, coulomb: 0.02}
#
# Plausibility limits are ours too (the paper gives no ranges): bounds that no real state of a
# hand-held master reaches, so that a glitch (1e308 from a driver, a wrapped encoder) is refused
# as bad input instead of being turned into full torque. They are not the mechanical stops:
# revolute joints [-pi, pi] rad, |qd| <= 10 rad/s, |qdd| <= 200 rad/s^2; the prismatic joint
# [-0.5, 0.5] m, 2 m/s, 50 m/s^2. The node widens them by its limit_margin (default 5 %).
name: master_arm
gravity: [0.0, 0.0, -9.81]
arms:
  - name: left
    base: {xyz: [0.0, 0.3, 0.0], rpy: [0.0, 0.0, 0.0]}
    links:
      - {joint: left_joint_1, type: revolute,  axis: x, mass: 10.0, inertia: [0.02, 0.01, 0.02],
         r_a: [0.0, 0.0, 0.15], r_e: [0.0, 0.0, 0.13], effort_limit: 80.0,
         position_limits: [-3.14159, 3.14159], velocity_limit: 10.0, acceleration_limit: 200.0}
      - {joint: left_joint_2, type: revolute,  axis: z, mass: 5.0, inertia: [0.05, 0.07, 0.02],
         r_a: [0.0, 0.0, 0.1], r_e: [0.0, 0.0, 0.0], effort_limit: 60.0,
         position_limits: [-3.14159, 3.14159], velocity_limit: 10.0, acceleration_limit: 200.0}
      - {joint: left_joint_3, type: prismatic, axis: y, mass: 5.4, inertia: [0.4, 0.4, 0.011],
         r_a: [0.12, 0.1, 0.0], r_e: [0.0, 0.01, 0.3], effort_limit: 200.0,
         position_limits: [-0.5, 0.5], velocity_limit: 2.0, acceleration_limit: 50.0}
      - {joint: left_joint_4, type: revolute,  axis: y, mass: 1.0, inertia: [0.002, 0.003, 0.001],
         effort_limit: 5.0,
         position_limits: [-3.14159, 3.14159], velocity_limit: 10.0, acceleration_limit: 200.0}
      - {joint: left_joint_5, type: revolute,  axis: x, mass: 0.6, inertia: [0.0006, 0.0006, 0.0002],
         effort_limit: 5.0,
         position_limits: [-3.14159, 3.14159], velocity_limit: 10.0, acceleration_limit: 200.0}
      - {joint: left_joint_6, type: revolute,  axis: z, mass: 0.6, inertia: [0.004, 0.003, 0.0025],
         effort_limit: 5.0,
         position_limits: [-3.14159, 3.14159], velocity_limit: 10.0, acceleration_limit: 200.0}
  - name: right
    base: {xyz: [0.0, -0.3, 0.0], rpy: [0.0, 0.0, 0.0]}
    links:
      - {joint: right_joint_1, type: revolute,  axis: -x, mass: 10.0, inertia: [0.02, 0.01, 0.02],
         r_a: [0.0, 0.0, 0.15], r_e: [0.0, 0.0, 0.13], effort_limit: 80.0,
         position_limits: [-3.14159, 3.14159], velocity_limit: 10.0, acceleration_limit: 200.0}
      - {joint: right_joint_2, type: revolute,  axis: -z, mass: 5.0, inertia: [0.05, 0.07, 0.02],
         r_a: [0.0, 0.0, 0.1], r_e: [0.0, 0.0, 0.0], effort_limit: 60.0,
         position_limits: [-3.14159, 3.14159], velocity_limit: 10.0, acceleration_limit: 200.0}
      - {joint: right_joint_3, type: prismatic, axis: -y, mass: 5.4, inertia: [0.4, 0.4, 0.011],
         r_a: [0.12, -0.1, 0.0], r_e: [0.0, -0.01, 0.3], effort_limit: 200.0,
         position_limits: [-0.5, 0.5], velocity_limit: 2.0, acceleration_limit: 50.0}
      - {joint: right_joint_4, type: revolute,  axis: y, mass: 1.0, inertia: [0.002, 0.003, 0.001],
         effort_limit: 5.0,
         position_limits: [-3.14159, 3.14159], velocity_limit: 10.0, acceleration_limit: 200.0}
      - {joint: right_joint_5, type: revolute,  axis: -x, mass: 0.6, inertia: [0.0006, 0.0006, 0.0002],
         effort_limit: 5.0,
         position_limits: [-3.14159, 3.14159], velocity_limit: 10.0, acceleration_limit: 200.0}
      - {joint: right_joint_6, type: revolute,  axis: -z, mass: 0.6, inertia: [0.004, 0.003, 0.0025],
         effort_limit: 5.0,
         position_limits: [-3.14159, 3.14159], velocity_limit: 10.0, acceleration_limit: 200.0}
