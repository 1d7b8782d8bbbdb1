name: swarm
description: >
  A swarm of 20 holonomic robots (set robots.count up to 1,000) in a grid formation held by a
  soft k-nearest-neighbour displacement field crosses a field of pillars to a goal region. The
  law runs in its local scheme: each robot solves its own 2×2 span, O(N) per step. The layout
  leaves room for a 1,000-robot grid (32 × 32 slots, 24.8 m across) on both sides of the
  pillars; the pure law brings 20, 100 and 1,000 robots to the goal in 550–700 steps.
robots:
  count: 20
  radius: 0.12
  mass: 1.0
  spawn: {center: [-8.5, 0.0], center_jitter: [0.5, 0.5], jitter: 0.05}
formation:
  shape: grid
  spacing: 0.8
  graph: knn  # each slot's 4 nearest slots, fixed by the config's slots (not rebuilt per step)
  knn: 4
  kind: displacement
  stiffness: 0.2
obstacles:  # round pillars only: a flat face across a robot's path is a local minimum of φ
  - {type: circle, center: [5.0, 0.0], radius: 0.5}
  - {type: circle, center: [8.5, 3.5], radius: 0.4}
  - {type: circle, center: [8.5, -3.5], radius: 0.4}
  - {type: circle, center: [11.5, 0.0], radius: 0.5}
  - {type: circle, center: [6.0, 7.0], radius: 0.4}
  - {type: circle, center: [6.0, -7.0], radius: 0.4}
  - {type: circle, center: [11.0, 7.5], radius: 0.4}
  - {type: circle, center: [11.0, -7.5], radius: 0.4}
  - {type: circle, center: [7.0, 11.0], radius: 0.4}
  - {type: circle, center: [7.0, -11.0], radius: 0.4}
goal: {type: region, region: [25.0, -1.0, 26.0, 1.0], stiffness: 2.0, tolerance: 0.4, huber_radius: 1.0}
fields:
  obstacle: {eta: 0.2, d0: 0.5}
  # weak and short-ranged: in the local scheme each robot takes its neighbours as fixed, and a
  # stiff repulsion would jam a crowd behind a pillar (docs/law.md, "Local scheme")
  robot_repulsion: {eta: 0.005, d0: 0.15}
observation: {neighbours: 4}
law: {dt: 0.05, tau: 0.2, v_max: 1.5, scheme: local}
episode: {max_cycles: 1000, formation_tolerance: 0.4}
render: {bounds: [-11.0, -6.0, 29.0, 6.0], size: [1000, 300]}
