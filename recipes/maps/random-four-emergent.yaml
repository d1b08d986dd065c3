# random-four.yaml with, in half of the episodes, an emergent threat as test II's:
# one more circle across the start-target line that appears when a UAV flying that
# line straight would be 0-20 from it (docs/environment.md, "Random obstacles").
# Policies trained on random-four.yaml meet only circles that are there from the start.
name: random_four_emergent
size: [300, 300]
start: {position: [17.5, 17.5], heading_deg: 45, jitter: {radius: 12, heading_deg: 20}}
target: {radius: 5, clearance: 10, min_start_distance: 150}
random_obstacles: {count: 4, radius: [20, 35], clearance: 10, head_on: 0.5, emergent: 0.5}
