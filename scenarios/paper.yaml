# The scenarios of section 7 of Prasad, Sharma, Vanualailai & Kumar (Int. J. Control, 2021),
# "Motion control of an articulated mobile manipulator in 3D using the Lyapunov-based control
# scheme", with the decisions of docs/errata.md (E4, E8-E12, E16).
#
# This file documents the format: every key is written out. A scenario file maps a scenario
# name to a scenario; a scenario may leave keys out (the defaults of lbcs_drake/config.py,
# which are scenario 1's values, fill them in) but an unknown key is an error.
# Units: lengths in feet, angles in degrees (converted to radians inside), times in seconds.
# Gains are one value per family, applied to every index (ERRATA E4).
# Write floats with a dot (1.0e-6): YAML 1.1 reads 1e-6 as a string.
# Top-level names that start with "_" are ignored by Drake's loader.

# Scenario 1 (section 7.1, Figures 3-6): two links, one vertical rod.
scenario1:
  preset: none                # none | cluttered: the keys a preset sets, under these
  robot:
    axle_distance: 5.0          # ℓ0 [ft]
    axle_length: 4.3            # w [ft]
    safety_margin: 1.0          # ε [ft]
    base_height: 1.0            # a, height of the arm's anchor [ft]
    link_lengths: [6.0, 6.0]    # ℓ1, ℓ2 [ft]
  limits:
    max_speed: 5.0              # v_max [ft/s]
    max_steering_angle_deg: 70.0  # φ_max [deg]
    max_joint_speed: 1.0        # u_max [rad/s]
  start:
    position: [-15.0, 10.0]     # x0(0) [ft]
    heading_deg: 0.0            # ϑ(0) [deg]
    base_angle_deg: 0.0         # θ0(0) [deg]
    link_angles_deg: [90.0, -45.0]  # θ1(0) = π/2, θ2(0) = −π/4 [deg]
  goal:
    pseudo_target: [10.0, -10.0]         # e0 [ft]
    end_effector_target: [15.0, -10.0, 8.8]  # ea [ft]
    switch_distance: 1.0        # c [ft]
  two_step: latched             # exact | gain_scheduled | latched (ERRATA E11)
  workspace:
    half_length: 20.0           # η1 [ft]
    half_width: 20.0            # η2 [ft]
    height: 10.0                # η3 [ft]
    bound_all_corners: false    # bound only the two printed corners (ERRATA E5)
  spheres: []
  rods:
    # (0, 3, 0)-(0, 3, 4), cross-sectional diameter 4 (ERRATA E8).
    - {start: [0.0, 3.0, 0.0], end: [0.0, 3.0, 4.0], radius: 2.0}
  gains:
    convergence: 10.0           # δ
    angle_restoring: 5.0        # κ
    velocity_limits: 0.01       # α
    joint_limits: 0.01          # β
    sphere_avoidance: 0.5       # ζ (no spheres here)
    rod_avoidance: 0.5          # ξ
    arm_workspace: 0.1          # ς
    platform_workspace: 0.1     # μ
    end_effector_attraction: 0.1  # h, phase-2 weight of `latched` (ERRATA E11)
  simulation:
    duration: 500.0             # [s]
    convergence_tolerance: 0.1  # [ft]
    stall_time: 20.0            # at rest away from the goal this long is a stall (E12) [s]
    log_period: 0.1             # [s]
    barrier_ratchet: 0.0        # r: cut a step where a barrier's margin falls to r × its mark; 0: off
    minimum_step_size: 0.0      # shortest step where no barrier can be reached in it (E7); 0: none [s]
    reject_crossing_steps: false  # redo a step that ends across a bounded barrier (E21)
    simulator_config:           # Drake's SimulatorConfig
      integration_scheme: runge_kutta3
      max_step_size: 0.1        # [s]
      accuracy: 1.0e-6
      use_error_control: true
      start_time: 0.0           # [s]
      target_realtime_rate: 0.0  # 0: as fast as possible
      publish_every_time_step: false
  controller: lbcs              # lbcs | cbf_qp, the CBF-QP baseline (lbcs_drake.systems.cbf_qp)
  cbf_qp:                       # the CBF-QP baseline's gains (with controller: cbf_qp)
    platform_gain: 1.0
    speed_gain: 2.0
    arm_gain: 1.0
    joint_speed_gain: 4.0
    damping: 0.5
    cruise_fraction: 0.8
    end_effector_speed: 2.0
    alpha1: 0.5
    alpha2: 1.0
    alpha_speed: 2.0
    safety_margin: 0.1
    joint_margin_deg: 1.0
    limit_fraction: 0.98
    weight_speed: 10.0            # braking costs more than turning or bending (tuned)
    weight_turn: 0.1
    weight_joint: 1.0
    max_platform_acceleration: 0.0
    max_angular_acceleration: 0.0
    brake_gain: 2.0
    solver: dense
  escape:                       # the hybrid escape from nonholonomic stalls (ERRATA E16)
    mode: none                  # none | landmark
    stall_time: 5.0             # no 0.1 % fall of L this long at rest starts an escape [s]
    check_period: 0.5           # period of the controller's progress check [s]
    distance: 4.0               # landmark ring radius: candidates at 1, 1.5, 2 × [ft]
    margin: 0.5                 # clearance of a landmark pose from every barrier [ft]
    arrival_radius: 0.5         # within this of the landmark the escape ends [ft]
    max_duration: 20.0          # the longest escape [s]
    max_escapes: 5              # escapes per run at most
    park_in_niche: false        # parking may keep only the stall's own room
    max_per_leg: 0              # escapes per leg of a route while it can plan again; 0: no limit
    critical_points: false      # a stall at a critical point of L is escaped too (E32)
  damping:                      # the damping boost for energetic starts (ERRATA E20)
    boost: 1.0                  # factor on δ while L is energetic; 1: off
    enter_drain_time: 10.0      # boost when L / D_max exceeds this [s]
    leave_drain_time: 2.0       # back to δ when L / D_max falls to this [s]
    check_period: 0.5           # period of the controller's check [s]
  barriers:                     # obstacles that act only near the robot (ERRATA E22)
    range: 0.0                  # clearance beyond which an obstacle's terms vanish; 0: the paper's L [ft]
    speed_floor: 0.0            # the speed barriers weigh G + this, never fading (E25); 0: the paper's L [-]
  route:                        # a route through free space (ERRATA E23)
    mode: none                  # none | plan
    waypoint_radius: 2.0        # within this of a waypoint the next takes over [ft]
    max_leg: 8.0                # the longest straight leg between waypoints [ft]
    resolution: 0.25            # the planning grid's cell [ft]
    replans: 3                  # plans again when the escape gives up, at most this often
    check_period: 0.5           # period of the check for an escape that gave up [s]
    switch_speed: 1.0           # the next waypoint waits for every speed <= this x its limit; 1: at once
    planner: grid               # grid: the platform centre's way; poses: its poses, heading and length (E26)
    replanner: grid             # the planner of the plans made again when the escape gives up
    anchor_margin: false        # a way with the margin keeps it for the arm's anchor too (E28)
    replan_legs: false          # a plan made again is cut into legs even where its way is straight (E30)
    avoid_stalled: false        # a plan made again keeps off the waypoints the route stalled on (E31)
    replan_goal_tolerance: 1.0  # a plan made again over poses ends this near e0 [ft] (E33)

# Scenario 2 (section 7.2, Table 1, Figures 7-10): two links, a low bar of three rods.
scenario2:
  preset: none                # none | cluttered: the keys a preset sets, under these
  robot:
    axle_distance: 5.0
    axle_length: 4.3
    safety_margin: 1.0
    base_height: 1.0
    link_lengths: [5.0, 5.0]
  limits:                       # not restated by Table 1: scenario 1's (ERRATA E9)
    max_speed: 5.0
    max_steering_angle_deg: 70.0
    max_joint_speed: 1.0
  start:
    position: [-15.0, 10.0]
    heading_deg: 0.0
    base_angle_deg: 0.0
    link_angles_deg: [90.0, -45.0]  # π/2, −π/4
  goal:
    pseudo_target: [15.0, -15.0]
    end_effector_target: [18.0, -18.0, 8.8]
    switch_distance: 1.0        # c, not restated: scenario 1's (ERRATA E9)
  two_step: latched
  workspace:
    half_length: 20.0
    half_width: 20.0
    height: 10.0
    bound_all_corners: false
  spheres: []
  rods:                         # no radius given: r = 2 as in scenario 1 (ERRATA E8)
    - {start: [2.0, -8.0, 0.0], end: [2.0, -8.0, 4.0], radius: 2.0}   # rod 1, a post
    - {start: [2.0, 10.0, 0.0], end: [2.0, 10.0, 4.0], radius: 2.0}   # rod 2, a post
    - {start: [2.0, -8.0, 4.0], end: [2.0, 10.0, 4.0], radius: 2.0}   # rod 3, the bar
  gains:
    convergence: 10.0
    angle_restoring: 5.0        # κ, not restated: scenario 1's (ERRATA E9)
    velocity_limits: 0.1
    joint_limits: 0.1
    sphere_avoidance: 0.5       # unused (no spheres)
    rod_avoidance: 0.5
    arm_workspace: 0.1
    platform_workspace: 0.1
    end_effector_attraction: 0.1
  simulation:
    duration: 500.0
    convergence_tolerance: 0.1
    stall_time: 20.0
    log_period: 0.1
    barrier_ratchet: 0.0
    minimum_step_size: 0.0
    reject_crossing_steps: false
    simulator_config:
      integration_scheme: runge_kutta3
      max_step_size: 0.1
      accuracy: 1.0e-6
      use_error_control: true
      start_time: 0.0
      target_realtime_rate: 0.0
      publish_every_time_step: false
  controller: lbcs              # lbcs | cbf_qp, the CBF-QP baseline (lbcs_drake.systems.cbf_qp)
  cbf_qp:                       # the CBF-QP baseline's gains (with controller: cbf_qp)
    platform_gain: 1.0
    speed_gain: 2.0
    arm_gain: 1.0
    joint_speed_gain: 4.0
    damping: 0.5
    cruise_fraction: 0.8
    end_effector_speed: 2.0
    alpha1: 0.5
    alpha2: 1.0
    alpha_speed: 2.0
    safety_margin: 0.1
    joint_margin_deg: 1.0
    limit_fraction: 0.98
    weight_speed: 10.0            # braking costs more than turning or bending (tuned)
    weight_turn: 0.1
    weight_joint: 1.0
    max_platform_acceleration: 0.0
    max_angular_acceleration: 0.0
    brake_gain: 2.0
    solver: dense
  escape:
    mode: none
    stall_time: 5.0
    check_period: 0.5
    distance: 4.0
    margin: 0.5
    arrival_radius: 0.5
    max_duration: 20.0
    max_escapes: 5
    park_in_niche: false
    max_per_leg: 0
    critical_points: false
  damping:
    boost: 1.0
    enter_drain_time: 10.0
    leave_drain_time: 2.0
    check_period: 0.5
  barriers:                     # obstacles that act only near the robot (ERRATA E22)
    range: 0.0                  # clearance beyond which an obstacle's terms vanish; 0: the paper's L [ft]
    speed_floor: 0.0            # the speed barriers weigh G + this, never fading (E25); 0: the paper's L [-]
  route:                        # a route through free space (ERRATA E23)
    mode: none                  # none | plan
    waypoint_radius: 2.0        # within this of a waypoint the next takes over [ft]
    max_leg: 8.0                # the longest straight leg between waypoints [ft]
    resolution: 0.25            # the planning grid's cell [ft]
    replans: 3                  # plans again when the escape gives up, at most this often
    check_period: 0.5           # period of the check for an escape that gave up [s]
    switch_speed: 1.0           # the next waypoint waits for every speed <= this x its limit; 1: at once
    planner: grid               # grid: the platform centre's way; poses: its poses, heading and length (E26)
    replanner: grid             # the planner of the plans made again when the escape gives up
    anchor_margin: false        # a way with the margin keeps it for the arm's anchor too (E28)
    replan_legs: false          # a plan made again is cut into legs even where its way is straight (E30)
    avoid_stalled: false        # a plan made again keeps off the waypoints the route stalled on (E31)
    replan_goal_tolerance: 1.0  # a plan made again over poses ends this near e0 [ft] (E33)

# Scenario 3 (section 7.3, Table 2, Figures 11-13): four links, a sphere, a shelf.
scenario3:
  preset: none                # none | cluttered: the keys a preset sets, under these
  robot:
    axle_distance: 5.0
    axle_length: 4.3
    safety_margin: 1.0
    base_height: 1.0
    link_lengths: [5.0, 5.0, 5.0, 5.0]
  limits:                       # not restated by Table 2: scenario 1's (ERRATA E9)
    max_speed: 5.0
    max_steering_angle_deg: 70.0
    max_joint_speed: 1.0
  start:
    position: [-15.0, 15.0]
    heading_deg: 0.0
    base_angle_deg: 0.0
    link_angles_deg: [72.0, -72.0, 72.0, -72.0]  # ±2π/5
  goal:
    pseudo_target: [15.0, -10.0]
    end_effector_target: [22.0, -15.0, 12.0]  # just above the shelf
    switch_distance: 1.0        # c, not restated: scenario 1's (ERRATA E9)
  two_step: latched
  workspace:                    # Table 2's (20, 20, 10) excludes the target (ERRATA E10)
    half_length: 25.0
    half_width: 25.0
    height: 25.0
    bound_all_corners: false
  spheres:
    - {center: [0.0, 0.0, 1.0], radius: 2.0}
  rods:
    # The shelf "(25, 25, 12)-(25, -25, 12), width 5": a horizontal frame of four thin
    # rods at z = 12 (ERRATA E10).
    - {start: [25.0, 25.0, 12.0], end: [25.0, -25.0, 12.0], radius: 0.1}  # back
    - {start: [20.0, 25.0, 12.0], end: [20.0, -25.0, 12.0], radius: 0.1}  # front
    - {start: [20.0, 25.0, 12.0], end: [25.0, 25.0, 12.0], radius: 0.1}   # end, y = 25
    - {start: [20.0, -25.0, 12.0], end: [25.0, -25.0, 12.0], radius: 0.1}  # end, y = -25
  gains:
    convergence: 10.0
    angle_restoring: 5.0        # κ, not restated: scenario 1's (ERRATA E9)
    velocity_limits: 0.1
    joint_limits: 0.1
    sphere_avoidance: 0.5
    rod_avoidance: 0.1
    arm_workspace: 0.1
    platform_workspace: 0.1
    end_effector_attraction: 0.1
  simulation:
    duration: 500.0
    convergence_tolerance: 0.1
    stall_time: 20.0
    log_period: 0.1
    barrier_ratchet: 0.0
    minimum_step_size: 0.0
    reject_crossing_steps: false
    simulator_config:
      integration_scheme: runge_kutta3
      max_step_size: 0.1
      accuracy: 1.0e-6
      use_error_control: true
      start_time: 0.0
      target_realtime_rate: 0.0
      publish_every_time_step: false
  controller: lbcs              # lbcs | cbf_qp, the CBF-QP baseline (lbcs_drake.systems.cbf_qp)
  cbf_qp:                       # the CBF-QP baseline's gains (with controller: cbf_qp)
    platform_gain: 1.0
    speed_gain: 2.0
    arm_gain: 1.0
    joint_speed_gain: 4.0
    damping: 0.5
    cruise_fraction: 0.8
    end_effector_speed: 2.0
    alpha1: 0.5
    alpha2: 1.0
    alpha_speed: 2.0
    safety_margin: 0.1
    joint_margin_deg: 1.0
    limit_fraction: 0.98
    weight_speed: 10.0            # braking costs more than turning or bending (tuned)
    weight_turn: 0.1
    weight_joint: 1.0
    max_platform_acceleration: 0.0
    max_angular_acceleration: 0.0
    brake_gain: 2.0
    solver: dense
  escape:
    mode: none
    stall_time: 5.0
    check_period: 0.5
    distance: 4.0
    margin: 0.5
    arrival_radius: 0.5
    max_duration: 20.0
    max_escapes: 5
    park_in_niche: false
    max_per_leg: 0
    critical_points: false
  damping:
    boost: 1.0
    enter_drain_time: 10.0
    leave_drain_time: 2.0
    check_period: 0.5
  barriers:                     # obstacles that act only near the robot (ERRATA E22)
    range: 0.0                  # clearance beyond which an obstacle's terms vanish; 0: the paper's L [ft]
    speed_floor: 0.0            # the speed barriers weigh G + this, never fading (E25); 0: the paper's L [-]
  route:                        # a route through free space (ERRATA E23)
    mode: none                  # none | plan
    waypoint_radius: 2.0        # within this of a waypoint the next takes over [ft]
    max_leg: 8.0                # the longest straight leg between waypoints [ft]
    resolution: 0.25            # the planning grid's cell [ft]
    replans: 3                  # plans again when the escape gives up, at most this often
    check_period: 0.5           # period of the check for an escape that gave up [s]
    switch_speed: 1.0           # the next waypoint waits for every speed <= this x its limit; 1: at once
    planner: grid               # grid: the platform centre's way; poses: its poses, heading and length (E26)
    replanner: grid             # the planner of the plans made again when the escape gives up
    anchor_margin: false        # a way with the margin keeps it for the arm's anchor too (E28)
    replan_legs: false          # a plan made again is cut into legs even where its way is straight (E30)
    avoid_stalled: false        # a plan made again keeps off the waypoints the route stalled on (E31)
    replan_goal_tolerance: 1.0  # a plan made again over poses ends this near e0 [ft] (E33)

# Scenario 3 with two gains changed: with Table 2's gains the platform stalls in front of
# the sphere, a real local minimum of L (ERRATA E12). Identical to scenario3 otherwise.
scenario3_tuned:
  preset: none                # none | cluttered: the keys a preset sets, under these
  robot:
    axle_distance: 5.0
    axle_length: 4.3
    safety_margin: 1.0
    base_height: 1.0
    link_lengths: [5.0, 5.0, 5.0, 5.0]
  limits:
    max_speed: 5.0
    max_steering_angle_deg: 70.0
    max_joint_speed: 1.0
  start:
    position: [-15.0, 15.0]
    heading_deg: 0.0
    base_angle_deg: 0.0
    link_angles_deg: [72.0, -72.0, 72.0, -72.0]
  goal:
    pseudo_target: [15.0, -10.0]
    end_effector_target: [22.0, -15.0, 12.0]
    switch_distance: 1.0
  two_step: latched
  workspace:
    half_length: 25.0
    half_width: 25.0
    height: 25.0
    bound_all_corners: false
  spheres:
    - {center: [0.0, 0.0, 1.0], radius: 2.0}
  rods:
    - {start: [25.0, 25.0, 12.0], end: [25.0, -25.0, 12.0], radius: 0.1}
    - {start: [20.0, 25.0, 12.0], end: [20.0, -25.0, 12.0], radius: 0.1}
    - {start: [20.0, 25.0, 12.0], end: [25.0, 25.0, 12.0], radius: 0.1}
    - {start: [20.0, -25.0, 12.0], end: [25.0, -25.0, 12.0], radius: 0.1}
  gains:
    convergence: 15.0           # Table 2: 10 (tuned, ERRATA E12)
    angle_restoring: 5.0
    velocity_limits: 0.1
    joint_limits: 0.1
    sphere_avoidance: 2.0       # Table 2: 0.5 (tuned, ERRATA E12)
    rod_avoidance: 0.1
    arm_workspace: 0.1
    platform_workspace: 0.1
    end_effector_attraction: 0.1
  simulation:
    duration: 500.0
    convergence_tolerance: 0.1
    stall_time: 20.0
    log_period: 0.1
    barrier_ratchet: 0.0
    minimum_step_size: 0.0
    reject_crossing_steps: false
    simulator_config:
      integration_scheme: runge_kutta3
      max_step_size: 0.1
      accuracy: 1.0e-6
      use_error_control: true
      start_time: 0.0
      target_realtime_rate: 0.0
      publish_every_time_step: false
  controller: lbcs              # lbcs | cbf_qp, the CBF-QP baseline (lbcs_drake.systems.cbf_qp)
  cbf_qp:                       # the CBF-QP baseline's gains (with controller: cbf_qp)
    platform_gain: 1.0
    speed_gain: 2.0
    arm_gain: 1.0
    joint_speed_gain: 4.0
    damping: 0.5
    cruise_fraction: 0.8
    end_effector_speed: 2.0
    alpha1: 0.5
    alpha2: 1.0
    alpha_speed: 2.0
    safety_margin: 0.1
    joint_margin_deg: 1.0
    limit_fraction: 0.98
    weight_speed: 10.0            # braking costs more than turning or bending (tuned)
    weight_turn: 0.1
    weight_joint: 1.0
    max_platform_acceleration: 0.0
    max_angular_acceleration: 0.0
    brake_gain: 2.0
    solver: dense
  escape:
    mode: none
    stall_time: 5.0
    check_period: 0.5
    distance: 4.0
    margin: 0.5
    arrival_radius: 0.5
    max_duration: 20.0
    max_escapes: 5
    park_in_niche: false
    max_per_leg: 0
    critical_points: false
  damping:
    boost: 1.0
    enter_drain_time: 10.0
    leave_drain_time: 2.0
    check_period: 0.5
  barriers:                     # obstacles that act only near the robot (ERRATA E22)
    range: 0.0                  # clearance beyond which an obstacle's terms vanish; 0: the paper's L [ft]
    speed_floor: 0.0            # the speed barriers weigh G + this, never fading (E25); 0: the paper's L [-]
  route:                        # a route through free space (ERRATA E23)
    mode: none                  # none | plan
    waypoint_radius: 2.0        # within this of a waypoint the next takes over [ft]
    max_leg: 8.0                # the longest straight leg between waypoints [ft]
    resolution: 0.25            # the planning grid's cell [ft]
    replans: 3                  # plans again when the escape gives up, at most this often
    check_period: 0.5           # period of the check for an escape that gave up [s]
    switch_speed: 1.0           # the next waypoint waits for every speed <= this x its limit; 1: at once
    planner: grid               # grid: the platform centre's way; poses: its poses, heading and length (E26)
    replanner: grid             # the planner of the plans made again when the escape gives up
    anchor_margin: false        # a way with the margin keeps it for the arm's anchor too (E28)
    replan_legs: false          # a plan made again is cut into legs even where its way is straight (E30)
    avoid_stalled: false        # a plan made again keeps off the waypoints the route stalled on (E31)
    replan_goal_tolerance: 1.0  # a plan made again over poses ends this near e0 [ft] (E33)

# Scenario 3 with Table 2's gains and the escape on: where law (13) alone stalls in front
# of the sphere (ERRATA E12, E16), the escape manoeuvres round it. Identical to scenario3
# otherwise.
scenario3_escape:
  preset: none                # none | cluttered: the keys a preset sets, under these
  robot:
    axle_distance: 5.0
    axle_length: 4.3
    safety_margin: 1.0
    base_height: 1.0
    link_lengths: [5.0, 5.0, 5.0, 5.0]
  limits:                       # not restated by Table 2: scenario 1's (ERRATA E9)
    max_speed: 5.0
    max_steering_angle_deg: 70.0
    max_joint_speed: 1.0
  start:
    position: [-15.0, 15.0]
    heading_deg: 0.0
    base_angle_deg: 0.0
    link_angles_deg: [72.0, -72.0, 72.0, -72.0]  # ±2π/5
  goal:
    pseudo_target: [15.0, -10.0]
    end_effector_target: [22.0, -15.0, 12.0]  # just above the shelf
    switch_distance: 1.0        # c, not restated: scenario 1's (ERRATA E9)
  two_step: latched
  workspace:                    # Table 2's (20, 20, 10) excludes the target (ERRATA E10)
    half_length: 25.0
    half_width: 25.0
    height: 25.0
    bound_all_corners: false
  spheres:
    - {center: [0.0, 0.0, 1.0], radius: 2.0}
  rods:
    # The shelf "(25, 25, 12)-(25, -25, 12), width 5": a horizontal frame of four thin
    # rods at z = 12 (ERRATA E10).
    - {start: [25.0, 25.0, 12.0], end: [25.0, -25.0, 12.0], radius: 0.1}  # back
    - {start: [20.0, 25.0, 12.0], end: [20.0, -25.0, 12.0], radius: 0.1}  # front
    - {start: [20.0, 25.0, 12.0], end: [25.0, 25.0, 12.0], radius: 0.1}   # end, y = 25
    - {start: [20.0, -25.0, 12.0], end: [25.0, -25.0, 12.0], radius: 0.1}  # end, y = -25
  gains:
    convergence: 10.0
    angle_restoring: 5.0        # κ, not restated: scenario 1's (ERRATA E9)
    velocity_limits: 0.1
    joint_limits: 0.1
    sphere_avoidance: 0.5
    rod_avoidance: 0.1
    arm_workspace: 0.1
    platform_workspace: 0.1
    end_effector_attraction: 0.1
  simulation:
    duration: 500.0
    convergence_tolerance: 0.1
    stall_time: 20.0
    log_period: 0.1
    barrier_ratchet: 0.0
    minimum_step_size: 0.0
    reject_crossing_steps: false
    simulator_config:
      integration_scheme: runge_kutta3
      max_step_size: 0.1
      accuracy: 1.0e-6
      use_error_control: true
      start_time: 0.0
      target_realtime_rate: 0.0
      publish_every_time_step: false
  controller: lbcs              # lbcs | cbf_qp, the CBF-QP baseline (lbcs_drake.systems.cbf_qp)
  cbf_qp:                       # the CBF-QP baseline's gains (with controller: cbf_qp)
    platform_gain: 1.0
    speed_gain: 2.0
    arm_gain: 1.0
    joint_speed_gain: 4.0
    damping: 0.5
    cruise_fraction: 0.8
    end_effector_speed: 2.0
    alpha1: 0.5
    alpha2: 1.0
    alpha_speed: 2.0
    safety_margin: 0.1
    joint_margin_deg: 1.0
    limit_fraction: 0.98
    weight_speed: 10.0            # braking costs more than turning or bending (tuned)
    weight_turn: 0.1
    weight_joint: 1.0
    max_platform_acceleration: 0.0
    max_angular_acceleration: 0.0
    brake_gain: 2.0
    solver: dense
  escape:
    mode: landmark
    stall_time: 5.0
    check_period: 0.5
    distance: 4.0
    margin: 0.5
    arrival_radius: 0.5
    max_duration: 20.0
    max_escapes: 5
    park_in_niche: false
    max_per_leg: 0
    critical_points: false
  damping:
    boost: 1.0
    enter_drain_time: 10.0
    leave_drain_time: 2.0
    check_period: 0.5
  barriers:                     # obstacles that act only near the robot (ERRATA E22)
    range: 0.0                  # clearance beyond which an obstacle's terms vanish; 0: the paper's L [ft]
    speed_floor: 0.0            # the speed barriers weigh G + this, never fading (E25); 0: the paper's L [-]
  route:                        # a route through free space (ERRATA E23)
    mode: none                  # none | plan
    waypoint_radius: 2.0        # within this of a waypoint the next takes over [ft]
    max_leg: 8.0                # the longest straight leg between waypoints [ft]
    resolution: 0.25            # the planning grid's cell [ft]
    replans: 3                  # plans again when the escape gives up, at most this often
    check_period: 0.5           # period of the check for an escape that gave up [s]
    switch_speed: 1.0           # the next waypoint waits for every speed <= this x its limit; 1: at once
    planner: grid               # grid: the platform centre's way; poses: its poses, heading and length (E26)
    replanner: grid             # the planner of the plans made again when the escape gives up
    anchor_margin: false        # a way with the margin keeps it for the arm's anchor too (E28)
    replan_legs: false          # a plan made again is cut into legs even where its way is straight (E30)
    avoid_stalled: false        # a plan made again keeps off the waypoints the route stalled on (E31)
    replan_goal_tolerance: 1.0  # a plan made again over poses ends this near e0 [ft] (E33)
