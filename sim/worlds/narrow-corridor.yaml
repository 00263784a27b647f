# Two rooms joined by a long, narrow corridor, for a rectangular powered wheelchair
# (0.9 m x 0.6 m, laser at the front). The corridor is 1.1 m wide and two radiators
# narrow it to 0.95 m, leaving about 0.17 m either side of the chair; the rooms at the
# ends (3 m x 3 m) leave room to turn on the spot (the footprint's corners sweep a
# circle of 0.54 m radius).
version: 1
name: narrow-corridor
description: Rooms 3 m x 3 m at either end of an 8 m corridor 1.1 m wide with two radiators; rectangular chair.
control_period: 0.05
obstacles:
  # west room, interior x in [0, 3], y in [0, 3]; its east wall has the corridor's mouth
  - box: {center: [1.5, -0.1], size: [3.4, 0.2]}
  - box: {center: [1.5, 3.1], size: [3.4, 0.2]}
  - box: {center: [-0.1, 1.5], size: [0.2, 3.0]}
  - box: {center: [3.1, 0.475], size: [0.2, 0.95]}
  - box: {center: [3.1, 2.525], size: [0.2, 0.95]}
  # corridor, interior y in [0.95, 2.05], x from 3.2 to 10.8
  - box: {center: [7.0, 0.85], size: [7.6, 0.2]}
  - box: {center: [7.0, 2.15], size: [7.6, 0.2]}
  # radiators, 0.15 m deep, on alternate walls
  - box: {center: [6.0, 1.025], size: [1.0, 0.15]}
  - box: {center: [8.4, 1.975], size: [0.8, 0.15]}
  # east room, interior x in [11, 14], y in [0, 3]
  - box: {center: [10.9, 0.475], size: [0.2, 0.95]}
  - box: {center: [10.9, 2.525], size: [0.2, 0.95]}
  - box: {center: [12.5, -0.1], size: [3.4, 0.2]}
  - box: {center: [12.5, 3.1], size: [3.4, 0.2]}
  - box: {center: [14.1, 1.5], size: [0.2, 3.0]}
start: {pose: [1.5, 1.5, 0.0]}
goal: {position: [12.5, 1.5], radius: 0.5}
chair:
  footprint: {rectangle: {length: 0.9, width: 0.6}}
  v_max: 0.6
  omega_max_deg: 45
  accel_max: 0.5
  alpha_max_deg: 90
  wheel_base: 0.55
laser:
  range: 4.0
  fov_deg: 180
  segments: 5
  rays_per_segment: 8
  mount: [0.35, 0.0]
