# Teams of mobile manipulators in one workspace (ERRATA E24): each scenario's `robots:` lists
# the robots, each entry merged over the scenario's own robot, limits, start, goal and gains
# (here scenario 1's robot and gains); the workspace, the obstacles and the simulation are
# shared. Run with lbcs_drake.run.team.simulate_team. The scenario's own start and goal are
# robot 0's (they are the defaults of every entry, and validated as a robot of their own).
# Units: lengths in feet, angles in degrees, times in seconds.

# Two robots exchange places through the 12 ft gap between two spheres.
# Not yet run to its end: the platforms meet face to face, parallel, where (most likely) the
# minimum distance has its kink (ERRATA E7); the error-controlled integrator crawls (3.6 s of the run
# in 14 minutes, 25 000 steps, the robots 3.5 ft apart); simulate_team has no minimum step yet.
swap:
  start:
    position: [-13.0, 1.5]
    heading_deg: 0.0
  goal:
    pseudo_target: [13.0, -1.5]
    end_effector_target: [17.0, -1.5, 5.0]
  spheres:
    - {center: [0.0, 8.0, 2.0], radius: 2.0}
    - {center: [0.0, -8.0, 2.0], radius: 2.0}
  rods: []
  simulation:
    duration: 200.0
    # a team's law is evaluated in NumPy (some 5 ms for two robots): scenario 1's RK3 at a
    # looser accuracy
    simulator_config: {integration_scheme: runge_kutta3, accuracy: 1.0e-4}
  robots:
    - {}
    - start: {position: [13.0, -1.5], heading_deg: 180.0}
      goal: {pseudo_target: [-13.0, 1.5], end_effector_target: [-17.0, 1.5, 5.0]}

# Three robots of scenario 3 place their end-effectors on its shelf (x from 20 to 25 ft at a
# height of 12 ft), side by side, coming from three sides of the sphere.
shelf:
  robot: {link_lengths: [5.0, 5.0, 5.0, 5.0]}
  start:
    position: [-15.0, 15.0]
    link_angles_deg: [72.0, -72.0, 72.0, -72.0]
  goal:
    pseudo_target: [15.0, 10.0]
    end_effector_target: [22.0, 15.0, 12.0]
  workspace: {half_length: 25.0, half_width: 25.0, height: 25.0}
  spheres:
    - {center: [0.0, 0.0, 1.0], radius: 2.0}
  rods:
    - {start: [25.0, 25.0, 12.0], end: [25.0, -25.0, 12.0], radius: 0.1}  # back
    - {start: [20.0, 25.0, 12.0], end: [20.0, -25.0, 12.0], radius: 0.1}  # front
    - {start: [20.0, 25.0, 12.0], end: [25.0, 25.0, 12.0], radius: 0.1}   # end, y = 25
    - {start: [20.0, -25.0, 12.0], end: [25.0, -25.0, 12.0], radius: 0.1}  # end, y = -25
  gains: {velocity_limits: 0.1, joint_limits: 0.1, rod_avoidance: 0.1}
  simulation:
    duration: 300.0
    simulator_config: {integration_scheme: runge_kutta3, accuracy: 1.0e-4}
  robots:
    - {}
    - start: {position: [-15.0, -15.0]}
      goal: {pseudo_target: [15.0, -10.0], end_effector_target: [22.0, -15.0, 12.0]}
    - start: {position: [-20.0, 0.0]}
      goal: {pseudo_target: [14.0, 0.0], end_effector_target: [22.0, 0.0, 12.0]}

# Four robots start at the corners of a 24 ft square, each facing the opposite corner, and
# cross it to there.
crossing:
  start:
    position: [-12.0, -12.0]
    heading_deg: 45.0
  goal:
    pseudo_target: [12.0, 12.0]
    end_effector_target: [15.0, 15.0, 5.0]
  rods: []
  simulation:
    duration: 300.0
    simulator_config: {integration_scheme: runge_kutta3, accuracy: 1.0e-4}
  robots:
    - {}
    - start: {position: [12.0, -12.0], heading_deg: 135.0}
      goal: {pseudo_target: [-12.0, 12.0], end_effector_target: [-15.0, 15.0, 5.0]}
    - start: {position: [12.0, 12.0], heading_deg: -135.0}
      goal: {pseudo_target: [-12.0, -12.0], end_effector_target: [-15.0, -15.0, 5.0]}
    - start: {position: [-12.0, 12.0], heading_deg: -45.0}
      goal: {pseudo_target: [12.0, -12.0], end_effector_target: [15.0, -15.0, 5.0]}
