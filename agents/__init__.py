"""T42 caging agents: energy-gradient graph, planner, baselines, RL, evaluation."""
