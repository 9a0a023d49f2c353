"""torch.profiler over a short train_teacher_td3.py run: each op's own CPU time, most first, to stdout after the run's own
progress lines. The learning steps that follow its random ones are what it is for (the 10,000 random steps cost little op
time). The profile committed under results/speed_profiles/ was made as

    python benchmarks/profile_td3.py --precision bf16 > results/speed_profiles/td3_bf16_ops.txt
"""

import os
import sys
import tempfile
from dataclasses import dataclass
from typing import Literal

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from common.cli import check_flags, parse_args, run_command  # noqa: E402


@dataclass
class Args:
    precision: Literal["fp32", "bf16"] = "bf16"
    """train_teacher_td3.py's --precision"""
    gradient_steps: int = 3_000
    """gradient steps profiled, after the script's 10,000 random steps"""
    rows: int = 30
    """ops listed"""


def main(args: Args):
    import torch
    from torch.profiler import ProfilerActivity, profile

    import train_teacher_td3

    random_steps = train_teacher_td3.Args().learning_starts
    with tempfile.TemporaryDirectory() as scratch:
        run = parse_args(train_teacher_td3.Args, ["--total-timesteps", str(random_steps + args.gradient_steps), "--test-episodes", "1",
                                                  "--precision", args.precision, "--runs-dir", scratch, "--threads", "1"])
        torch.set_num_threads(1)
        with profile(activities=[ProfilerActivity.CPU]) as profiled:
            train_teacher_td3.main(run)
    print(f"train_teacher_td3.py --precision {args.precision}, {args.gradient_steps:,} gradient steps after {random_steps:,} random ones")
    print(profiled.key_averages().table(sort_by="self_cpu_time_total", row_limit=args.rows))


def check_args(args: Args):
    check_flags(args, positive=("gradient_steps", "rows"))


if __name__ == "__main__":
    run_command(main, parse_args(Args), check_args)
