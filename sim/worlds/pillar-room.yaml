# An open room with scattered obstacles of every kind the world format has: square
# pillars, an octagonal pillar and a triangle (convex polygons), an L-shaped counter (a
# non-convex polygon, split into convex pieces by the pymunk backend), a rotated box (a
# table at 35 degrees) and a glass partition (a segment). S and G in opposite corners.
version: 1
name: pillar-room
description: Room 10 m x 7 m with pillars, a rotated table, an L-shaped counter, a triangle and a partition; S south-west, G north-east.
control_period: 0.05
obstacles:
  # outer walls, 0.2 m thick, interior x in [0, 10], y in [0, 7]
  - box: {center: [5.0, -0.1], size: [10.4, 0.2]}
  - box: {center: [5.0, 7.1], size: [10.4, 0.2]}
  - box: {center: [-0.1, 3.5], size: [0.2, 7.0]}
  - box: {center: [10.1, 3.5], size: [0.2, 7.0]}
  # a table turned 35 degrees
  - box: {center: [3.0, 2.4], size: [1.2, 0.5], angle_deg: 35}
  # an octagonal pillar, radius 0.35 m, centred on (5.0, 3.6)
  - polygon:
      - [5.350, 3.600]
      - [5.247, 3.847]
      - [5.000, 3.950]
      - [4.753, 3.847]
      - [4.650, 3.600]
      - [4.753, 3.353]
      - [5.000, 3.250]
      - [5.247, 3.353]
  # an L-shaped counter (non-convex)
  - polygon: [[6.5, 1.0], [8.5, 1.0], [8.5, 1.6], [7.1, 1.6], [7.1, 3.0], [6.5, 3.0]]
  # a triangular plinth
  - polygon: [[1.8, 4.6], [3.0, 4.6], [2.4, 5.6]]
  # square pillars
  - box: {center: [7.2, 5.0], size: [0.4, 0.4]}
  - box: {center: [4.2, 5.6], size: [0.4, 0.4]}
  # a glass partition from the north wall
  - segment: [[5.8, 7.0], [5.8, 5.4]]
start: {pose: [1.0, 1.0, 30.0]}
goal: {position: [9.0, 6.0], radius: 0.5}
chair:
  footprint: {circle: {radius: 0.3}}
