# Teams of mobile manipulators in one workspace (ERRATA E24): each scenario's `robots:` lists
# the robots, each entry merged over the scenario's own robot, limits, start, goal and gains
# (here scenario 1's robot and gains); the workspace, the obstacles and the simulation are
# shared. Run with `lbcs-drake simulate --scenario_file scenarios/teams.yaml --scenario_name
# swap`, or lbcs_drake.run.team.simulate_team. The scenario's own start and goal are
# robot 0's (they are the defaults of every entry, and validated as a robot of their own).
# Units: lengths in feet, angles in degrees, times in seconds.

# Two robots exchange sides through the 16 ft gap between two spheres, each on its own lane
# (y = +3.5 ft eastwards, y = -3.5 ft westwards): they pass each other in the gap.
# Exchanging exact places instead puts both on one line, nose to nose: the pair terms then
# push each robot straight back along its heading, and the car cannot move sideways, so the
# law stalls (a nonholonomic stall, ERRATA E16; measured: both at rest 2.8 ft apart at
# t = 25 s). Even on these lanes the paper's law (every pair term at every distance,
# weighted by G_a + G_b, some 160 each when they meet) holds them nose to nose 3.2 ft apart:
# `barriers: {range: 2.0}` lets the pair terms act only within 2 ft of clearance (ERRATA
# E22), and they pass. `minimum_step_size` holds the steps where the platforms' parallel
# faces make the minimum distance kink (ERRATA E7).
swap:
  start:
    position: [-13.0, 3.5]
    heading_deg: 0.0
  goal:
    pseudo_target: [13.0, 3.5]
    end_effector_target: [17.0, 3.5, 5.0]
  spheres:
    - {center: [0.0, 10.0, 2.0], radius: 2.0}
    - {center: [0.0, -10.0, 2.0], radius: 2.0}
  rods: []
  barriers: {range: 2.0}
  simulation:
    duration: 200.0
    # scenario 1's RK3 at a looser accuracy
    simulator_config: {integration_scheme: runge_kutta3, accuracy: 1.0e-4}
    minimum_step_size: 0.001
  robots:
    - {}
    - start: {position: [13.0, -3.5], heading_deg: 180.0}
      goal: {pseudo_target: [-13.0, -3.5], end_effector_target: [-17.0, -3.5, 5.0]}

# Three robots of scenario 3 place their end-effectors on its shelf (x from 20 to 25 ft at a
# height of 12 ft), side by side: two from the west, north and south of the sphere, one from
# the north-east, across the first one's path. With scenario3_tuned's gains (ζ = 2, δ = 15,
# ERRATA E12) and its accuracy. A robot coming from due west, straight at the sphere, stalls
# in front of it (E12, as scenario 3 does with Table 2's gains). `barriers: {range: 4.0}`: a
# robot far from its goal (G large) would otherwise push the others, 25 ft away, off their
# targets (measured: end-effectors held 0.18–0.25 ft from their targets, above the 0.1 ft
# tolerance), for each pair term is weighted by G_a + G_b.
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
  gains: {convergence: 15.0, angle_restoring: 5.0, velocity_limits: 0.1, joint_limits: 0.1,
          sphere_avoidance: 2.0, rod_avoidance: 0.1, arm_workspace: 0.1,
          platform_workspace: 0.1, end_effector_attraction: 0.1}
  barriers: {range: 4.0}
  simulation:
    duration: 300.0
    simulator_config: {integration_scheme: runge_kutta3, accuracy: 1.0e-6}
  robots:
    - {}
    - start: {position: [-15.0, -15.0]}
      goal: {pseudo_target: [15.0, -10.0], end_effector_target: [22.0, -15.0, 12.0]}
    - start: {position: [8.0, 20.0], heading_deg: -90.0}
      goal: {pseudo_target: [15.0, 0.0], end_effector_target: [22.0, 0.0, 12.0]}

# Four robots start at the corners of a 24 ft square, each facing the opposite corner, and
# cross it to there.
# - Alike, they meet at the centre at once and lock in a pinwheel, each robot's way blocked by
#   its right-hand neighbour (nonholonomic stalls, ERRATA E16, in a symmetric team; measured:
#   at the time limit of 150 s all four 21-24 ft from their pseudo-targets, 1.9 ft apart).
#   Arms held forward reach into the crossing 4 ft ahead of each platform, so two robots
#   10 ft from the centre already push each other.
# - Here, an order of passage: the robots' top speeds differ (5, 3, 1.8, 1 ft/s), so they
#   reach the centre one after another, and each carries its arm backwards (base angle 180°)
#   with its end-effector target behind its pseudo-target.
# - With the paper's L all four cross (every platform within 0.45 ft of its pseudo-target at
#   t = 65 s), and then the last to arrive ends the run `constraint_violated`: a joint speed a
#   hair over its limit. At its goal its own G, which weighs its speed barriers, has faded
#   (E13), while the pair terms, weighed by G_a + G_b, still move its arm. Step rejection
#   (E21) does not help: steps down to 5e-11 s still cross. `barriers: {speed_floor: 1.0}`
#   (E25) keeps every robot's speed barriers at a weight of at least 1, and every corner is
#   bounded (E5: otherwise a robot pushed towards a wall leaves D by a corner L does not
#   bound). Measured: every robot converged at t = 76.7 s, the robots never closer than
#   1.03 ft.
crossing:
  start:
    position: [-12.0, -12.0]
    heading_deg: 45.0
    base_angle_deg: 180.0
  goal:
    pseudo_target: [12.0, 12.0]
    end_effector_target: [9.0, 9.0, 5.0]
  rods: []
  simulation:
    duration: 150.0
    simulator_config: {integration_scheme: runge_kutta3, accuracy: 1.0e-4}
    minimum_step_size: 0.001
  barriers: {range: 2.0, speed_floor: 1.0}
  workspace: {bound_all_corners: true}
  robots:
    - {}
    - start: {position: [12.0, -12.0], heading_deg: 135.0}
      goal: {pseudo_target: [-12.0, 12.0], end_effector_target: [-9.0, 9.0, 5.0]}
      limits: {max_speed: 3.0}
    - start: {position: [12.0, 12.0], heading_deg: -135.0}
      goal: {pseudo_target: [-12.0, -12.0], end_effector_target: [-9.0, -9.0, 5.0]}
      limits: {max_speed: 1.8}
    - start: {position: [-12.0, 12.0], heading_deg: -45.0}
      goal: {pseudo_target: [12.0, -12.0], end_effector_target: [9.0, -9.0, 5.0]}
      limits: {max_speed: 1.0}
