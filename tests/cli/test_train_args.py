"""train.py's arguments resolve to the run asked for: a --config file's fields, the explicit flags (--num-envs,
--iterations, --save-interval) over them, and --set over both."""

from __future__ import annotations

import json

from newton_servo.cli.train import build_parser, resolve_config


def test_explicit_flags_win_over_the_config_file_and_set_wins_over_both(tmp_path):
    f = tmp_path / "recipe.json"
    f.write_text(json.dumps({"iterations": 600, "save_interval": 7, "env": {"num_envs": 16},
                             "apg": {"horizon": 32, "depth_pull": 2.0}}))
    parser = build_parser()

    def resolve(*extra):
        return resolve_config(parser.parse_args(["--algorithm", "shac", "--device", "cpu", "--config", str(f), *extra]))

    base = resolve()
    assert (base.iterations, base.save_interval, base.env.num_envs, base.apg.horizon) == (600, 7, 16, 32)
    flags = resolve("--iterations", "40", "--save-interval", "5", "--num-envs", "8")
    assert (flags.iterations, flags.save_interval, flags.env.num_envs) == (40, 5, 8)
    assert (flags.apg.horizon, flags.apg.depth_pull) == (32, 2.0)  # the file's other fields stay
    sets = resolve("--iterations", "40", "--num-envs", "8", "--set", "iterations=12", "--set", "env.num_envs=4")
    assert (sets.iterations, sets.env.num_envs) == (12, 4)
