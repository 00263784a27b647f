# An L-shaped hallway with a doorway: S at the west end of the east-west arm, G beyond a
# door in the north-south arm. The hallway's walls are zero-thickness segments (the
# kernel's and pymunk's segment paths), the door frame and a cabinet are boxes.
#
# Arms 1.8 m wide; the doorway is 1.0 m wide, leaving 0.2 m either side of the 0.6 m
# chair. The target is out of sight from S: the chair must turn the corner first.
version: 1
name: l-hallway
description: L-shaped hallway 1.8 m wide, 8 m x 8 m arms, a 1.0 m doorway and a cabinet; S west, G north.
control_period: 0.05
obstacles:
  # outline, counter-clockwise: south wall, east wall, north end, inner corner, west end
  - segment: [[0.0, 0.0], [8.0, 0.0]]
  - segment: [[8.0, 0.0], [8.0, 8.0]]
  - segment: [[8.0, 8.0], [6.2, 8.0]]
  - segment: [[6.2, 8.0], [6.2, 1.8]]
  - segment: [[6.2, 1.8], [0.0, 1.8]]
  - segment: [[0.0, 1.8], [0.0, 0.0]]
  # a wall across the north arm at y = 4.5 with a 1.0 m door (x 6.6 .. 7.6)
  - box: {center: [6.4, 4.5], size: [0.4, 0.12]}
  - box: {center: [7.8, 4.5], size: [0.4, 0.12]}
  # a cabinet against the north wall of the east-west arm
  - box: {center: [3.0, 1.6], size: [1.2, 0.4]}
start: {pose: [1.0, 0.9, 0.0]}
goal: {position: [7.1, 7.2], radius: 0.5}
chair:
  footprint: {circle: {radius: 0.3}}
laser:
  range: 4.0
  fov_deg: 180
  segments: 5
  rays_per_segment: 8
