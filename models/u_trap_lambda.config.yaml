name: u_trap
description: 'A U-shaped obstacle opens toward the team with the goal straight behind
  it. Goal attraction and wall repulsion balance inside the U: the pure law stalls
  there in a local minimum, and a policy has to steer around the U before it gets
  stuck.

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
  spacing: 0.4
  radius: null
  offsets: null
  graph: complete
  knn: 4
  kind: displacement
  stiffness: 1.0
constraints: []
obstacles:
- motion: null
  type: segment
  a:
  - 4.0
  - -1.6
  b:
  - 4.0
  - 1.6
  thickness: 0.15
- motion: null
  type: segment
  a:
  - 2.4
  - 1.6
  b:
  - 4.0
  - 1.6
  thickness: 0.15
- motion: null
  type: segment
  a:
  - 2.4
  - -1.6
  b:
  - 4.0
  - -1.6
  thickness: 0.15
layout: null
goal:
  type: point
  point:
  - 7.0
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
    eta: 0.05
    d0: 0.3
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
    range: 3.0
    fov: 6.283185307179586
    include_robots: false
  spectrum: true
reward:
  progress: 5.0
  progress_metric: geodesic
  geodesic_resolution: 0.05
  formation: 0.02
  collision: 0.1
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
  - -1.5
  - -4.0
  - 8.5
  - 4.0
  camera: follow
  size:
  - 640
  - 512
world:
  skin: 1.0e-05
  robot_contact: slide
