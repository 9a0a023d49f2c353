"""reproduce.py and the experiment layer: planning, a tiny grid end to end, resume, failures, the statistics, the committed
archive (a report rewritten from it alone), what no command may destroy, the lock, stopping, and the Ray path."""

import contextlib
import csv
import io
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

import reproduce
from common.cli import RunError, UserError
from experiments import collect, readme, sections, stats, store, studies, suites, tables
from experiments.report import grid_of
from tests.helpers import TINY_SUITES, run_in_process, run_pids, run_script

TINY = ["--methods", "ppo", "prm", "--seeds", "1", "2", "--total-timesteps", "2048", "--workers", "2", "--bootstrap-resamples", "200"]


TUNED = {  # what the tuning suite reads from results/tuning/*.json
    "prm": {"alpha": 2.5}, "kickstart": {"kick-coef": 1.5, "kick-decay-fraction": 0.4, "teacher-temperature": 0.05},
    "jsrl": {"jsrl-tolerance": 0.1, "curriculum-stages": 7, "guide-steps": 50, "jsrl-eval-episodes": 3}}


def suite_args(suite="paper", **overrides):
    args = suites.resolve_suite(reproduce.Args(suite=suite, **overrides))
    args.tuned = TUNED if suite == "tuning" else {}
    return args


# ------------------------------------------------------------------ the suites as data


def test_the_tuning_suite_scores_every_default_and_tuned_cell_again_at_its_confirmation_seeds(capsys):
    args = suite_args("tuning", confirmation_seeds=suites.CONFIRMATION_SEEDS)
    cells = suites.plan_cells(args)
    assert len(cells) == len(args.methods) + len(args.tuned)  # each method's default and its tuned cell
    for cell in cells:
        assert suites.cell_seeds(cell, args.seeds) == list(suites.SEEDS) + list(suites.CONFIRMATION_SEEDS)
    assert not set(suites.CONFIRMATION_SEEDS) & (set(suites.SEEDS) | set(suites.TUNING_SEEDS))
    assert suite_args("tuning").confirmation_seeds == suites.CONFIRMATION_SEEDS and suite_args("paper").confirmation_seeds == ()
    assert "confirmation_seeds" in grid_of(args) and "confirmation_seeds" not in grid_of(suite_args("tuning", confirmation_seeds=()))
    code, err = run_in_process(reproduce, ["--suite", "tuning", "--report-only", "--confirmation-seeds", "1", "21"], capsys)
    assert code == 2 and "--confirmation-seeds must be distinct and apart from --seeds" in err, err

@pytest.mark.parametrize("suite", list(suites.SUITE_TASKS))
def test_every_suite_plans_each_cell_once_and_each_run_once(suite):
    args = suite_args(suite)
    cells, runs = suites.plan_cells(args), suites.plan_runs(args)
    assert len({(c.task.name, c.key) for c in cells}) == len(cells)
    assert len({r.name for r in runs}) == len(runs) == sum(len(suites.cell_seeds(c, suites.SEEDS)) for c in cells)
    for cell in cells:  # every cell at every seed but the teacher study's side rungs and the continuous sweep, at the paper's five
        side = suite == "teacher" and any(f"_step{rung}.pt" in str(cell.teacher) for rung in (10_000, 300_000))
        side |= suite == "continuous" and cell not in suites.base_cells(args)
        confirm = list(suites.CONFIRMATION_SEEDS) if suite == "tuning" else []  # and the tuning suite's confirmation seeds
        assert suites.cell_seeds(cell, suites.SEEDS) == list(suites.PAPER_SEEDS if side else suites.SEEDS) + confirm, cell.key
    for run in runs:
        assert f"--seed {run.seed} " in " ".join(run.command) and run.name.endswith(f"__seed{run.seed}")
        assert f"--env-id {run.cell.task.env_id}" in " ".join(run.command)
        assert ("--reward-mode delayed" in " ".join(run.command)) == (run.cell.task.reward_mode == "delayed")
        if run.cell.spec.uses_teacher:
            assert f"--teacher {run.cell.teacher_file}" in " ".join(run.command)
            assert os.path.exists(os.path.join(suites.ROOT, run.cell.teacher_file))


@pytest.mark.parametrize("suite", list(suites.SUITE_TASKS))
def test_every_cell_a_suite_runs_passes_its_scripts_own_flag_check(suite, monkeypatch, capsys):
    """Each cell's command (the committed studies' tuned flags included) parses and passes its script's check_args, in this
    process and without running: so README's suite commands can run only some of their methods end to end (CI's time)."""
    import importlib

    from common import cli

    args = suites.resolve_suite(reproduce.Args(suite=suite))
    args.tuned = studies.load_tuned(args) if suite == "tuning" else {}
    monkeypatch.chdir(suites.ROOT)
    refused = []
    for cell in suites.plan_cells(args):
        script, *argv = cell.command(suites.cell_seeds(cell, args.seeds)[0])
        module = importlib.import_module(script[:-3].replace("/", "."))
        try:  # by the script's own parser: dqn_jsrl.py's takes --env-id's preset as its defaults
            parsed = module.parse_with_preset(argv) if hasattr(module, "parse_with_preset") else cli.parse_args(module.Args, argv)
            module.check_args(parsed)
        except (SystemExit, UserError) as e:
            refused.append(f"{cell.task.name} {cell.key}: {e} {capsys.readouterr().err.strip()}")
    assert not refused, "\n".join(refused)


def test_the_report_header_counts_the_confirmation_seeds_in_its_grid_and_its_smallest_p():
    from types import SimpleNamespace

    from experiments.report import header

    args = suite_args("tuning", seeds=(1, 2), confirmation_seeds=(21,))
    cells = suites.plan_cells(args)
    runs = [cell.run(seed) for cell in cells for seed in suites.cell_seeds(cell, args.seeds)]
    ctx = SimpleNamespace(seeds=2, cells=cells, runs=runs, rows=[], args=args, family=[], grid_seconds=None,
                          made={"command": "reproduce.py --suite tuning", "code_version": "x"})
    text = "\n".join(header(ctx, "title"))
    assert f"- grid: {len(cells)} cells x 3 seeds (1, 2, 21): {len(runs)} runs, 0 finished" in text
    assert "bootstrap over the 3 seeds a side" in text and "the smallest p 3 runs against 3 can give is 0.1" in text
    ctx.args = suite_args("teacher")  # its side cells at the paper's five seeds: the rest at all ten
    ctx.cells = suites.plan_cells(ctx.args)
    ctx.runs = [cell.run(seed) for cell in ctx.cells for seed in suites.cell_seeds(cell, ctx.args.seeds)]
    assert f"cells x 10 seeds ({', '.join(map(str, suites.SEEDS))}), or the fewer a cell names" in "\n".join(header(ctx, "title"))


def test_a_cell_two_suites_share_is_one_set_of_runs_with_one_command():
    commands = {}
    for suite in suites.SUITE_TASKS:
        for run in suites.plan_runs(suite_args(suite)):
            assert commands.setdefault(run.name, run.command) == run.command, run.name
    paper = {r.name for r in suites.plan_runs(suite_args())}
    teacher = {r.name for r in suites.plan_runs(suite_args("teacher"))}
    controls = {r.name for r in suites.plan_runs(suite_args("controls"))}
    assert "LunarLander-v3__prm__seed42" in paper & teacher & controls
    assert "MountainCar-v0__pbrs__seed42" in controls & {r.name for r in suites.plan_runs(suite_args("sparse"))}


def test_cell_keys_say_what_differs_from_the_method_alone():
    lunar = suites.LUNAR
    assert suites.Cell("prm", lunar, 200_000).key == "prm"
    assert suites.Cell("prm", lunar, 200_000, 0.3, suites.ladder_teacher(100_000)).key == "prm__step100000__alpha0.3"
    assert suites.Cell("ppo", lunar, 1_000_000).key == "ppo__1000k"
    assert suites.Cell("prm", suites.PENDULUM, 200_000, 1.0, None, ("--regret-action", "mean")).key == "prm__regret-action-mean"
    assert suites.Cell("pbrs", lunar, 200_000, 1.0, None, ("--reward-scale", "2")).key == "pbrs__reward-scale2"
    assert suites.Cell("ppo", lunar, 200_000, 0.3).key == "ppo"  # alpha is no flag of PPO's


def test_the_teacher_study_runs_its_long_runs_first_and_sweeps_alpha_with_two_teachers():
    args = suite_args("teacher")
    cells = suites.plan_cells(args)
    assert cells[0].key == "ppo__1000k" and cells[0].steps == args.matched_budget_steps
    shipped = sorted(c.alpha for c in cells if c.method == "prm" and c.teacher_file == suites.shipped_teacher(suites.LUNAR))
    weak = sorted(c.alpha for c in cells if c.method == "prm" and c.teacher_file == suites.ladder_teacher(suites.WEAK_RUNG))
    assert shipped == list(suites.ALPHAS) and weak == list(suites.WEAK_ALPHAS)
    for rung in suites.LADDER_RUNGS:
        assert {c.method for c in cells if c.teacher_file == suites.ladder_teacher(rung) and c.alpha == 1.0} == {"prm", "pbrs", "kickstart"}


def test_the_continuous_suite_sweeps_alpha_with_each_way_of_charging_the_regret():
    cells = [c for c in suites.plan_cells(suite_args("continuous")) if c.method == "prm"]
    for task in (suites.LUNAR_CONTINUOUS, suites.PENDULUM):
        for options in suites.REGRET_OPTIONS.values():
            assert sorted(c.alpha for c in cells if c.task == task and c.flags == options) == list(suites.CONTINUOUS_ALPHAS)


@pytest.mark.slow
def test_unknown_method_and_continuous_methods_without_a_script_are_refused_in_one_line(capsys):
    result = run_script("reproduce.py", "--methods", "magic", "--report-only")
    assert result.returncode == 2 and result.stderr.strip() == "error: unknown method 'magic'; choose from " + ", ".join(suites.METHODS)
    code, err = run_in_process(reproduce, ["--suite", "continuous", "--methods", "ppo", "jsrl", "--report-only"], capsys)
    assert code == 2 and "jsrl has no continuous-action script" in err


def test_a_missing_optional_dependency_is_refused_before_any_run(tmp_path, monkeypatch, capsys):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name in ("stable_baselines3", "ray") else real(name, *a))
    folders = ["--runs-dir", str(tmp_path / "runs"), "--out-dir", str(tmp_path / "out")]
    code, err = run_in_process(reproduce, ["--methods", "ppo", "sb3-ppo", *folders], capsys)
    assert code == 2 and "sb3-ppo needs stable_baselines3: pip install -e .[bench] (nothing was run)" in err
    code, err = run_in_process(reproduce, ["--ray", "127.0.0.1:1", *folders], capsys)
    assert code == 2 and "--ray needs ray" in err
    assert not (tmp_path / "runs").exists() and not (tmp_path / "out").exists()


# ------------------------------------------------------------------ statistics


def test_iqm_and_probability_of_improvement_match_their_definitions():
    iqm, (low, high) = stats.iqm_with_ci(np.array([1.0, 2.0, 3.0, 4.0, 100.0, -50.0, 2.5, 3.5]), 2000)
    assert iqm == pytest.approx(np.mean([2.0, 2.5, 3.0, 3.5]))  # the middle half of 8 runs
    assert low <= iqm <= high
    x, y = np.array([3.0, 4.0, 5.0]), np.array([1.0, 4.0, 2.0])
    poi, (low, high) = stats.probability_of_improvement(x, y, 2000)
    assert poi == pytest.approx(7.5 / 9)  # pairs (x > y) + ties / 2: (2 + 2.5 + 3) / 9
    assert 0 <= low <= poi <= high <= 1


def enumerated_p(x, y) -> float:
    """The exact two-sided p by hand: |U - nm/2| over every split of the pooled runs, ties counted half."""
    import itertools

    x, y = np.asarray(x, float), np.asarray(y, float)
    pooled, n = np.concatenate([x, y]), len(x)

    def u(a, b):
        return ((a[:, None] > b[None, :]) + 0.5 * (a[:, None] == b[None, :])).sum()

    center, observed = n * len(y) / 2, abs(u(x, y) - n * len(y) / 2)
    splits = [np.isin(np.arange(len(pooled)), c) for c in itertools.combinations(range(len(pooled)), n)]
    return float(np.mean([abs(u(pooled[s], pooled[~s]) - center) >= observed - 1e-9 for s in splits]))


def test_the_exact_mann_whitney_p_is_the_enumeration_with_ties_too():
    rng = np.random.default_rng(0)
    cases = [([4.0, 5.0, 6.0], [1.0, 2.0, 3.0]), (np.arange(5.0) + 10, np.arange(5.0)), ([1.0, 1.0, 2.0], [1.0, 1.0, 2.0]),
             ([-200.0] * 5, [-200.0] * 4 + [-199.0]), ([1.0, 2.0, 2.0, 3.0, 5.0], [2.0, 2.0, 4.0, 4.0, 1.0])]
    cases += [(rng.normal(size=5).round(1), rng.normal(size=5).round(1) + 0.5) for _ in range(4)]  # rounded: ties
    for x, y in cases:
        assert stats.mann_whitney_p(x, y) == pytest.approx(enumerated_p(x, y)), (x, y)
    assert stats.mann_whitney_p(np.arange(5.0) + 10, np.arange(5.0)) == pytest.approx(stats.smallest_p(5, 5)) == pytest.approx(2 / 252)
    assert stats.smallest_p(10, 10) == pytest.approx(2 / 184756)


def test_the_exact_p_is_scipys_over_every_permutation_and_counts_twenty_runs_against_twenty():
    from scipy import stats as scipy_stats

    rng = np.random.default_rng(1)
    for trial in range(60):  # small samples, most with ties: the same p as scipy's enumeration, to the last bit
        x, y = rng.integers(0, 4, rng.integers(2, 7)).astype(float), rng.integers(0, 5, rng.integers(2, 7)).astype(float)
        if len(set(np.concatenate([x, y]))) > 1:
            every = scipy_stats.PermutationMethod(n_resamples=np.inf)
            assert stats.mann_whitney_p(x, y) == scipy_stats.mannwhitneyu(x, y, method=every).pvalue, (x, y)
    x, y = rng.normal(size=20), rng.normal(size=20) + 1.0  # C(40, 20) splits, beyond enumeration; no ties: scipy's exact p
    assert stats.mann_whitney_p(x, y) == pytest.approx(scipy_stats.mannwhitneyu(x, y, method="exact").pvalue, rel=1e-9)
    assert stats.mann_whitney_p(np.arange(20.0) + 20, np.arange(20.0)) == pytest.approx(stats.smallest_p(20, 20), rel=1e-9)


def test_holm_by_hand_and_a_family_counts_each_comparison_once():
    assert stats.holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert stats.holm([0.5, 0.001]) == pytest.approx([0.5, 0.002])
    family = stats.Family(200)
    a, b = [1.0, 2.0, 3.0], [4.0, 5.0, 6.0]
    assert family.add(a, b, "a vs b") == family.add(a, b, "again") and len(family) == 1
    family.add(b, [0.0, 0.5, 0.7], "b vs c")
    family.adjust()
    assert [item["p_holm"] for item in family.items] == pytest.approx([min(1, 2 * item["p"]) for item in family.items])


def test_a_null_is_not_distinguishable_and_censored_times_carry_no_spread():
    item = dict(poi=0.6, ci=(0.3, 0.9), p=0.4, p_holm=0.8)
    assert tables.fmt_comparison(item).startswith("not distinguishable (P = 0.60 [0.30, 0.90], p = 0.400 (Holm 0.800)")
    assert tables.verdict(item, "PRM", "PPO") == "PRM is not distinguishable from PPO"
    assert tables.verdict(dict(item, poi=0.1, p_holm=0.01), "PRM", "PPO") == "PRM ends below PPO"
    rows = [dict(t=100_000, s=True), dict(t=120_000, s=True), dict(t=200_704, s=False)]
    assert tables.fmt_solve(rows, "t", "s", 1000, "k") == "2/3 solved, those at 110k; the rest censored at 201k"
    assert "±" not in tables.fmt_solve(rows, "t", "s", 1000, "k")
    assert tables.fmt_solve(rows[:2], "t", "s", 1000, "k") == "110k ± 14k (2/2)"
    assert tables.fmt_solve(rows[2:], "t", "s", 1000, "k") == "0/1 solved (censored at 201k)"
    assert tables.fmt_mean_std([1.0, 2.0, 3.0, 4.0]) == "2.5 ± 1.3" and tables.fmt_ci(1.0, 1.0) == "[1.00, 1.00] (degenerate)"


def test_a_time_to_solve_at_the_first_possible_read_out_is_marked_an_upper_bound():
    earliest = suites.EVAL_WINDOW * suites.EVAL_INTERVAL
    rows = [dict(eval_solved=True, eval_steps_to_solve=earliest), dict(eval_solved=True, eval_steps_to_solve=earliest + 10_240),
            dict(eval_solved=False, eval_steps_to_solve=200_704)]
    assert sections.first_read_out_note(rows) == f"; 1 at the first possible read-out ({earliest / 1000:.0f}k), an upper bound"
    assert sections.first_read_out_note(rows[1:]) == ""


def test_env_steps_to_solve_reads_the_step_of_the_solving_episode():
    returns = np.array([0.0] * 150 + [300.0] * 100)  # solved at episode 217 (see test_metrics)
    steps = np.arange(1, 251) * 10
    assert collect.steps_to_solve(returns, steps, 5000, 200, 100) == (2170, True)
    assert collect.steps_to_solve(np.zeros(250), steps, 5000, 200, 100) == (5000, False)  # censored at the run's steps


def test_the_matched_budget_read_off_and_the_break_even_of_a_noisy_curve():
    evaluations = {10: np.array([1.0, 2.0]), 20: np.array([3.0, 5.0]), 30: np.array([7.0]), 40: np.array([9.0, 11.0])}
    assert collect.return_at_budget(evaluations, 35) == (pytest.approx(18 / 5), False)  # the last 3 at or before the budget
    assert collect.return_at_budget(evaluations, 30) == (pytest.approx(18 / 5), False)
    value, censored = collect.return_at_budget(evaluations, 29)
    assert np.isnan(value) and not censored  # before 3 evaluations there is nothing to read
    assert collect.return_at_budget(evaluations, 41) == (pytest.approx(35 / 5), True)  # past the run's end: censored
    curve = [(10, float("nan")), (20, 5.0), (30, 12.0), (40, 8.0), (50, 15.0), (60, 20.0)]
    assert collect.break_even(curve, 10.0) == (30, 50)  # reached at 30, dips at 40, above for good from 50
    assert collect.break_even(curve, 25.0) == (None, None) and collect.break_even(curve, 18.0) == (60, 60)
    assert collect.break_even([(10, 30.0), (20, 5.0)], 10.0) == (10, None)  # reached, but not there at the end


def test_speed_headline_is_the_median_of_within_repeat_ratios():
    sys.path.insert(0, os.path.join(suites.ROOT, "benchmarks"))
    import speed

    results = {"peer": [{"sps": 100}, {"sps": 200}, {"sps": 100}], "ours": [{"sps": 400}, {"sps": 500}, {"sps": 300}]}
    assert speed.within_repeat_ratios(results, "ours", "peer") == [4.0, 2.5, 3.0]  # a ratio of medians would say 4.0


def test_profile_shares_count_each_function_once_a_sample_and_the_main_thread_only(tmp_path):
    sys.path.insert(0, os.path.join(suites.ROOT, "benchmarks"))
    import lzma

    import profile_shares

    stacks = ["<module> (ppo_prm.py:1);main (ppo_prm.py:9);step (env.py:3);step (env.py:3) 6",  # a recursion counts once
              "<module> (ppo_prm.py:1);main (ppo_prm.py:9);backward (graph.py:5) 2",
              "run (threading.py:1);wait (threading.py:2) 90"]  # the writer thread: not the run's
    with lzma.open(tmp_path / "p.txt.xz", "wt") as f:
        f.write("\n".join(stacks) + "\n")
    total, shares = profile_shares.inclusive_shares(str(tmp_path / "p.txt.xz"), ("ppo_prm.py",))
    assert total == 8 and shares["step"] == 0.75 and shares["backward"] == 0.25 and shares["main"] == 1.0 and "wait" not in shares


# ------------------------------------------------------------------ the archive and the README blocks


def test_the_archive_is_written_reproducibly_and_reads_back(tmp_path):
    for name in ("b__seed1", "a__seed2"):
        (tmp_path / "runs" / name).mkdir(parents=True)
        (tmp_path / "runs" / name / "episodes.csv").write_text(f"episode\n{name}\n")
        (tmp_path / "runs" / name / "events.out.tfevents.1").write_text("not kept")
    store.write_archive(str(tmp_path / "one.tar.xz"), str(tmp_path / "runs"), ["b__seed1", "a__seed2"])
    store.write_archive(str(tmp_path / "two.tar.xz"), str(tmp_path / "runs"), ["a__seed2", "b__seed1"])
    assert (tmp_path / "one.tar.xz").read_bytes() == (tmp_path / "two.tar.xz").read_bytes()
    assert store.archive_names(str(tmp_path / "one.tar.xz")) == {"a__seed2", "b__seed1"}
    folder = store.extract_archive(str(tmp_path / "one.tar.xz"))
    assert open(os.path.join(folder, "a__seed2", "episodes.csv")).read() == "episode\na__seed2\n"
    assert not os.path.exists(os.path.join(folder, "a__seed2", "events.out.tfevents.1"))


def test_a_readme_block_is_its_template_filled_from_the_values(tmp_path, monkeypatch):
    (tmp_path / "experiments" / "readme").mkdir(parents=True)
    (tmp_path / "results" / "x").mkdir(parents=True)
    (tmp_path / "experiments" / "readme" / "x.md").write_text("PRM ends at {{a}}.\n")
    (tmp_path / "results" / "x" / "values.json").write_text('{"a": "234.2 ± 19.4"}')
    (tmp_path / "README.md").write_text("intro\n<!-- results:x -->\nstale\n<!-- /results:x -->\nend\n")
    monkeypatch.setattr(readme, "ROOT", str(tmp_path))
    monkeypatch.setattr(readme, "README", str(tmp_path / "README.md"))
    monkeypatch.setattr(readme, "TEMPLATES", str(tmp_path / "experiments" / "readme"))
    assert readme.differing() == ["x"]
    readme.update()
    assert (tmp_path / "README.md").read_text() == "intro\n<!-- results:x -->\nPRM ends at 234.2 ± 19.4.\n<!-- /results:x -->\nend\n"
    assert readme.differing() == []


def test_a_readme_block_reads_a_benchmarks_json_its_nested_keys_joined_and_formatted(tmp_path, monkeypatch):
    (tmp_path / "experiments" / "readme").mkdir(parents=True)
    (tmp_path / "results").mkdir()
    (tmp_path / "experiments" / "readme" / "b.md").write_text("{{headline:x10:ratio|.2f}}x at {{cpu}}\n")
    (tmp_path / "results" / "b.json").write_text('{"cpu": "Xeon", "headline": {"x10": {"ratio": 2.2049}}}')
    monkeypatch.setattr(readme, "ROOT", str(tmp_path))
    monkeypatch.setattr(readme, "TEMPLATES", str(tmp_path / "experiments" / "readme"))
    assert readme.render("b") == "2.20x at Xeon\n"
    (tmp_path / "experiments" / "readme" / "b.md").write_text("{{headline:x5:ratio|.2f}}\n")
    with pytest.raises(UserError, match="results/b.json lacks: headline:x5:ratio"):
        readme.render("b")


def test_a_block_that_cannot_be_rendered_leaves_readme_as_it_was(tmp_path, monkeypatch):
    (tmp_path / "experiments" / "readme").mkdir(parents=True)
    (tmp_path / "experiments" / "readme" / "x.md").write_text("{{a}}\n")
    readme_text = "intro\n<!-- results:x -->\nold\n<!-- /results:x -->\n"
    (tmp_path / "README.md").write_text(readme_text)
    monkeypatch.setattr(readme, "ROOT", str(tmp_path))
    monkeypatch.setattr(readme, "README", str(tmp_path / "README.md"))
    monkeypatch.setattr(readme, "TEMPLATES", str(tmp_path / "experiments" / "readme"))
    with pytest.raises(UserError, match="values.json is missing"):
        readme.main(readme.Args())
    assert (tmp_path / "README.md").read_text() == readme_text


def bare_numbers(text: str) -> list:
    """Numbers typed into a text rather than filled in: digits not inside a {{placeholder}} or a name (LunarLander-v3)."""
    import re

    text = re.sub(r"\{\{[^{}]*\}\}", "", text)
    text = re.sub(r"`[^`]*`", "", text)  # commands and file names
    return re.findall(r"(?<![\w.-])\d[\d,.]*(?![\w])", text)


def test_no_template_types_a_number_of_its_own():
    import glob

    templates = glob.glob(os.path.join(suites.ROOT, "experiments", "readme", "*.md"))
    templates += glob.glob(os.path.join(suites.ROOT, "results", "*", "discussion.md"))
    for path in templates:
        assert bare_numbers(open(path).read()) == [], path
    assert bare_numbers("PRM ends at 234.2 on LunarLander-v3, {{x:1}}") == ["234.2"]


def test_readme_shows_every_block_as_the_committed_values_give_it():
    assert readme.differing() == []


# ------------------------------------------------------------------ a tiny grid end to end


@pytest.mark.slow
@pytest.mark.parametrize("suite", ["continuous"])  # its sections hold both that once failed: the aggregates, the regret sweep
def test_a_multi_task_suite_reports_with_ppo_alone(suite, tmp_path):
    """No teacher-using cell: the sections that need one (aggregates, sweeps) are left out, not a traceback."""
    result = run_script("reproduce.py", "--suite", suite, "--methods", "ppo", "--seeds", "1", "--total-timesteps", "1024",
                        "--workers", "2", "--bootstrap-resamples", "100", "--runs-dir", str(tmp_path / "runs"),
                        "--out-dir", str(tmp_path / "out"))
    assert result.returncode == 0, result.stderr + result.stdout
    report = (tmp_path / "out" / "report.md").read_text()
    assert report.startswith(f"# {reproduce.TITLES[suite]}") and "| PPO (baseline) |" in report


@pytest.mark.slow
def test_tiny_grid_end_to_end_then_resume_reruns_only_the_removed_run_and_an_unfinished_grid_resumes_from_its_archive(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "out"
    first = run_script("reproduce.py", *TINY, "--runs-dir", str(runs), "--out-dir", str(out))
    assert first.returncode == 0, first.stderr + first.stdout
    assert "0 of 4 runs already finished; running 4" in first.stdout
    report = (out / "report.md").read_text()
    assert "| PPO (baseline) |" in report and "| PPO + PRM (regret) |" in report and "(student_alone.png)" in report
    assert (out / "student_alone.png").stat().st_size > 1000 and (out / "runs.tar.xz").exists() and (out / "values.json").exists()
    rows = (out / "runs.csv").read_text().strip().splitlines()
    assert len(rows) == 5 and rows[0].startswith("task,cell,method,seed,alpha,teacher,episodes,episodes_to_solve,solved")
    packs = {}  # each cell's two seeds share a process: its CPU-seconds once
    for r in csv.DictReader(io.StringIO((out / "runs.csv").read_text())):
        assert float(r["cpu_seconds"]) > 0
        packs[(r["cell"], r["seconds"])] = max(packs.get((r["cell"], r["seconds"]), 0.0), float(r["cpu_seconds"]))
    assert len(packs) == 2 and f"and {sum(packs.values()) / 60:.1f} CPU-minutes (user + system)\n" in report  # all runs: no "over"
    kept = (runs / "LunarLander-v3__ppo__2k__seed1" / "episodes.csv").stat().st_mtime_ns
    shutil.rmtree(runs / "LunarLander-v3__prm__2k__seed2")
    second = run_script("reproduce.py", *TINY, "--runs-dir", str(runs), "--out-dir", str(out))
    assert second.returncode == 0, second.stderr
    assert "3 of 4 runs already finished; running 1" in second.stdout
    assert (runs / "LunarLander-v3__ppo__2k__seed1" / "episodes.csv").stat().st_mtime_ns == kept  # a finished run is not rerun
    assert "other code versions" not in second.stderr
    summary = runs / "LunarLander-v3__ppo__2k__seed2" / "summary.json"
    summary.write_text(summary.read_text().replace('"code_version": "', '"code_version": "older-'))
    third = run_script("reproduce.py", *TINY, "--runs-dir", str(runs), "--out-dir", str(out))
    assert third.returncode == 0, third.stderr
    assert "1 finished run(s) (LunarLander-v3__ppo__2k__seed2) were made by other code versions" in third.stderr  # reused, but said
    for seed in (1, 2):  # runs made before a summary recorded its process's CPU: none counted for them, and the report says so
        path = runs / f"LunarLander-v3__ppo__2k__seed{seed}" / "summary.json"
        path.write_text(json.dumps({k: v for k, v in json.loads(path.read_text()).items() if k != "cpu_seconds"}))
    older = run_script("reproduce.py", *TINY, "--report-only", "--runs-dir", str(runs), "--out-dir", str(tmp_path / "older"))
    assert older.returncode == 0, older.stderr
    assert "CPU-minutes (user + system) over the 2 runs that record it" in (tmp_path / "older" / "report.md").read_text()
    # a session ends with PPO's two runs finished and PRM's not begun: their report commits them, and a fresh clone resumes from it
    shutil.rmtree(out)
    for seed in (1, 2):
        shutil.rmtree(runs / f"LunarLander-v3__prm__2k__seed{seed}")
    partial = run_script("reproduce.py", *TINY, "--report-only", "--runs-dir", str(runs), "--out-dir", str(out))
    text = (out / "report.md").read_text()
    assert partial.returncode == 0 and ": 4 runs, 2 finished" in text and "**unfinished**: 2 of the grid's 4 runs" in text, partial.stderr
    assert "**not yet run** LunarLander-v3 prm__2k, all 2 seeds" in text and "missing run" not in text
    assert len(store.archive_names(str(out / "runs.tar.xz"))) == 2
    shutil.rmtree(runs)  # the next session's fresh clone: only what was committed
    resumed = run_script("reproduce.py", *TINY, "--runs-dir", str(runs), "--out-dir", str(out))
    assert resumed.returncode == 0, resumed.stderr
    assert "2 finished runs of an unfinished grid restored" in resumed.stdout
    assert "2 of 4 runs already finished; running 2" in resumed.stdout
    assert ": 4 runs, 4 finished" in (out / "report.md").read_text() and len(store.archive_names(str(out / "runs.tar.xz"))) == 4
    # a finished grid's archive is the data behind its report, not a cache: its suite's command runs it again
    args = reproduce.Args(methods=("ppo", "prm"), seeds=(1, 2), total_timesteps=2048, out_dir=str(out), runs_dir=str(tmp_path / "new"))
    suites.resolve_suite(args)
    reproduce.restore_finished(suites.plan_runs(args), args)
    assert not (tmp_path / "new").exists()


@pytest.mark.slow
def test_a_report_rewritten_from_its_archive_alone_is_the_same_and_never_replaced_by_a_lesser_one(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "out"
    assert run_script("reproduce.py", *TINY, "--runs-dir", str(runs), "--out-dir", str(out)).returncode == 0
    assert run_script("reproduce.py", *TINY, "--report-only", "--runs-dir", str(runs), "--out-dir", str(out)).returncode == 0
    committed = {name: (out / name).read_text() for name in ("report.md", "runs.csv", "values.json")}
    archive = (out / "runs.tar.xz").read_bytes()
    shutil.rmtree(runs)  # a fresh clone: no runs folder, only what is committed
    again = run_script("reproduce.py", *TINY, "--report-only", "--runs-dir", str(runs), "--out-dir", str(out))
    assert again.returncode == 0 and "reading them from" in again.stdout, again.stderr
    assert (out / "runs.tar.xz").read_bytes() == archive  # read, not rewritten
    for name, text in committed.items():
        body = [line for line in text.splitlines() if not line.startswith(("- command:", "- date:"))]
        assert [line for line in (out / name).read_text().splitlines() if not line.startswith(("- command:", "- date:"))] == body, name
    # a report is replaced only by the same grid's from all its runs: not by another grid's, nor by one with a run gone
    assert run_script("reproduce.py", *TINY, "--runs-dir", str(runs), "--out-dir", str(out)).returncode == 0
    report = (out / "report.md").read_text()
    more = [*TINY, "--seeds", "1", "2", "3", "--report-only", "--runs-dir", str(runs), "--out-dir", str(out)]
    refused = run_script("reproduce.py", *more)
    assert refused.returncode == 2 and "holds the report of another grid (seeds [1, 2])" in refused.stderr, refused.stderr
    shutil.rmtree(runs / "LunarLander-v3__prm__2k__seed2")
    os.remove(out / "runs.tar.xz")  # nothing to read the missing run from
    fewer = run_script("reproduce.py", *TINY, "--report-only", "--runs-dir", str(runs), "--out-dir", str(out))
    assert fewer.returncode == 2 and "1 of this grid's runs are missing" in fewer.stderr, fewer.stderr
    assert (out / "report.md").read_text() == report
    assert run_script("reproduce.py", *more, "--overwrite").returncode == 0
    assert "**missing runs** LunarLander-v3 prm__2k, 2 of its 3 seeds: 2, 3" in (out / "report.md").read_text()
    assert "**missing run** LunarLander-v3__ppo__2k__seed3" in (out / "report.md").read_text()
    assert "**unfinished**: 3 of the grid's 6 runs are not here" in (out / "report.md").read_text()


@pytest.mark.slow
def test_a_failed_run_is_reported_and_does_not_stop_the_others(tmp_path, monkeypatch):
    broken = suites.Method("broken", ("ppo_baseline.py", "--num-steps", "-1"), False)
    monkeypatch.setitem(suites.METHODS, "broken", broken)
    args = reproduce.Args(methods=("broken", "ppo"), seeds=(1,), total_timesteps=2048, workers=2,
                          runs_dir=str(tmp_path / "runs"), out_dir=str(tmp_path / "out"), bootstrap_resamples=200)
    with pytest.raises(RunError, match="1 of 2 runs failed"):  # a grid with a failed run does not exit 0
        reproduce.main(args)
    assert (tmp_path / "out" / "runs.csv").read_text().splitlines()[1].startswith("LunarLander-v3,ppo__2k,ppo,1,")
    assert "**missing run** LunarLander-v3__broken__2k__seed1" in (tmp_path / "out" / "report.md").read_text()
    assert "--num-steps must be > 0" in (tmp_path / "runs" / "LunarLander-v3__broken__2k__seed1" / "log.txt").read_text()


def with_flags(command: list, values: dict) -> list:
    """The command with each flag's value replaced (the report reads a run's flags from its command), or the flag appended."""
    command = list(command)
    for flag, value in values.items():
        if flag in command:
            command[command.index(flag) + 1] = value
        else:
            command += [flag, value]
    return command


@pytest.mark.slow
@pytest.mark.parametrize("suite", TINY_SUITES)
def test_a_tiny_suite_runs_and_writes_every_section(tmp_path, suite, monkeypatch):
    args = reproduce.Args(suite=suite, seeds=(1, 2), total_timesteps=1024, matched_budget_steps=2048, workers=2, seeds_per_process=2,
                          runs_dir=str(tmp_path / "runs"), out_dir=str(tmp_path / "out"), bootstrap_resamples=100)
    if suite == "sparse":  # half its methods, CI's time: a guide that acts (its † rows), a clone scored alone, PRM and its alpha
        args.methods = ("ppo", "prm", "jsrl", "bc-only")
    mp = monkeypatch
    if suite in ("sparse", "continuous", "controls"):  # CI's time: the tasks the checks below name (the plans' own tests cover all)
        kept = {"sparse": ("MountainCar-v0", "LunarLander-v3-delayed"), "continuous": ("Pendulum-v1",),
                "controls": ("LunarLander-v3", "MountainCar-v0")}[suite]
        mp.setitem(suites.SUITE_TASKS, suite, tuple(t for t in suites.SUITE_TASKS[suite] if t.name in kept))
    if suite == "continuous":  # a smaller sweep: one alpha beside 1 for each way of charging the regret
        mp.setattr(suites, "CONTINUOUS_ALPHAS", (0.1, 1.0))
    if suite == "teacher":  # half its cells, CI's time: one ladder rung beside the shipped teacher, one alpha beside 1 with each
        mp.setattr(suites, "LADDER_RUNGS", (suites.WEAK_RUNG,))
        for module in (suites, studies):
            mp.setattr(module, "ALPHAS", (1.0, 3.0))
            mp.setattr(module, "WEAK_ALPHAS", (1.0, 3.0))
    command = suites.Cell.command  # rollouts of 256 steps, 2 evaluation episodes (CI's time): the cells' own flags pass their check above
    mp.setattr(suites.Cell, "command", lambda cell, seed: with_flags(command(cell, seed), {"--num-steps": "256", "--eval-episodes": "2"}))
    rows = reproduce.main(args)
    report = (tmp_path / "out" / "report.md").read_text()
    assert "missing run" not in report and len(rows) == len(suites.plan_runs(suites.resolve_suite(args)))
    expected = {"sparse": ["## The tasks and their teachers", "### MountainCar-v0", "### LunarLander-v3-delayed", "## PRM's alpha",
                           "## Training episodes"],
                "teacher": ["## The teachers", "## 1. ", "## 2. Matched budget", "Break-even", "## 3. PRM's alpha"],
                "continuous": ["### Pendulum-v1", "solved at -200", "## The regret's scale",
                               "## The continuous regret at other operating points",
                               "| PBRS, Phi(s) = Q(s, mu(s)) |", "| sampled, normalised | 0.1 | 2 |", "discrete, the paper suite's runs"],
                "controls": ["### MountainCar-v0", "PRM against PBRS x 2: alpha delta", "The teacher's Bellman residual"]}[suite]
    for text in expected:
        assert text in report, text
    assert "2 episodes a mode every evaluation" in report
    assert "Holm" in report and "the smallest p 2 runs against 2 can give is 0.333" in report
    mp.undo()
    if suite == "continuous":
        values = json.loads((tmp_path / "out" / "values.json").read_text())
        assert values["sweep:Pendulum-v1:counts"].endswith("of its 6 cells end above PPO, 0 below, 6 not distinguishable from it")


@pytest.mark.slow
def test_an_unwritable_out_dir_is_found_before_any_run(tmp_path):
    (tmp_path / "a-file").write_text("x")
    result = run_script("reproduce.py", *TINY, "--runs-dir", str(tmp_path / "runs"), "--out-dir", str(tmp_path / "a-file" / "out"))
    assert result.returncode != 0 and result.stderr.startswith("error: cannot write --out-dir"), result.stderr
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_the_generic_launcher_runs_any_command_over_seeds_and_resumes(tmp_path):
    flags = ["--command", "python ppo_baseline.py --total-timesteps 512 --num-steps 256 --eval-interval 0", "--seeds", "1", "2",
             "--seeds-per-process", "2", "--runs-dir", str(tmp_path)]
    first = run_script("-m", "experiments.launch", *flags)
    assert first.returncode == 0 and "ppo_baseline__seed2: finished" in first.stdout, first.stderr
    assert "2 of 2 runs already finished" in run_script("-m", "experiments.launch", *flags).stdout
    refused = run_script("-m", "experiments.launch", "--command", "python ppo_baseline.py --seed 3", "--runs-dir", str(tmp_path))
    assert refused.returncode == 2 and "--command must not give a seed" in refused.stderr


@pytest.mark.slow
@pytest.mark.xdist_group("ray")  # one local Ray cluster at a time (pytest -n: the same test process)
def test_grid_on_a_local_ray_cluster_gathers_the_episode_files(tmp_path, ray_address):
    result = run_script("reproduce.py", "--methods", "ppo", "--seeds", "1", "2", "--total-timesteps", "2048",
                        "--bootstrap-resamples", "200", "--ray", ray_address,
                        "--runs-dir", str(tmp_path / "runs"), "--out-dir", str(tmp_path / "out"))
    assert result.returncode == 0, result.stderr[-2000:]
    for seed in (1, 2):
        folder = tmp_path / "runs" / f"LunarLander-v3__ppo__2k__seed{seed}"
        assert (folder / "episodes.csv").read_text().startswith("episode,global_step,return,length")
        assert (folder / "summary.json").exists() and (folder / "command.txt").exists()
    assert "| PPO (baseline) |" in (tmp_path / "out" / "report.md").read_text()


# ------------------------------------------------------------------ one grid per runs folder, and stopping it


LONG = ["--methods", "ppo", "--seeds", "1", "2", "3", "--total-timesteps", "2000000", "--workers", "2", "--seeds-per-process", "1"]


def start_grid(tmp_path, *extra, grid=LONG):
    import signal

    # a shell's background jobs inherit SIGINT ignored; a user's Ctrl-C arrives with it at its default
    return subprocess.Popen([sys.executable, "reproduce.py", *grid, *extra, "--runs-dir", str(tmp_path / "runs"),
                             "--out-dir", str(tmp_path / "out")], cwd=suites.ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def wait_for(condition, timeout=60.0):
    import time

    deadline = time.time() + timeout
    while time.time() < deadline:
        if condition():
            return True
        time.sleep(0.1)
    return False


@pytest.mark.slow
@pytest.mark.parametrize("stop", ["SIGINT", "SIGTERM"])
def test_a_second_grid_is_refused_and_one_signal_stops_the_grid_and_its_runs(tmp_path, stop):
    import signal
    import time

    grid = start_grid(tmp_path)
    try:
        assert wait_for(lambda: len(run_pids(tmp_path / "runs")) == 2), "the grid did not start its runs"
        second = run_script("reproduce.py", *LONG, "--runs-dir", str(tmp_path / "runs"), "--out-dir", str(tmp_path / "out2"))
        assert second.returncode != 0 and second.stderr.strip().count("\n") == 0
        assert f"is in use by another reproduce.py (pid {grid.pid})" in second.stderr
        started = time.time()
        grid.send_signal(getattr(signal, stop))
        _, stderr = grid.communicate(timeout=30)
        assert time.time() - started < 20 and grid.returncode == 130, stderr
        assert "stopped; finished runs are kept" in stderr and "Traceback" not in stderr
        assert wait_for(lambda: not run_pids(tmp_path / "runs"), 10), "runs outlived their grid"
        assert not (tmp_path / "runs" / "LunarLander-v3__ppo__2000k__seed3").exists()  # the queued run never started
    finally:
        grid.kill()


SHORT = ["--methods", "ppo", "--seeds", "1", "2", "--total-timesteps", "20000", "--workers", "1", "--seeds-per-process", "1",
         "--bootstrap-resamples", "100"]


@contextlib.contextmanager
def short_grid_running_its_first_run(tmp_path):
    grid = start_grid(tmp_path, grid=SHORT)
    try:
        assert wait_for(lambda: len(run_pids(tmp_path / "runs")) == 1), "the grid did not start its run"
        yield grid
    finally:
        grid.kill()


@pytest.mark.slow
def test_a_drained_grid_starts_no_more_runs_and_marks_the_running_one_finished(tmp_path):
    import signal

    with short_grid_running_its_first_run(tmp_path) as grid:
        grid.send_signal(signal.SIGUSR1)
        _, stderr = grid.communicate(timeout=600)
        assert grid.returncode == 75 and "error: drained: 1 of 2 runs not finished; the same command runs them" in stderr, stderr
        assert (tmp_path / "runs" / "LunarLander-v3__ppo__20k__seed1" / "command.txt").exists()  # marked: is_finished holds
        assert not (tmp_path / "runs" / "LunarLander-v3__ppo__20k__seed2").exists()  # the queued run never started


@pytest.mark.slow
def test_a_run_that_ends_while_its_grid_is_suspended_is_marked_when_the_grid_is_stopped(tmp_path):
    import signal

    with short_grid_running_its_first_run(tmp_path) as grid:
        grid.send_signal(signal.SIGSTOP)
        assert wait_for(lambda: not run_pids(tmp_path / "runs"), 600), "the run did not end"
        grid.send_signal(signal.SIGTERM)
        grid.send_signal(signal.SIGCONT)
        stdout, stderr = grid.communicate(timeout=60)
        assert grid.returncode == 130 and "stopped; finished runs are kept" in stderr, stderr
        assert (tmp_path / "runs" / "LunarLander-v3__ppo__20k__seed1" / "command.txt").exists(), stdout + stderr
        assert not (tmp_path / "runs" / "LunarLander-v3__ppo__20k__seed2").exists()


@pytest.mark.slow
def test_a_killed_grid_takes_its_runs_with_it_and_its_lock_is_taken_over(tmp_path):
    grid = start_grid(tmp_path)
    try:
        assert wait_for(lambda: len(run_pids(tmp_path / "runs")) == 2)
        grid.kill()  # SIGKILL: no handler runs
        grid.wait()
        assert wait_for(lambda: not run_pids(tmp_path / "runs"), 20), "orphaned runs kept writing into their folders"
        after = run_script("reproduce.py", "--methods", "ppo", "--seeds", "1", "--total-timesteps", "256", "--workers", "1",
                           "--bootstrap-resamples", "100", "--runs-dir", str(tmp_path / "runs"), "--out-dir", str(tmp_path / "out"))
        assert after.returncode == 0, after.stderr  # the dead owner's lock is taken over by a new grid
        assert not (tmp_path / "runs" / "LunarLander-v3__ppo__2000k__seed1" / "summary.json").exists()  # the killed run never ended
    finally:
        grid.kill()


@pytest.mark.slow
def test_the_aggregate_iqm_and_its_stratified_interval_agree_with_rliable():
    rliable = pytest.importorskip("rliable.library")
    from rliable import metrics

    rng = np.random.default_rng(0)
    scores = [rng.normal(0.3, 0.2, 10), rng.normal(0.8, 0.1, 10), rng.normal(-0.1, 0.5, 10)]
    iqm, (low, high) = stats.aggregate_iqm(scores, 5000)
    matrix = np.stack(scores, axis=1)  # rliable: runs x tasks
    assert iqm == pytest.approx(metrics.aggregate_iqm(matrix))
    points, intervals = rliable.get_interval_estimates({"m": matrix}, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=5000)
    assert low == pytest.approx(intervals["m"][0][0], abs=0.02) and high == pytest.approx(intervals["m"][1][0], abs=0.02)
    taus = np.array([0.0, 0.5])
    profile, _, _ = stats.performance_profile(scores, taus, 200)
    assert profile == pytest.approx([(matrix > t).mean() for t in taus])


def test_the_td3_floor_counts_each_product_of_a_step_once():
    sys.path.insert(0, os.path.join(suites.ROOT, "benchmarks"))
    import speed

    products = speed.td3_step_products(obs_dim=3, act_dim=1, hidden=(5,), batch=2, policy_frequency=2)
    assert sorted(products) == sorted([
        (2, 3, 5, 1), (2, 5, 1, 1),  # the target actor forward
        (2, 4, 5, 2), (2, 5, 1, 2), (2, 4, 5, 2), (2, 5, 1, 2),  # both target critics and both critics forward
        (2, 1, 5, 2), (5, 2, 4, 2), (1, 2, 5, 2),  # both critics backward: no input gradient of their first layer
        (2, 3, 5, .5), (2, 5, 1, .5), (2, 4, 5, .5), (2, 5, 1, .5),  # every 2nd step: the actor and one critic forward
        (2, 5, 1, .5), (2, 1, 5, .5), (2, 1, 5, .5), (5, 2, 3, .5), (1, 2, 5, .5)])  # down to the action (its 1 column), the actor's
