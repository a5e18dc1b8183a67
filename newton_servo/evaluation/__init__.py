"""The evaluation protocol (SPEC 4): episodes, runs, metrics and their tables; the environment settings an
evaluation records; Rerun recordings of episodes and reading them back."""
