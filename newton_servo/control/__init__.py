"""What acts without learning, and how it is tuned: the classical visual-servo controllers, the agents an evaluation
runs (a trained policy or a controller), gain tuning by search (CEM) and by gradient through the differentiable
rollout."""
