"""Shares of a training run's main thread, from a py-spy profile in its raw (collapsed-stack) format: each function's share of
the samples whose stack holds it, the functions a run spends most in first (a function is its bare name: two of one name in
different files count as one). The profiles committed under results/ were
recorded as

    py-spy record --format raw --rate 100 --output prm10.txt -- python ppo_prm.py --seeds 42 43 ... 51 --total-timesteps 51200

    python benchmarks/profile_shares.py --profiles results/speed_profiles/*.txt.xz --functions LunarLander.step run_episodes
"""

import collections
import lzma
import os
import sys
from dataclasses import dataclass, field

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from common.cli import UserError, check_flags, parse_args, run_command  # noqa: E402


@dataclass
class Args:
    profiles: tuple[str, ...] = ()
    """py-spy raw profiles (plain or .xz)"""
    functions: tuple[str, ...] = ()
    """functions whose inclusive share to print for each profile (py-spy's name, e.g. LunarLander.step)"""
    top: int = 15
    """the most-sampled functions (inclusive) to list beside them"""
    scripts: tuple[str, ...] = field(default_factory=lambda: ("ppo_prm.py", "ppo_baseline.py", "ppo_continuous.py"))
    """a sample counts if its stack passes through one of these (the run's main thread, not its writer thread)"""


def inclusive_shares(path: str, scripts) -> tuple:
    """(samples of the main thread, {function: share of them whose stack holds it})."""
    opener = lzma.open if path.endswith(".xz") else open
    total, holding = 0, collections.Counter()
    with opener(path, "rt") as f:
        for line in f:
            stack, _, count = line.rstrip("\n").rpartition(" ")
            if not any(script in stack for script in scripts):
                continue
            total += int(count)
            for function in {frame.split(" (")[0] for frame in stack.split(";")}:
                holding[function] += int(count)
    if not total:
        raise UserError(f"{path}: no sample passes through {', '.join(scripts)}")
    return total, {function: n / total for function, n in holding.items()}


def main(args: Args):
    for path in args.profiles:
        total, shares = inclusive_shares(path, args.scripts)
        print(f"{path}: {total} samples of the main thread")
        for function in args.functions:
            print(f"  {shares.get(function, 0.0):6.1%}  {function}")
        print("  the most sampled:")
        for function, share in sorted(shares.items(), key=lambda kv: -kv[1])[:args.top]:
            print(f"  {share:6.1%}  {function}")


def check_args(args: Args):
    check_flags(args, non_negative=("top",))
    if not args.profiles:
        raise UserError("--profiles: give at least one py-spy raw profile")
    missing = [p for p in args.profiles if not os.path.exists(p)]
    if missing:
        raise UserError(f"--profiles: {missing[0]} does not exist")


if __name__ == "__main__":
    run_command(main, parse_args(Args), check_args)
