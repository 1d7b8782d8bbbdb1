name: u_trap
description: >
  A U-shaped obstacle opens toward the team with the goal straight behind it. Goal attraction
  and wall repulsion balance inside the U: the pure law stalls there in a local minimum, and a
  policy has to steer around the U before it gets stuck.
robots:
  count: 3
  radius: 0.15
  mass: 1.0
  spawn: {center: [0.0, 0.0], center_jitter: [0.3, 0.6], jitter: 0.03}
formation:
  shape: wedge
  spacing: 0.4
  kind: displacement
  stiffness: 1.0
obstacles:
  - {type: segment, a: [4.0, -1.6], b: [4.0, 1.6], thickness: 0.15}
  - {type: segment, a: [2.4, 1.6], b: [4.0, 1.6], thickness: 0.15}
  - {type: segment, a: [2.4, -1.6], b: [4.0, -1.6], thickness: 0.15}
goal: {type: point, point: [7.0, 0.0], tolerance: 0.3, huber_radius: 1.0}
fields:
  obstacle: {eta: 0.5, d0: 1.0}
  robot_repulsion: {eta: 0.05, d0: 0.3}
law: {dt: 0.05, tau: 0.5, v_max: 1.0}
control: {mode: lambda, sigma_max: 2.0, alpha_max: 1.4}
episode: {max_cycles: 400, formation_tolerance: 0.4}
render: {bounds: [-1.5, -4.0, 8.5, 4.0], size: [640, 512]}
