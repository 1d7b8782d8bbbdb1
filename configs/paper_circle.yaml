name: paper_circle
description: >
  The paper's section-4 example (eq. 20): three point masses of different masses held on a
  circle of radius R = 2 by holonomic constraints, moving to slots near the top of the circle
  through an obstacle field.
robots:
  count: 3
  radius: 0.15
  mass: [1.0, 2.0, 3.0]
  vehicle: holonomic
  spawn:
    positions: [[-0.347, -1.970], [1.000, -1.732], [1.879, -0.684]]
    jitter: 0.15
formation:
  shape: offsets
  offsets: [[1.414, 1.414], [0.0, 2.0], [-1.414, 1.414]]
  kind: none
constraints:
  - {type: circle, robots: [0, 1, 2], center: [0.0, 0.0], radius: 2.0}
obstacles:
  - {type: circle, center: [3.0, 0.0], radius: 0.35}
  - {type: circle, center: [1.0, 0.3], radius: 0.25}
  - {type: box, center: [-2.9, -0.6], size: [0.5, 0.9], angle: 0.3}
goal:
  type: point
  point: [0.0, 0.0]
  target: slots
  stiffness: 1.0
  huber_radius: 1.0
  tolerance: 0.2
fields:
  obstacle: {eta: 0.2, d0: 0.8}
  robot_repulsion: {eta: 0.05, d0: 0.4}
law: {dt: 0.05, tau: 0.5, mu_floor: 0.05, v_max: 1.0}
episode: {max_cycles: 300, formation_tolerance: 0.3}
render: {bounds: [-3.5, -3.5, 3.5, 3.5]}
