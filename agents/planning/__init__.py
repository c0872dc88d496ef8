"""The planners: the baselines (random, greedy, BFS), PIBT, and the collision shield that resolves a
learned policy's preferences with PIBT. numpy only: no torch here."""
