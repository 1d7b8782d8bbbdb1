name: rigid_transport
description: >
  Four robots rigidly carry a square load (all six distances fixed) from one room to another
  through a doorway; the load is the rigid body they form.
robots:
  count: 4
  radius: 0.15
  mass: 1.0
  spawn: {center: [0.0, 0.0], center_jitter: [0.3, 0.5]}
formation:
  shape: grid
  spacing: 0.7
  kind: none
constraints:
  - {type: rigid, robots: [0, 1, 2, 3], pairs: complete}
obstacles:
  - {type: walls, bounds: [-2.0, -3.0, 9.0, 3.0], thickness: 0.1}
  - {type: box, center: [4.0, 2.05], size: [0.3, 1.9]}
  - {type: box, center: [4.0, -2.05], size: [0.3, 1.9]}
goal: {type: point, point: [7.0, 0.0], target: centroid, tolerance: 0.25, huber_radius: 1.0}
fields:
  obstacle: {eta: 0.2, d0: 0.7}
  robot_repulsion: null
law: {dt: 0.05, tau: 0.5, v_max: 1.0}
episode: {max_cycles: 400}
render: {bounds: [-2.2, -3.2, 9.2, 3.2], size: [768, 448]}
