# Open outlines: a straight wall and a curved wall (closed: false), each fitted by least
# squares (a segment, an arc) and wrapped in a band of robot radius + safety margin.
name: walls
description: A leader and two followers pass a straight wall and a curved wall.
seed: 11
tc: 0.01
duration: 300.0
panels_per_obstacle: 24
robot: {radius: 0.2, safety_margin: 2.0}
flow:
  free_stream: [1.0, 0.0]
  source: {position: [-20.0, 0.0], strength: 20.0}
  sink: {position: [80.0, 2.0], strength: 40.0}
obstacles:
  - name: straight-wall
    closed: false
    points: [[20.0, -9.0], [20.1, -6.0], [19.9, -3.0], [20.0, 0.0], [20.1, 3.0]]
  - name: curved-wall
    closed: false
    points: [[47.0, 12.0], [50.0, 9.5], [52.0, 6.5], [53.0, 3.0], [53.0, -0.5], [52.2, -4.0]]
leader:
  start: [0.0, 0.0, 0.0]
  goal: [80.0, 2.0]
  max_speed: 1.0
formation:
  followers:
    - {start_offset: [-1.0, -1.0], distance: 0.9, bearing: 7pi/4}
    - {start_offset: [-2.0, -1.0], distance: 0.9, bearing: 3pi/2}
