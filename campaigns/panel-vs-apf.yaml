# Panel method against an artificial potential field, over 200 random obstacle fields.
#
#   flowform sweep campaigns/panel-vs-apf.yaml --out out/panel-vs-apf
#   flowform sweep report out/panel-vs-apf
#
# Each field (flowform/random_fields.py) is run with both planners, with the same noise seed,
# the same leader limits and the same tracking law: only the field the leader follows differs
# (leader.planner, flowform/apf.py).  Runs are kept short so that the 400 runs take minutes on
# 2 cores: 40 m from start to goal, the leader and 1 follower, tc = 50 ms (the same for both).
name: panel-vs-apf
seed: 2026
fields:
  count: 200
  obstacles: [2, 6]   # obstacles per field
  size: [2, 5]        # m, obstacle size
  spread: 8           # m, obstacle centres around the cluster's: some merge, some stand apart
  length: 40          # m, start to goal
set:
  tc: 0.05
  duration: 150       # s; the straight line takes 40 s at the leader's 1 m/s
  followers: 1
axes:
  leader.planner: [panel, apf]
