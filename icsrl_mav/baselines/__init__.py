"""Non-learning planners: straight line, random, PSO, game theory."""
