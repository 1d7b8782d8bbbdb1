name: moving_goal
description: >
  Four holonomic robots in a diamond track a goal moving around a circle (a time-dependent
  field φ(X, t): the law adds the goal's velocity as feed-forward) while boxes move back and
  forth across its path.
robots:
  count: 4
  radius: 0.15
  spawn: {center: [4.0, 0.0], center_jitter: [0.3, 0.3]}
formation:
  shape: ring
  spacing: 0.6
  kind: displacement
goal:
  type: path
  path: {type: circle, center: [0.0, 0.0], radius: 4.0, angular_speed: 0.15}
  tolerance: 0.3
  huber_radius: 1.0
obstacles:
  - type: box
    center: [0.0, 4.0]
    size: [0.6, 0.6]
    motion: {type: waypoints, waypoints: [[-1.0, 2.5], [1.0, 5.5]], speed: 0.4, loop: true}
  - type: circle
    center: [-4.0, 0.0]
    radius: 0.35
    motion: {type: waypoints, waypoints: [[-5.5, -1.0], [-2.5, 1.0]], speed: 0.3, loop: true}
  - {type: circle, center: [3.0, -3.0], radius: 0.4}
fields:
  obstacle: {eta: 0.2, d0: 0.7}
  robot_repulsion: {eta: 0.05, d0: 0.3}
law: {dt: 0.05, tau: 0.5, v_max: 1.5}
episode: {max_cycles: 600, terminate_on_success: false}
render: {bounds: [-6.0, -6.0, 6.0, 6.0]}
