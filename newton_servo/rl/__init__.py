"""Learning: the training config and job, rsl-rl's runner with the curriculum and our logging, the PPO update as one
CUDA graph, and the policy exports."""
