# The finger base and the outward-lean limit vs the graph's connectivity and the planner's
# success, for the three objects. COARSE: 2 mm map grid (the library default is 1 mm).
#   .venv/bin/t42 sweep docs/sweeps/lean_vs_base.yaml -o docs/sweeps/lean_vs_base
grid:
  base_half_separation_mm: [20, 23, 26, 29, 32]
  proximal_min_angle_deg: [-75, -68, -61, -54, -47]
  radius_mm: [18, 22, 27]
fixed:
  grid_mm: 2
agents: [graph, greedy]
episodes: 100
task_seed: 0
heatmap: {x: base_half_separation_mm, y: proximal_min_angle_deg}
