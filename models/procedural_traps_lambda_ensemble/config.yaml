name: procedural_traps
description: 'A new layout every episode: one U-, L- or V-shaped trap of random size
  and orientation across the line to the goal, opening toward the team, and up to
  four pillars, inside a walled arena. The pure law walks into the trap and stalls;
  lidar lets a policy see a layout it has never met. Episodes draw held-out layout
  seeds (odd) unless layout.split is ''train'' (even seeds).

  '
robots:
  count: 3
  radius: 0.15
  mass: 1.0
  vehicle: holonomic
  limits:
    omega_max: 2.0
    wheel_speed_max: 1.0
    track_width: 0.2
    steer_max: 0.6
    wheelbase: 0.3
  spawn:
    center:
    - 0.0
    - 0.0
    angle: 0.0
    center_jitter:
    - 0.3
    - 0.6
    jitter: 0.03
    heading: goal
    heading_jitter: 0.0
    positions: null
formation:
  shape: wedge
  spacing: 0.5
  radius: null
  offsets: null
  graph: complete
  knn: 4
  kind: displacement
  stiffness: 1.0
constraints: []
obstacles: []
layout:
  kind: procedural
  arena:
  - -1.5
  - -4.5
  - 10.0
  - 4.5
  arena_thickness: 0.1
  traps:
    count:
    - 1
    - 1
    kinds:
    - u
    - l
    - v
    width:
    - 2.4
    - 3.4
    depth:
    - 1.2
    - 2.0
    thickness: 0.15
    along:
    - 0.35
    - 0.6
    across:
    - -0.5
    - 0.5
    orientation: 0.5
  pillars:
    count:
    - 0
    - 4
    radius:
    - 0.15
    - 0.3
    along:
    - 0.15
    - 0.9
  walls:
    count:
    - 0
    - 0
    gap:
    - 1.2
    - 2.0
    thickness: 0.15
    along:
    - 0.25
    - 0.75
    angle: 0.3
  density: 1.0
  keepout: 0.3
  path_clearance: null
  check_resolution: 0.15
  max_attempts: 30
  seed_offset: 0
  split: heldout
goal:
  type: point
  point:
  - 8.0
  - 0.0
  region: null
  path: null
  target: slots
  robots: all
  stiffness: 1.0
  huber_radius: 1.0
  tolerance: 0.3
  formation_angle: 0.0
fields:
  obstacle:
    eta: 0.5
    d0: 1.0
    min_clearance: 0.01
  robot_repulsion:
    eta: 0.1
    d0: 0.45
    min_clearance: 0.01
  uniform: null
law:
  dt: 0.05
  substeps: 1
  integrator: euler
  tau: 0.5
  mu_floor: 0.05
  v_max: 1.0
  scheme: global
control:
  mode: lambda
  sigma_max: 2.0
  alpha_max: 1.4
  offset_max: 1.0
  log_stiffness_max: 1.0
observation:
  neighbours: all
  clip: 10000.0
  lidar:
    rays: 16
    range: 5.0
    fov: 6.283185307179586
    include_robots: false
  spectrum: true
reward:
  progress: 5.0
  progress_metric: geodesic
  geodesic_resolution: 0.1
  formation: 0.02
  collision: 0.45
  residual: 0.0
  energy: 0.0
  success: 30.0
  shared: true
episode:
  max_cycles: 400
  terminate_on_success: true
  terminate_on_collision: false
  terminate_on_crush: false
  formation_tolerance: 0.4
render:
  fps: 20
  bounds:
  - -1.6
  - -4.6
  - 10.1
  - 4.6
  camera: follow
  size:
  - 768
  - 608
world:
  skin: 1.0e-05
  robot_contact: slide
