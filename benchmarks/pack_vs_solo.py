"""The paper grid in packs beside the same grid run solo: per seed, the training episodes' metrics of each method.

The solo runs are the grid an earlier version committed (one process a run, 5 seeds, on the same CPU model; the code of
that version gives the same episodes bit for bit as today's with one seed, a test holds); the packs are today's grid
(several seeds a process). JSRL is left out: its curriculum's rule changed in between.

    python benchmarks/pack_vs_solo.py    # -> results/pack_vs_solo.md and .json, from committed files only (or into a folder given)
"""

import csv
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from common.outputs import claim, regenerates, write_file, write_json  # noqa: E402
from experiments.stats import mann_whitney_p  # noqa: E402

SOLO = os.path.join(ROOT, "results", "paper", "solo_5_seeds_runs.csv")  # results/runs.csv at 3b5cdb4
PACKS = os.path.join(ROOT, "results", "paper", "runs.csv")
METHODS = ("ppo", "prm", "physics", "prm+physics", "pbrs", "kickstart")
COMMAND = "python benchmarks/pack_vs_solo.py"


def main(out_dir: str = os.path.join(ROOT, "results")):
    solo = {(r["method"], int(r["seed"])): r for r in csv.DictReader(open(SOLO))}
    packs = {(r["method"], int(r["seed"])): r for r in csv.DictReader(open(PACKS))}
    seeds = sorted({seed for _, seed in solo})
    lines = ["# The paper grid in packs and solo", "",
             f"Command: `python benchmarks/pack_vs_solo.py`, from `{os.path.relpath(SOLO, ROOT)}` (solo, one process a run) and "
             f"`{os.path.relpath(PACKS, ROOT)}` (packs of 5 seeds a process). Training episodes' raw return, the mean of the last 100, "
             "per seed; the episode count; and whether the two runs' episodes are the same to the digit.", "",
             "| method | seed | solo: final (last 100) | packed | solo: episodes | packed | the same run |",
             "|---|---|---|---|---|---|---|"]
    summary, same_count = {}, 0
    for m in METHODS:
        a = np.array([float(solo[(m, s)]["final_100_return"]) for s in seeds])
        b = np.array([float(packs[(m, s)]["final_100_return"]) for s in seeds])
        for s, x, y in zip(seeds, a, b, strict=True):
            same = solo[(m, s)]["episodes"] == packs[(m, s)]["episodes"] and abs(x - y) < 1e-6
            same_count += int(same)
            lines.append(f"| {m} | {s} | {x:.1f} | {y:.1f} | {solo[(m, s)]['episodes']} | {packs[(m, s)]['episodes']} "
                         f"| {'yes' if same else 'no'} |")
        summary[m] = dict(solo=f"{a.mean():.1f} ± {a.std(ddof=1):.1f}", packed=f"{b.mean():.1f} ± {b.std(ddof=1):.1f}",
                          p=mann_whitney_p(a, b))
    runs = len(METHODS) * len(seeds)
    lines += ["", f"{same_count} of {runs} runs are the same run in a pack as solo. Over the seeds (mean ± sample std; the exact "
              "Mann-Whitney p of solo against packed, uncorrected, a check that the two agree in distribution):", "",
              "| method | solo | packed | p |", "|---|---|---|---|"]
    lines += [f"| {m} | {v['solo']} | {v['packed']} | {v['p']:.3f} |" for m, v in summary.items()]
    table, values = os.path.join(out_dir, "pack_vs_solo.md"), os.path.join(out_dir, "pack_vs_solo.json")
    replace = regenerates(values, COMMAND)  # its own table, from the committed runs; never another file of that name
    claim([table, values], replace)
    write_file(table, "\n".join(lines) + "\n", replace)
    write_json(values, dict(command=COMMAND, same_runs=same_count, runs=runs, methods=summary), replace, indent=1)
    print("\n".join(lines))


if __name__ == "__main__":
    if len(sys.argv) > 2 or (len(sys.argv) == 2 and not os.path.isdir(sys.argv[1])):
        print(f"error: give at most one existing folder for the outputs, not {' '.join(sys.argv[1:])}", file=sys.stderr)
        sys.exit(2)
    main(*sys.argv[1:2])
