# The paper's setup (section 2.4).  The paper gives the flow elements, the leader start and the
# formation; it gives no obstacle coordinates, so the two irregular outlines below are ours,
# placed between start and goal so that the path has to go around both.
name: paper
description: Panel-method navigation around two irregular obstacles with a 3-robot cascade.
seed: 7
tc: 0.01                 # tick Tc, s (the paper's integration step)
duration: 400.0          # s; the run fails with "timeout" past this
panels_per_obstacle: 10  # paper: 10 panels per fitted circle
robot:
  radius: 0.2            # m
  safety_margin: 2.0     # m, beyond the robot radius; covers the followers trailing the leader
flow:
  # m/s, roughly from start towards the goal.  Or aimed: {speed: 1.0, toward: goal} (also
  # toward: [x, y], or heading: pi/4), loaded as the [u, v] of that speed from leader.start
  # towards the target.  Before a run the leader's streamline is traced (flowform/preflight.py):
  # a stream that carries it past the goal, e.g. this one with the goal due east, is refused.
  free_stream: [0.75, 0.66]
  source: {position: [-40.0, -10.0], strength: 20.0}
  sink: {position: [60.0, 60.0], strength: 40.0}
obstacles:
  - name: rock
    points: [[18.9, 10.2], [17.4, 12.7], [13.1, 16.1], [12.1, 15.1], [8.4, 11.6],
             [5.9, 9.2], [6.3, 6.9], [10.7, 5.1], [14.0, 3.8], [16.6, 5.3]]
  - name: ridge
    points: [[35.5, 36.6], [34.9, 40.2], [33.5, 44.4], [26.3, 44.8], [23.8, 42.0],
             [23.9, 38.4], [24.5, 31.4], [29.0, 31.5], [31.3, 31.5], [35.7, 32.6]]
leader:
  start: [-20.0, -10.0, pi/5]   # x, y, theta (paper Eq. 24: all robots head pi/5)
  goal: [60.0, 60.0]
  max_speed: 1.0         # m/s
  max_turn_rate: 1.5     # rad/s
  heading_gain: 3.0      # 1/s, omega = gain * heading error
  capture_radius: 1.0    # m
formation:
  gains: [0.15, 0.25]    # k1 (distance), k2 (bearing), paper Eq. 22
  max_speed: 2.0
  max_turn_rate: 3.0
  followers:
    # Paper Eq. 24 places R1 (0, 5), R2 (0, 3), R3 (0, 7): the same offsets from R1's start.
    - start_offset: [0.0, -2.0]   # R2 follows R1
      distance: 0.9
      bearing: 7pi/4              # R1 45 degrees to the front-left of R2
    - start_offset: [0.0, 2.0]    # R3 follows R2
      distance: 0.9
      bearing: 3pi/2              # R2 straight ahead of R3
  # Observability-aware bearing excitation (flowform/excitation.py; not in the paper): while the
  # bearings of the last 10 s cannot pin the distance to 6 cm, weave the bearing setpoint by
  # 0.25 rad with a 6 s period.  enabled: false gives the paper's method.
  excitation: {enabled: true}
  # formation.transient (the smooth turn-round near the singular set, control.py) is on by
  # default; formation.schedule: [{t: 60, followers: [{robot: 3, distance: 1.5, bearing: 3pi/2}]}]
  # would transform the formation at t = 60 s (see scenarios/transform.yaml).
estimator:
  bearing_noise_var: 0.03   # h, rad^2 (paper)
  heading_noise_var: 0.03   # rad^2 (paper)
  initial_distance: 1.0     # m, the filter's first guess of rho (truth: 2 m and 4 m)
  # 1-sigma of that guess, bearing, heading.  The distance's is 2 m (default 1): with truth 4 m
  # a 1 m sigma makes R3's filter overconfident from its first second on.
  initial_std: [2.0, 0.3, 0.3]
