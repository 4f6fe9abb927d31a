# Two people walk loops across the bundled map while three robots sweep it:
#   fleet up --config configs/people_crossing.yaml
# They walk at 0.4 and 0.3 m/s through its open rooms, one from t = 5 s and one from
# t = 20 s, and come back along the same line; a person keeps 2 cm clear of a robot,
# waits for one in its way and after 3 s walks round it (fleet/sim/people.py).  The
# robots see them as moving bodies (stop, wait, go round) and sweep on.
robots: 3
map: maps/aws_small_house/aws_small_house.yaml
sim:
  obstacles:
    - {radius_m: 0.2, waypoints: [[-2.1, 2.71], [3.49, 0.65]], speed_mps: 0.4,
       appear_s: 5, loop: true}
    - {radius_m: 0.2, waypoints: [[4.66, 0.65], [-1.22, 0.06]], speed_mps: 0.3,
       appear_s: 20, loop: true}
