name: corridor
description: 'A wedge of four holonomic robots drives down a walled corridor past
  staggered pillars to a goal at its far end; the formation bends around the pillars
  and re-forms.

  '
robots:
  count: 4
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
    - 0.4
    jitter: 0.05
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
obstacles:
- motion: null
  type: segment
  a:
  - -1.5
  - 1.8
  b:
  - 13.5
  - 1.8
  thickness: 0.1
- motion: null
  type: segment
  a:
  - -1.5
  - -1.8
  b:
  - 13.5
  - -1.8
  thickness: 0.1
- motion: null
  type: circle
  center:
  - 3.5
  - 1.0
  radius: 0.3
- motion: null
  type: circle
  center:
  - 6.0
  - -1.0
  radius: 0.3
- motion: null
  type: circle
  center:
  - 8.5
  - 1.0
  radius: 0.3
layout: null
goal:
  type: point
  point:
  - 11.5
  - 0.0
  region: null
  path: null
  target: slots
  robots: all
  stiffness: 1.0
  huber_radius: 1.0
  tolerance: 0.25
  formation_angle: 0.0
fields:
  obstacle:
    eta: 0.3
    d0: 0.8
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
  mode: shaping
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
  max_cycles: 500
  terminate_on_success: true
  terminate_on_collision: false
  terminate_on_crush: false
  formation_tolerance: 0.3
render:
  fps: 20
  bounds:
  - -2.0
  - -4.0
  - 14.0
  - 4.0
  camera: follow
  size:
  - 768
  - 384
world:
  skin: 1.0e-05
  robot_contact: slide
