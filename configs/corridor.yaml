name: corridor
description: >
  A wedge of four holonomic robots drives down a walled corridor past staggered pillars
  to a goal at its far end; the formation bends around the pillars and re-forms.
robots:
  count: 4
  radius: 0.15
  mass: 1.0
  spawn: {center: [0.0, 0.0], center_jitter: [0.3, 0.4], jitter: 0.05}
formation:
  shape: wedge
  spacing: 0.5
  graph: complete
  kind: displacement
  stiffness: 1.0
obstacles:
  - {type: segment, a: [-1.5, 1.8], b: [13.5, 1.8], thickness: 0.1}
  - {type: segment, a: [-1.5, -1.8], b: [13.5, -1.8], thickness: 0.1}
  - {type: circle, center: [3.5, 1.0], radius: 0.3}
  - {type: circle, center: [6.0, -1.0], radius: 0.3}
  - {type: circle, center: [8.5, 1.0], radius: 0.3}
goal: {type: point, point: [11.5, 0.0], tolerance: 0.25, huber_radius: 1.0}
fields:
  obstacle: {eta: 0.3, d0: 0.8}
  robot_repulsion: {eta: 0.05, d0: 0.3}
law: {dt: 0.05, tau: 0.5, v_max: 1.0}
episode: {max_cycles: 500, formation_tolerance: 0.3}
render: {bounds: [-2.0, -4.0, 14.0, 4.0], size: [768, 384]}
