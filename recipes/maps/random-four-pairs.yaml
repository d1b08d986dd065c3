# random-four.yaml with narrow passages: in half the episodes the second circle
# stands beside the first, their boundaries 10-16 apart (random_obstacles.pair), the
# kind of gap test II's threat leaves beside the circle the route hugs.
name: random_four_pairs
size: [300, 300]
start: {position: [17.5, 17.5], heading_deg: 45, jitter: {radius: 12, heading_deg: 20}}
target: {radius: 5, clearance: 10, min_start_distance: 150}
random_obstacles: {count: 4, radius: [20, 35], clearance: 10, head_on: 0.5, pair: 0.5, pair_gap: [10, 16]}
