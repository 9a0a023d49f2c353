"""What the whole instrument costs: the process-minutes of every suite's runs and of the studies a suite's command made into
a folder of their own (suites.STUDY_OUT), each run counted once (a cell two suites share ran once), from the committed runs.csv
files; written to results/cost.json, which README's cost line is generated from.

    python -m experiments.cost

A suite whose grid is unfinished (its report written before all its runs had finished) is counted once it has finished; its
runs so far are listed apart (unfinished_suites).
"""

import csv
import glob
import os
import sys
from dataclasses import dataclass

from common.cli import parse_args, run_command
from common.outputs import claim, command_line, regenerates, write_json
from experiments.report import pack_key, unfinished
from experiments.suites import ROOT, STUDY_OUT, SUITE_OUT

TARGET_PROCESS_MINUTES = 300  # the speed issue's goal for the suites it was filed against
TARGET_SUITES = ("paper", "sparse", "teacher", "continuous", "controls", "tuning")  # those suites; MiniGrid's and MuJoCo's came after
assert set(TARGET_SUITES) <= set(SUITE_OUT)


@dataclass
class Args:
    out: str = "results/cost.json"
    """where the sums go (JSON), with the command that made them (an existing file only if this same command made it)"""
    overwrite: bool = False
    """replace an existing --out that another command made"""


def pack_seconds(path: str) -> dict:
    """{process: its wall seconds} of a runs.csv: a pack's runs share one process, counted once (report.pack_key)."""
    with open(path, newline="") as f:
        return {pack_key(r): float(r["seconds"]) for r in csv.DictReader(f)}


def main(args: Args) -> dict:
    suites, every, targeted, running = {}, {}, {}, {}
    for suite, folder in {**SUITE_OUT, **STUDY_OUT}.items():
        for path in glob.glob(os.path.join(ROOT, folder, "runs.csv")):
            packs = pack_seconds(path)
            if unfinished(os.path.join(ROOT, folder)):  # counted once its grid has finished: its runs so far apart
                running[suite] = round(sum(packs.values()) / 60, 1)
            else:
                suites[suite] = round(sum(packs.values()) / 60, 1)
                every.update(packs)
                if suite in TARGET_SUITES:
                    targeted.update(packs)
    value = dict(command=args.command, suites=suites, process_minutes=round(sum(every.values()) / 60, 1),
                 summed_over_reports=round(sum(suites.values()), 1), target_suites=", ".join(TARGET_SUITES),
                 target_suites_process_minutes=round(sum(targeted.values()) / 60, 1),
                 target_suites_unfinished=", ".join(s for s in TARGET_SUITES if s not in suites) or "none",
                 target_process_minutes=TARGET_PROCESS_MINUTES,
                 studies_beside=", ".join(STUDY_OUT) or "none",
                 unfinished_suites=running)
    write_json(args.out, value, args.replace, indent=1)
    print(f"{value['process_minutes']} process-minutes, each run counted once ({value['summed_over_reports']} summed over the reports)")
    return value


def check_args(args: Args):
    args.out = args.out if os.path.isabs(args.out) else os.path.join(ROOT, args.out)
    args.command = command_line("python -m experiments.cost", sys.argv[1:])
    args.replace = args.overwrite or regenerates(args.out, args.command)
    claim([args.out], args.replace)


if __name__ == "__main__":
    run_command(main, parse_args(Args), check_args)
