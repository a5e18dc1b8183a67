"""newton-servo: vision-guided quadrotor servoing with compact target-centric cues, on Newton and Warp."""

__version__ = "0.1.0"
