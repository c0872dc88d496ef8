"""Experiments: the train and evaluate CLIs, sweeps on Ray Tune (and their plan, overrides and progress
lines), and the coordination curves over fleet sizes. Nothing in the world or the learners imports these."""
