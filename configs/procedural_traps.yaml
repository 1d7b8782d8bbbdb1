name: procedural_traps
description: >
  A new layout every episode: one U-, L- or V-shaped trap of random size and orientation across
  the line to the goal, opening toward the team, and up to four pillars, inside a walled arena.
  The pure law walks into the trap and stalls; lidar lets a policy see a layout it has never met.
  Episodes draw held-out layout seeds (odd) unless layout.split is 'train' (even seeds).
robots:
  count: 3
  radius: 0.15
  mass: 1.0
  spawn: {center: [0.0, 0.0], center_jitter: [0.3, 0.6], jitter: 0.03}
formation:
  shape: wedge
  spacing: 0.5
  kind: displacement
  stiffness: 1.0
layout:
  kind: procedural
  arena: [-1.5, -4.5, 10.0, 4.5]
  traps: {count: [1, 1], kinds: [u, l, v], width: [2.4, 3.4], depth: [1.2, 2.0], thickness: 0.15,
          along: [0.35, 0.6], across: [-0.5, 0.5], orientation: 0.5}
  pillars: {count: [0, 4], radius: [0.15, 0.3], along: [0.15, 0.9]}
  walls: {count: [0, 0]}
  density: 1.0
  keepout: 0.3
  check_resolution: 0.15
goal: {type: point, point: [8.0, 0.0], tolerance: 0.3, huber_radius: 1.0}
fields:
  obstacle: {eta: 0.5, d0: 1.0}
  robot_repulsion: {eta: 0.1, d0: 0.45}
law: {dt: 0.05, tau: 0.5, v_max: 1.0}
control: {mode: lambda, sigma_max: 2.0, alpha_max: 1.4}
observation:
  lidar: {rays: 16, range: 5.0}
episode: {max_cycles: 400, formation_tolerance: 0.4}
render: {bounds: [-1.6, -4.6, 10.1, 4.6], size: [768, 608]}
