# A cluttered field: seven irregular outlines between start and goal.  Several safety
# boundaries overlap (boulder + scree; mesa + butte + spire), so those obstacles merge into
# one body each, panelled along the offset of their union (the `outline` model); the true
# outlines still decide collisions.  The team is the paper's 3-robot cascade.
name: clutter
description: The paper's 3-robot cascade through seven irregular obstacles, five of them merged into two bodies.
seed: 7
tc: 0.01
duration: 400.0
panels_per_obstacle: 16
obstacle_model: outline   # panels along each outline offset by the clearance (circle: the paper's fit)
robot:
  radius: 0.2
  safety_margin: 2.0
flow:
  # aimed at the goal by hand: unit vector (90, 20) / |(90, 20)| times 1 m/s
  free_stream: [0.9762, 0.2169]
  source: {position: [-19.52, -4.34], strength: 20.0}   # 20 m behind the start
  sink: {position: [90.0, 20.0], strength: 40.0}
obstacles:
  - name: boulder
    points: [[25.1, 2.2], [24.3, 2.6], [21.2, 5.8], [20.4, 5.4], [19.7, 0.7], [19.6, -1.2], [24.6, 0.9], [24.4, 1.7]]
  - name: scree
    points: [[29.8, 8.3], [30.1, 9.5], [29.8, 9.9], [29.2, 9.2], [28.9, 9.3], [27.1, 7.5], [27.5, 4.6], [30.8, 5.5]]
  - name: crag
    points: [[46.3, -7.5], [44.5, -5.8], [42.8, -8.7], [42.3, -10.7], [44.2, -11.6], [46.0, -11.3], [47.9, -10.7],
             [48.2, -10.0], [47.8, -9.9]]
  - name: mesa
    points: [[52.9, 16.8], [52.2, 18.2], [50.6, 16.1], [47.0, 13.0], [50.5, 11.1], [52.3, 11.0], [53.6, 12.2],
             [53.8, 12.2]]
  - name: butte
    points: [[61.9, 9.1], [60.0, 11.1], [59.3, 12.3], [57.9, 10.0], [57.9, 8.5], [57.2, 7.6], [60.4, 7.2], [61.3, 7.3],
             [62.4, 7.6], [62.2, 8.8], [63.0, 9.0]]
  - name: spire
    points: [[60.0, 20.2], [59.5, 20.3], [59.3, 21.9], [57.5, 21.7], [56.7, 20.3], [55.5, 20.5], [56.1, 19.5],
             [58.4, 18.6], [59.4, 19.6], [60.3, 19.5]]
  - name: knoll
    points: [[76.9, 28.0], [77.7, 28.4], [76.9, 29.9], [76.0, 29.3], [73.8, 30.4], [71.8, 28.0], [73.1, 27.9],
             [73.1, 26.7], [72.8, 25.8]]
leader:
  start: [0.0, 0.0, 0.2187]   # heading atan2(20, 90), towards the goal
  goal: [90.0, 20.0]
  max_speed: 1.0
  max_turn_rate: 1.5
  heading_gain: 3.0
  capture_radius: 1.0
formation:
  gains: [0.15, 0.25]
  max_speed: 2.0
  max_turn_rate: 3.0
  followers:
    # the paper's offsets, turned with the start heading: R2 2 m to the right, R3 2 m to the left
    - start_offset: [0.434, -1.952]
      distance: 0.9
      bearing: 7pi/4
    - start_offset: [-0.434, 1.952]
      distance: 0.9
      bearing: 3pi/2
estimator:
  bearing_noise_var: 0.03
  heading_noise_var: 0.03
  initial_distance: 1.0
