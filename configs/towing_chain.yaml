name: towing_chain
description: >
  Four holonomic robots in a towing chain: each trailer's velocity is constrained to lie
  along the bar to its leader (a non-holonomic formation constraint between holonomic robots)
  and the bars keep their length. Only the head robot is attracted to the goal; the chain
  threads between obstacles behind it.
robots:
  count: 4
  radius: 0.15
  spawn: {center: [0.0, 0.0], center_jitter: [0.2, 0.3]}
formation:
  shape: column
  spacing: 0.6
  kind: none
constraints:
  - {type: towing, follower: 1, leader: 0}
  - {type: towing, follower: 2, leader: 1}
  - {type: towing, follower: 3, leader: 2}
obstacles:
  - {type: circle, center: [3.5, 1.2], radius: 0.5}
  - {type: circle, center: [3.5, -1.2], radius: 0.5}
  - {type: box, center: [6.5, 1.6], size: [1.0, 1.0], angle: 0.5}
goal: {type: point, point: [9.0, 0.0], robots: [0], tolerance: 0.25, huber_radius: 1.0}
fields:
  obstacle: {eta: 0.2, d0: 0.7}
  robot_repulsion: null
law: {dt: 0.05, tau: 0.5, v_max: 1.0}
episode: {max_cycles: 500}
render: {bounds: [-3.5, -3.5, 10.5, 3.5], size: [768, 384]}
