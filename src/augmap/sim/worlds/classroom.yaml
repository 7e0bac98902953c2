# The built-in classroom: 9 m x 5.5 m, as in the test rooms of both papers.
# Format: see augmap.sim.world (python -c "import augmap.sim.world as w; help(w)").
# Two rows of tables (0.75 m tops on thin legs: a LiDAR at 0.2 m sees only the legs), chairs,
# a teacher's desk, a glass partition closing off a small office in the north-east corner, a
# low box below the scan plane, a cabinet and a bin; two students whose paths cross the patrol;
# during the patrol a chair is moved, a bag is left behind and the bin is taken away.
format: 1
name: classroom
room:
  size: [9.0, 5.5]
  height: 2.8
  wall_thickness: 0.15
  doors:
    - {wall: south, at: 8.1, width: 0.9, height: 2.1}
objects:
  - {id: table_1, class: table, shape: table, pose: [2.2, 2.1, 0.0], size: [1.2, 0.6, 0.75], leg: 0.05}
  - {id: table_2, class: table, shape: table, pose: [4.4, 2.1, 0.0], size: [1.2, 0.6, 0.75], leg: 0.05}
  - {id: table_3, class: table, shape: table, pose: [2.2, 3.7, 0.0], size: [1.2, 0.6, 0.75], leg: 0.05}
  - {id: table_4, class: table, shape: table, pose: [4.4, 3.7, 0.0], size: [1.2, 0.6, 0.75], leg: 0.05}
  - {id: chair_1, class: chair, shape: chair, pose: [2.2, 1.55, 1.5708], size: [0.45, 0.45, 0.9]}
  - {id: chair_2, class: chair, shape: chair, pose: [4.4, 1.55, 1.5708], size: [0.45, 0.45, 0.9]}
  - {id: chair_3, class: chair, shape: chair, pose: [2.2, 3.15, 1.5708], size: [0.45, 0.45, 0.9]}
  - {id: chair_4, class: chair, shape: chair, pose: [4.4, 3.15, 1.5708], size: [0.45, 0.45, 0.9]}
  - {id: chair_5, class: chair, shape: chair, pose: [7.3, 1.7, 1.5708], size: [0.45, 0.45, 0.9]}
  - {id: desk_1, class: desk, shape: box, pose: [7.3, 2.4, 0.0], size: [1.4, 0.7, 0.75]}
  - {id: cabinet_1, class: cabinet, shape: box, pose: [2.0, 5.28, 0.0], size: [1.6, 0.4, 1.8]}
  - {id: bin_1, class: bin, shape: cylinder, pose: [0.3, 2.6, 0.0], size: [0.3, 0.3, 0.5]}
  - {id: box_1, class: box, shape: box, pose: [5.5, 0.3, 0.0], size: [0.4, 0.3, 0.12]}
  - {id: glass_1, class: glass_partition, shape: box, pose: [6.6, 4.55, 1.5708], size: [1.9, 0.02, 2.0], material: glass}
people:
  - {id: student_1, path: [[8.1, 0.3], [5.6, 2.9]], speed: 1.2, start: 4.0, mode: pingpong}
  - {id: student_2, path: [[3.3, 0.3], [3.3, 5.0]], speed: 1.2, start: 9.0, mode: pingpong}
changes:
  - {time: 30.0, action: move, object: chair_2, pose: [5.45, 1.65, 0.4]}
  - {time: 45.0, action: add, object: {id: bag_1, class: bag, shape: box, pose: [4.0, 0.25, 0.2], size: [0.35, 0.25, 0.4]}}
  - {time: 60.0, action: remove, object: bin_1}
robot:
  start: [0.8, 0.8, 0.0]
  radius: 0.2
  explore: [[6.2, 0.8], [8.5, 1.2], [8.5, 4.7], [7.3, 4.7], [7.3, 3.2], [6.2, 3.2], [6.2, 4.7],
            [0.8, 4.7], [0.8, 1.0]]
  patrol: [[0.8, 0.8], [6.2, 0.8], [6.2, 4.7], [0.8, 4.7]]
hmd:
  path: [[7.9, 0.5], [6.0, 1.2], [5.6, 2.9], [3.3, 2.85], [3.3, 1.1], [1.0, 1.2], [1.0, 4.5],
         [3.3, 4.55], [5.7, 4.5], [6.1, 3.2], [8.0, 3.3], [8.3, 4.9]]
  speed: 0.7
  start: 0.0
edits:
  # the wearer draws the glass partition the LiDAR and the headset cannot see
  - {op: line, action: occupy, points: [[6.6, 3.6], [6.6, 5.5]], thickness: 0.05, author: wearer, time: 20.0}
  # ... outlines a table top by hand (the headset may not have looked at it yet)
  - {op: polygon, action: occupy, points: [[1.6, 3.4], [2.8, 3.4], [2.8, 4.0], [1.6, 4.0]], author: wearer, time: 30.0}
  # ... and keeps the patrol robot out of the office behind the glass
  - {op: rectangle, action: keepout, points: [[6.7, 3.6], [9.0, 5.5]], author: wearer, time: 40.0}
