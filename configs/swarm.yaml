name: swarm
description: >
  A swarm of 20 holonomic robots (set robots.count up to 100) in a grid formation held by a
  k-nearest-neighbour displacement field crosses a field of pillars to a goal region.
robots:
  count: 20
  radius: 0.12
  mass: 1.0
  spawn: {center: [0.0, 0.0], center_jitter: [0.5, 0.5], jitter: 0.05}
formation:
  shape: grid
  spacing: 0.5
  graph: knn
  knn: 4
  kind: displacement
  stiffness: 0.5
obstacles:
  - {type: circle, center: [5.0, 1.5], radius: 0.4}
  - {type: circle, center: [5.5, -1.5], radius: 0.4}
  - {type: circle, center: [8.0, 0.0], radius: 0.5}
  - {type: box, center: [10.5, 2.5], size: [1.0, 1.0], angle: 0.4}
goal: {type: region, region: [13.0, -1.0, 14.0, 1.0], tolerance: 0.4, huber_radius: 1.0}
fields:
  obstacle: {eta: 0.2, d0: 0.7}
  robot_repulsion: {eta: 0.02, d0: 0.25}
observation: {neighbours: 4}
law: {dt: 0.05, tau: 0.5, v_max: 1.0}
episode: {max_cycles: 600, formation_tolerance: 0.4}
render: {bounds: [-3.0, -5.0, 17.0, 5.0], size: [800, 400]}
