# A moving obstacle (a cart) crosses the planned path while the formation passes.
# The leader's field is re-solved every tick with the moving-body boundary condition
# (V - V_b) . n = 0, so its streamline bends around the cart where the cart is now.
name: crossing
description: A cart crossing the formation's path at 0.8 m/s as it passes, beside a static rock.
seed: 7
tc: 0.01
duration: 200.0
panels_per_obstacle: 16
robot:
  radius: 0.2
  safety_margin: 1.5
flow:
  free_stream: [0.666, 0.444]           # 0.8 m/s towards the goal
  source: {position: [-28.3, -15.5], strength: 20.0}
  sink: {position: [40.0, 30.0], strength: 40.0}
obstacles:
  - name: rock
    points: [[-2.0, 12.0], [1.0, 10.5], [2.5, 13.0], [0.5, 15.5], [-2.5, 14.5]]
  - name: cart
    points: [[24.57, -15.65], [27.57, -15.65], [27.57, -12.65], [24.57, -12.65]]
    motion: {type: velocity, velocity: [-0.444, 0.666]}   # 0.8 m/s, across the path as the formation passes
leader:
  start: [-20.0, -10.0, 0.588]
  goal: [40.0, 30.0]
  max_speed: 1.0
  max_turn_rate: 1.5
  heading_gain: 3.0
  capture_radius: 1.0
formation:
  gains: [0.15, 0.25]
  max_speed: 2.0
  max_turn_rate: 3.0
  followers:
    - start_offset: [0.0, -2.0]
      distance: 0.9
      bearing: 7pi/4
    - start_offset: [0.0, 2.0]
      distance: 0.9
      bearing: 3pi/2
estimator:
  bearing_noise_var: 0.03
  heading_noise_var: 0.03
  initial_distance: 1.0
