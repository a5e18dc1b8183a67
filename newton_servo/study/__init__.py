"""The paper's study (SPEC 7) and Direct PPO's budget sweep (SPEC 5) as resumable jobs: what they are, the driver
that trains and evaluates them (in parts, several runs at once), their statistics, claims, records and reports."""
