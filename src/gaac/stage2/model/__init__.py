"""Stage 2 in a learned model: the dynamics ensemble, its rollouts, the search over policies and the route."""
