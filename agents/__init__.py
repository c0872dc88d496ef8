"""The minds: baselines, the PIBT planner, the IPPO trainer, checkpoints and CLIs."""
