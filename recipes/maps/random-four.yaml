# Training map for generalisation: four random circles per episode and per UAV
# (radius 20-35), half of them with one circle across the start-target line
# (head-on, as the test maps have), a jittered start near the corner and a
# random target.
name: random_four
size: [300, 300]
start: {position: [17.5, 17.5], heading_deg: 45, jitter: {radius: 12, heading_deg: 20}}
target: {radius: 5, clearance: 10, min_start_distance: 150}
random_obstacles: {count: 4, radius: [20, 35], clearance: 10, head_on: 0.5}
