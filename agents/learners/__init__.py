"""The learners: networks, PPO's maths, the trainer, DQN, checkpoints, the learned policies that play a
checkpoint, and a run's cost estimated before it is built. Torch lives here."""
