name: unicycle_line
description: >
  Three unicycles held in a rigid line (holonomic bar constraints between non-holonomic
  vehicles) drive through a gap in a wall; each vehicle turns toward the motion the
  formation allows, with bounded turn rate.
robots:
  count: 3
  radius: 0.15
  vehicle: unicycle
  limits: {omega_max: 2.0}
  spawn: {center: [0.0, 0.0], center_jitter: [0.2, 0.3], heading: goal, heading_jitter: 0.6}
formation:
  shape: line
  spacing: 0.6
  kind: none
constraints:
  - {type: rigid, robots: [0, 1, 2], pairs: complete}
obstacles:
  - {type: box, center: [5.0, 2.45], size: [0.4, 3.0]}
  - {type: box, center: [5.0, -2.45], size: [0.4, 3.0]}
goal: {type: point, point: [9.0, 0.0], tolerance: 0.3, huber_radius: 1.0}
fields:
  obstacle: {eta: 0.2, d0: 0.7}
  robot_repulsion: null
law: {dt: 0.05, tau: 0.5, v_max: 1.0}
episode: {max_cycles: 500, formation_tolerance: 0.3}
render: {bounds: [-1.5, -4.0, 10.5, 4.0], size: [768, 512]}
