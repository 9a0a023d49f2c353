"""Nothing is overwritten, by construction: every write goes through common.outputs, and each command replaces a file only
with --overwrite or when it regenerates its own artefact. Each case here was a fall found on a fresh clone."""

import ast
import glob
import json
import os
from types import SimpleNamespace

import pytest

import reproduce
import tune
from common import cli, outputs
from common.cli import UserError
from experiments import launch, readme, report, store, suites
from tests.helpers import ROOT, run_in_process, run_script

TINY_GRID = ["--methods", "ppo", "--seeds", "1", "2", "--total-timesteps", "2048", "--workers", "2", "--bootstrap-resamples", "100"]

# ------------------------------------------------------------------ one write guard

# calls that write or delete a file: a module's function (however imported), or a method whatever its object; any of them, or
# an open() in a writing mode (or one the scan cannot read), outside common/outputs.py bypasses the guard unless ALLOWED says why
WRITING_FUNCTIONS = {"os": {"replace", "rename", "symlink", "link", "open", "remove", "unlink"},
                     "shutil": {"copy", "copyfile", "copy2", "copytree", "move", "rmtree"}, "json": {"dump"}, "torch": {"save"},
                     "np": {"save", "savez", "savetxt"}, "numpy": {"save", "savez", "savetxt"}, "pickle": {"dump"},
                     "tarfile": {"TarFile"}}
WRITING_METHODS = {"write_text", "write_bytes", "savefig", "symlink_to", "to_csv", "extractall", "unlink", "rmdir"}
LIBRARY_WRITERS = {"SummaryWriter", "Monitor", "RunConfig", "create_study"}  # libraries that write files of their own
ALLOWED = {
    ("common/outputs.py", None): "the guard itself",
    ("tests/conftest.py", None): "the skipped tests' ids for .ci/run, into a file .ci/run names",
    ("experiments/report.py", "symlink"): "a finished run linked into the temporary folder of an archive's runs",
    ("experiments/report.py", "shutil.rmtree"): "an archived run's copy in that temporary folder, replaced by the link",
    ("experiments/store.py", "extractall"): "an archive unpacked into a new temporary folder",
    ("experiments/store.py", "shutil.rmtree"): "that temporary folder, removed at exit",
    ("experiments/launch.py", "shutil.rmtree"): "an unfinished run's folder, emptied before it is run again",
    ("experiments/ray_backend.py", "shutil.rmtree"): "an unfinished run's folder, emptied before its files come back from Ray",
    ("common/metrics.py", "SummaryWriter"): "TensorBoard's events, in the new folder new_run_dir made (run_writer's caller)",
    ("benchmarks/sb3_peers.py", "Monitor"): "SB3's monitor.csv, in the new folder new_run_dir made",
    ("tune.py", "RunConfig"): "Ray Tune's trial folders, under --runs-dir",
    ("tune.py", "create_study"): "the study's own storage, which a rerun resumes",
}


def writes_outside_the_guard(path: str, text: str) -> list:
    """(line, what) of each write in a file's source that does not go through common.outputs and ALLOWED does not name. A
    savefig or torch.save handed to outputs.write_with in a lambda is the guard's."""
    if (path, None) in ALLOWED:
        return []
    tree, found = ast.parse(text), []
    imported = {alias.asname or alias.name: node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
                for alias in node.names}
    guarded = {id(node) for call in ast.walk(tree) if isinstance(call, ast.Call) and getattr(call.func, "id", None) == "write_with"
               for node in ast.walk(call.args[1]) if len(call.args) > 1 and isinstance(call.args[1], ast.Lambda)}
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        func = node.func
        name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
        owner = getattr(func.value, "id", None) if isinstance(func, ast.Attribute) else imported.get(name)
        if id(node) in guarded and name in ("savefig", "save"):
            continue
        # open(path, mode) and io/lzma/gzip/tarfile.open(path, mode); a path's own path.open(mode)
        plain = isinstance(func, ast.Name) or owner in ("io", "tarfile", "lzma", "gzip", "bz2")
        modes = (node.args[1:2] if plain else node.args[:1]) + [k.value for k in node.keywords if k.arg == "mode"]
        strings = [m.value for m in modes if isinstance(m, ast.Constant) and isinstance(m.value, str)]
        unread = plain and len(strings) < len(modes)  # a mode held in a variable: the scan cannot tell, so it counts
        writing_mode = unread or any(m[:1] in ("w", "a", "x") or "+" in m for m in strings)
        in_memory = any(k.arg == "fileobj" for k in node.keywords)  # a tarfile built in a buffer, which outputs then writes
        what = f"{owner + '.' if owner and isinstance(func, ast.Attribute) else ''}{name}"
        if (name == "open" and owner != "os" and writing_mode and not in_memory) or name in WRITING_METHODS \
                or name in WRITING_FUNCTIONS.get(owner, ()) or name in LIBRARY_WRITERS:
            if (path, what) not in ALLOWED and (path, name) not in ALLOWED:
                found.append((node.lineno, what))
    return found


def test_every_write_goes_through_the_guard():
    sources = [p for p in glob.glob(os.path.join(ROOT, "**", "*.py"), recursive=True)
               if "/.venv/" not in p and "/runs/" not in p and not os.path.relpath(p, ROOT).startswith("tests/test_")]
    bypasses = []
    for path in sources:
        rel = os.path.relpath(path, ROOT)
        bypasses += [f"{rel}:{line} {what}" for line, what in writes_outside_the_guard(rel, open(path).read())]
    assert bypasses == [], "writes that bypass common.outputs:\n" + "\n".join(bypasses)


def test_every_allowed_write_is_still_there():
    """An exemption whose write moved elsewhere would let a new bypass in that file pass unseen."""
    named = [(path, what) for path, what in ALLOWED if what is not None]
    stale = [f"{path}: {what}" for path, what in named if not os.path.exists(os.path.join(ROOT, path))
             or what.split(".")[-1] not in open(os.path.join(ROOT, path)).read()]
    assert stale == [], "ALLOWED names writes its files no longer make:\n" + "\n".join(stale)


def test_the_scan_finds_each_kind_of_write_it_looks_for():
    """The scan above must be able to fail: each way of writing is found, the guarded ones are not."""
    text = "\n".join(["open(p, 'w')", "open(p, mode='a')", "open(p, 'x')", "open(p, 'r+')", "json.dump(v, f)", "torch.save(x, p)",
                      "fig.savefig(p)", "os.replace(a, b)", "shutil.copyfile(a, b)", "Path(p).write_text('x')",
                      "tarfile.open(p, 'w:xz')", "os.symlink(a, b)", "Path(p).open('w')", "p.open(mode='a')", "io.open(p, 'wb')",
                      "lzma.open(p, 'w')", "open(p, mode)", "os.open(p, flags)", "copyfile(a, b)", "numpy.save(p, x)",
                      "shutil.rmtree(d)", "SummaryWriter(d)", "write_with(p, lambda tmp: open(q, 'w'))",
                      "open(p)", "open(p, 'rb')", "s.replace('a', 'b')", "copy.copy(args)", "tarfile.open(p, 'r:xz')",
                      "archive.open(name)", "tarfile.open(fileobj=b, mode='w')", "write_with(p, lambda tmp: torch.save(x, tmp), False)",
                      "from shutil import copyfile"])
    assert [line for line, _ in writes_outside_the_guard("x.py", text)] == list(range(1, 24))


def test_write_file_replaces_only_when_told_and_leaves_no_temporary_file(tmp_path):
    path = tmp_path / "a.md"
    outputs.write_file(str(path), "first")
    with pytest.raises(UserError, match="a.md exists: give --overwrite to replace it"):
        outputs.write_file(str(path), "second")
    assert path.read_text() == "first"
    outputs.write_file(str(path), b"third", replace=True)
    assert path.read_text() == "third" and sorted(os.listdir(tmp_path)) == ["a.md"]
    with pytest.raises(UserError, match="is a folder"):
        outputs.claim([str(tmp_path)])


# ------------------------------------------------------------------ reports: only the same grid's, from all its runs


def test_a_grid_that_is_not_its_suites_own_reports_into_scratch_beside_its_runs(tmp_path):
    args = cli.parse_args(reproduce.Args, [*TINY_GRID, "--runs-dir", str(tmp_path)])
    reproduce.resolve_out_dir(args)
    assert args.out_dir == os.path.join(str(tmp_path), "reports", "paper") and args.scratch_out
    assert args.differ == ["methods", "seeds", "total_timesteps", "bootstrap_resamples"]  # main says so in one line
    own = cli.parse_args(reproduce.Args, ["--suite", "sparse", "--workers", "1", "--seeds-per-process", "10"])  # how, not what
    reproduce.resolve_out_dir(own)
    assert own.out_dir is None and suites.resolve_suite(own).out_dir == "results/sparse"


def committed(folder: str) -> dict:
    return {p: (os.path.getsize(p), os.path.getmtime(p)) for p in glob.glob(os.path.join(ROOT, folder, "*"))}


@pytest.mark.slow
def test_a_trial_grid_and_its_report_only_never_touch_the_committed_suite(tmp_path):
    before = committed("results/paper") | {os.path.join(ROOT, "README.md"): (os.path.getsize(os.path.join(ROOT, "README.md")),
                                                                             os.path.getmtime(os.path.join(ROOT, "README.md")))}
    for extra in ([], ["--report-only"]):
        result = run_script("reproduce.py", *TINY_GRID, "--runs-dir", str(tmp_path), *extra)
        assert result.returncode == 0, result.stderr
        assert f"its report goes to {tmp_path}/reports/paper, not results/paper" in result.stdout
    assert (tmp_path / "reports" / "paper" / "report.md").exists()
    assert committed("results/paper") | {k: v for k, v in before.items() if k.endswith("README.md")} == before


@pytest.mark.slow
def test_a_trial_grids_report_only_reads_the_suites_committed_archive(tmp_path):
    result = run_script("reproduce.py", "--methods", "ppo", "--report-only", "--bootstrap-resamples", "100", "--runs-dir", str(tmp_path))
    assert result.returncode == 0 and "reading them from results/paper/runs.tar.xz" in result.stdout, result.stderr
    assert "10 runs, 10 finished" in (tmp_path / "reports" / "paper" / "report.md").read_text()


def test_a_report_folder_holding_any_report_file_is_another_grids_unless_it_records_this_one(tmp_path):
    args = cli.parse_args(reproduce.Args, [*TINY_GRID, "--out-dir", str(tmp_path)])
    suites.resolve_suite(args)
    (tmp_path / "student_alone.png").write_bytes(b"a figure, no report.md")
    with pytest.raises(UserError, match="another grid"):
        report.may_replace(args)
    args = cli.parse_args(reproduce.Args, [*TINY_GRID, "--runs-dir", "results"])
    reproduce.resolve_out_dir(args)  # a scratch folder under results/ is not scratch
    assert args.out_dir == os.path.join("results", "reports", "paper") and not args.scratch_out


def test_another_grids_report_is_refused_before_any_run_and_the_same_grid_with_fewer_runs_after(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    args = cli.parse_args(reproduce.Args, [*TINY_GRID, "--out-dir", str(out)])
    suites.resolve_suite(args)
    assert report.may_replace(args)  # nothing there yet
    (out / "report.md").write_text("the committed report")
    (out / "values.json").write_text(json.dumps({"grid": {**report.grid_of(args), "seeds": [1, 2, 3]}}))
    with pytest.raises(UserError, match=r"holds the report of another grid \(seeds \[1, 2, 3\]\): not replaced"):
        report.may_replace(args)
    (out / "values.json").write_text(json.dumps({"grid": report.grid_of(args)}))
    assert report.may_replace(args) and report.may_replace(args, 0)
    with pytest.raises(UserError, match="2 of this grid's runs are missing: the report in .* is not replaced"):
        report.may_replace(args, 2)
    # an unfinished grid's report is replaced by one from every run its archive holds and more, never from fewer
    for name in ("a__seed1", "b__seed1"):
        (tmp_path / "runs" / name).mkdir(parents=True)
        (tmp_path / "runs" / name / "summary.json").write_text("{}")
    store.write_archive(str(out / store.ARCHIVE), str(tmp_path / "runs"), ["a__seed1"])
    (out / "values.json").write_text(json.dumps({"grid": report.grid_of(args), "runs_planned": 4, "runs_finished": 1}))
    assert report.may_replace(args, 2, ["a__seed1", "b__seed1"])
    with pytest.raises(UserError, match="2 of this grid's runs are missing"):
        report.may_replace(args, 2, ["b__seed1", "c__seed1"])  # a run the committed report read is gone
    (out / "values.json").write_text(json.dumps({"grid": report.grid_of(args), "runs_planned": 4, "runs_finished": 4}))
    with pytest.raises(UserError, match="2 of this grid's runs are missing"):
        report.may_replace(args, 2, ["a__seed1", "b__seed1"])  # a finished grid's report is never replaced by a lesser one
    args.overwrite = True
    assert report.may_replace(args, 2)
    (out / "values.json").unlink()  # a report that records no grid is another grid's
    args.overwrite = False
    with pytest.raises(UserError, match="another grid \\(no grid\\)"):
        report.may_replace(args)


def test_every_committed_report_records_its_suites_own_grid():
    """So that `python reproduce.py --suite S` (and --report-only) regenerates it, and nothing else replaces it."""
    reported = [suite for suite, folder in suites.SUITE_OUT.items() if os.path.exists(os.path.join(ROOT, folder, "report.md"))]
    assert {"paper", "sparse", "teacher", "continuous", "controls", "tuning"} <= set(reported)  # a suite still running has none
    for suite in reported:
        values = report.recorded_values(os.path.join(ROOT, suites.SUITE_OUT[suite]))
        own = suites.resolve_suite(reproduce.Args(suite=suite))
        assert values.get("grid") == report.grid_of(own), suite


# ------------------------------------------------------------------ other outputs


def test_an_existing_tune_out_is_refused_unless_it_is_this_studys_own(tmp_path, capsys, monkeypatch):
    import importlib.machinery
    import importlib.util

    real = importlib.util.find_spec  # optuna there or not (README's install has none): the refusal is the --out's
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: real(name, *a) or (
        importlib.machinery.ModuleSpec(name, None) if name == "optuna" else None))
    monkeypatch.setattr(tune, "main", lambda args: pytest.fail("a refused command ran"))
    committed_study = os.path.join(ROOT, "results", "tuning", "prm.json")
    before = os.path.getmtime(committed_study)
    code, err = run_in_process(tune, ["--method", "prm", "--n-trials", "8", "--no-prune", "--out", committed_study,
                                      "--runs-dir", str(tmp_path / "runs")], capsys)
    assert code == 2 and "prm.json exists: give --overwrite to replace it (nothing was written)" in err, err
    assert os.path.getmtime(committed_study) == before and not (tmp_path / "runs").exists()


def test_a_tune_out_is_rewritten_only_as_the_summary_of_the_study_its_storage_holds(tmp_path):
    optuna = pytest.importorskip("optuna")
    storage, out = f"sqlite:///{tmp_path / 's.db'}", tmp_path / "summary.json"
    argv = ["--method", "ppo", "--total-timesteps", "512", "--storage", storage, "--out", str(out)]
    summary = {"study": "ppo__LunarLander-v3__512", "storage": storage, "trials": [{"number": 0, "value": 12.5}]}
    out.write_text(json.dumps(summary))
    with pytest.raises(UserError, match="summary.json exists"):  # no storage: a new study
        tune.check_args(cli.parse_args(tune.Args, argv))
    study = optuna.create_study(storage=storage, study_name="ppo__LunarLander-v3__512", direction="maximize")
    with pytest.raises(UserError, match="summary.json exists"):  # the study in the storage does not hold the summary's trial
        tune.check_args(cli.parse_args(tune.Args, argv))
    study.add_trial(optuna.trial.create_trial(params={}, distributions={}, value=12.5))
    args = cli.parse_args(tune.Args, argv)
    tune.check_args(args)  # the same study, every trial it lists still held: a rerun resumes and rewrites it
    assert args.replace_out
    with pytest.raises(UserError, match="is named for two of the outputs"):  # the summary never replaces the study's storage
        tune.check_args(cli.parse_args(tune.Args, [*argv[:-1], str(tmp_path / "s.db")]))


@pytest.mark.parametrize("make, message", [
    (lambda p: p.mkdir(), "is a folder, not a sqlite file"),
    (lambda p: p.write_text("not a database"), "is not a sqlite database"),
])
def test_a_storage_that_is_no_sqlite_file_is_refused_in_one_line(tmp_path, capsys, make, message):
    make(tmp_path / "s.db")
    code, err = run_in_process(tune, ["--storage", f"sqlite:///{tmp_path / 's.db'}", "--runs-dir", str(tmp_path / "runs")], capsys)
    assert code == 2 and err.startswith("error:") and err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("script, env_id", [("train_teacher.py", "CartPole-v1"), ("train_teacher_td3.py", "Pendulum-v1")])
def test_a_teacher_and_its_json_can_never_be_the_same_path(tmp_path, script, env_id):
    for how in (["--import-sb3", str(tmp_path / "model.zip")], ["--total-timesteps", "100", "--runs-dir", str(tmp_path / "runs")]):
        result = run_script(script, *how, "--env-id", env_id, "--save-path", str(tmp_path / "x.json"))
        assert result.returncode == 2 and "a teacher's JSON is written beside it as x.json, the same file" in result.stderr, result.stderr
        assert result.stderr.count("\n") == 1 and not os.listdir(tmp_path)


def test_a_benchmark_replaces_only_its_own_table(tmp_path, monkeypatch):
    import sys

    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    import speed

    out = tmp_path / "speed.md"
    out.write_text("table")
    (tmp_path / "speed.json").write_text(json.dumps({"command": f"python benchmarks/speed.py --suite td3 --out {out}"}))
    for argv, replace in ((["--suite", "td3", "--out", str(out)], True), (["--suite", "td3", "--out", str(out), "--overwrite"], True),
                          (["--suite", "td3", "--out", str(out), "--total-timesteps", "1000"], False)):
        monkeypatch.setattr(sys, "argv", ["speed.py", *argv])
        args = cli.parse_args(speed.Args, argv)
        if replace:
            speed.check_args(args)
            assert args.replace and args.command == f"python benchmarks/speed.py --suite td3 --out {out}" + (
                "" if "--total-timesteps" not in argv else " --total-timesteps 1000")
        else:
            with pytest.raises(UserError, match="speed.md exists: give --overwrite"):
                speed.check_args(args)
    argv = ["--suite", "td3", "--out", str(tmp_path / "table.json")]  # a table whose JSON would be itself
    monkeypatch.setattr(sys, "argv", ["speed.py", *argv])
    with pytest.raises(UserError, match="table.json is named for two of the outputs"):
        speed.check_args(cli.parse_args(speed.Args, argv))


# ------------------------------------------------------------------ one line, exit 2, nothing written


@pytest.mark.parametrize("argv, message", [
    (["ppo_baseline.py", "--seeds", "-1", "2"], "--seeds must be in 0..4294967295, not -1"),
    (["ppo_baseline.py", "--seeds", "2", "-1"], "--seeds must be in 0..4294967295, not -1"),
    (["ppo_baseline.py", "--seeds", str(2**40)], f"--seeds must be in 0..4294967295, not {2**40}"),
    (["ppo_prm.py", "--seed", "-3"], "--seed must be in 0..4294967295, not -3"),
    (["ppo_continuous.py", "--seed", str(2**32)], f"--seed must be in 0..4294967295, not {2**32}"),
    (["train_teacher.py", "--seed", "-1"], "--seed must be in 0..4294967295"),
    (["reproduce.py", "--seeds", "1", "-2"], "--seeds must be in 0..4294967295, not -2"),
    (["reproduce.py", "--methods"], "--methods needs at least one method"),
    (["tune.py", "--seeds", str(2**33)], "--seeds must be in 0..4294967295"),
    (["tune.py", "--sampler-seed", "-1"], "--sampler-seed must be in 0..4294967295"),
    (["common/evaluate.py", "agent.pt", "--seed", "-1"], "--seed must be in 0..4294967295, not -1"),
    (["common/evaluate.py", "agent.pt", "--seed", str(2**32 - 1), "--episodes", "2"], "--seed + --episodes - 1 must be at most"),
])
def test_a_seed_out_of_range_and_an_empty_list_are_refused_before_any_folder_is_made(tmp_path, argv, message, capsys):
    import importlib

    module = importlib.import_module(argv[0][: -len(".py")].replace("/", "."))
    out = [] if argv[0] == "common/evaluate.py" else ["--runs-dir", str(tmp_path / "runs")]
    code, err = run_in_process(module, [*argv[1:], *out], capsys)
    assert code == 2 and err.startswith("error:") and err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_the_largest_seed_runs(tmp_path):
    result = run_script("ppo_baseline.py", "--seed", str(2**32 - 1), "--total-timesteps", "256", "--num-steps", "128",
                        "--eval-interval", "128", "--eval-episodes", "1", "--runs-dir", str(tmp_path))
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize("command, message", [
    ("python ppo_baseline.py \"", "No closing quotation"),
    ("python {elsewhere}", "must start with a script of this repo"),  # a script that exists, outside the repo
    ("python {relative}", "must start with a script of this repo"),  # the same, named from the repo: ../../tmp/...
])
def test_the_launcher_refuses_a_command_it_cannot_run_in_one_line(tmp_path, command, message, capsys):
    (tmp_path / "script.py").write_text("print('ran')\n")
    command = command.format(elsewhere=tmp_path / "script.py", relative=os.path.relpath(tmp_path / "script.py", ROOT))
    code, err = run_in_process(launch, ["--command", command, "--runs-dir", str(tmp_path / "runs")], capsys)
    assert code == 2 and err.startswith("error:") and err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_the_launcher_calls_a_run_finished_only_when_it_wrote_its_summary(tmp_path):
    result = run_script("-m", "experiments.launch", "--command", "python ppo_baseline.py --help", "--seeds", "1", "--runs-dir",
                        str(tmp_path))
    assert result.returncode == 1 and "ppo_baseline__seed1: failed" in result.stdout, result.stdout + result.stderr
    assert "failed (exit 0, but it wrote no summary.json)" in result.stdout and "[launch] " in result.stdout
    assert not (tmp_path / "ppo_baseline__seed1" / "command.txt").exists()  # not marked finished: a rerun runs it again


# ------------------------------------------------------------------ README's blocks: a real command, a check that can fail


def fake_readme(tmp_path, monkeypatch, text: str):
    (tmp_path / "experiments" / "readme").mkdir(parents=True, exist_ok=True)
    (tmp_path / "results" / "x").mkdir(parents=True, exist_ok=True)
    (tmp_path / "experiments" / "readme" / "x.md").write_text("PRM ends at {{a}}.\n")
    (tmp_path / "results" / "x" / "values.json").write_text('{"a": "234.2"}')
    (tmp_path / "README.md").write_text(text)
    monkeypatch.setattr(readme, "ROOT", str(tmp_path))
    monkeypatch.setattr(readme, "README", str(tmp_path / "README.md"))
    monkeypatch.setattr(readme, "TEMPLATES", str(tmp_path / "experiments" / "readme"))


@pytest.mark.parametrize("text, message", [
    ("<!-- results:x -->\nPRM ends at 999.9.\n", "block x has no end marker"),
    ("PRM ends at 999.9.\n<!-- /results:x -->\n", "marker <!-- /results:x --> is unbalanced"),
    ("<!-- results:x -->\nPRM ends at 234.2.\n<!-- /results:x -->\n" * 2, "has the block(s) x twice"),
    ("no block at all\n", "lacks the block(s) x"),
    ("<!-- results:x --> stale\nPRM ends at 234.2.\n<!-- /results:x -->\n", "must each stand alone on a line"),
    ("<!-- results:x -->\n<!-- results:y -->\n<!-- /results:y -->\n<!-- /results:x -->\n", "is unbalanced (block x is still open)"),
])
def test_readme_check_fails_on_a_missing_duplicated_or_unbalanced_marker(tmp_path, monkeypatch, capsys, text, message):
    fake_readme(tmp_path, monkeypatch, text)
    code, err = run_in_process(readme, ["--check"], capsys)
    assert code == 2 and err.startswith("error:") and message in err, err
    code, err = run_in_process(readme, [], capsys)  # nor is such a README rewritten
    assert code == 2 and (tmp_path / "README.md").read_text() == text


def test_readme_check_fails_on_an_edited_number_and_help_or_a_bad_flag_changes_nothing(tmp_path, monkeypatch, capsys):
    text = "intro\n<!-- results:x -->\nPRM ends at 999.9.\n<!-- /results:x -->\n"
    fake_readme(tmp_path, monkeypatch, text)
    code, err = run_in_process(readme, ["--check"], capsys)
    assert code == 1 and "block(s) x differ" in err
    for argv, expected in ((["--help"], 0), (["--chek"], 2)):
        code, _ = run_in_process(readme, argv, capsys)
        assert code == expected and (tmp_path / "README.md").read_text() == text
    assert run_in_process(readme, [], capsys)[0] == 0
    assert "PRM ends at 234.2." in (tmp_path / "README.md").read_text()
    assert run_in_process(readme, ["--check"], capsys)[0] == 0


def test_a_block_across_studies_takes_each_value_from_the_study_it_names(tmp_path, monkeypatch, capsys):
    text = "intro\n<!-- results:x -->\nPRM ends at 234.2.\n<!-- /results:x -->\n<!-- results:z -->\nstale\n<!-- /results:z -->\n"
    fake_readme(tmp_path, monkeypatch, text)
    (tmp_path / "experiments" / "readme" / "z.md").write_text("{{@x:a}} against {{@y:b}}.\n")  # z has no values of its own
    (tmp_path / "experiments" / "readme" / "x.md").write_text("PRM ends at {{@x:a}}.\n")  # its own, named as another's would be
    code, err = run_in_process(readme, ["--check"], capsys)
    assert code == 2 and "README block z: results/y/values.json is missing" in err, err
    (tmp_path / "results" / "y").mkdir()
    (tmp_path / "results" / "y" / "values.json").write_text('{"b": "12.5"}')
    readme.update(SimpleNamespace(out_dir=str(tmp_path / "results" / "w")))  # a report of a study z does not read: left as it is
    assert "stale" in (tmp_path / "README.md").read_text()
    readme.update(SimpleNamespace(out_dir=str(tmp_path / "results" / "y")))
    assert "\n234.2 against 12.5.\n" in (tmp_path / "README.md").read_text()
    assert run_in_process(readme, ["--check"], capsys)[0] == 0
    (tmp_path / "results" / "y" / "values.json").write_text('{"c": "1"}')
    code, err = run_in_process(readme, ["--check"], capsys)
    assert code == 2 and "results/y/values.json lacks: b" in err, err


def test_the_instruments_cost_is_what_the_committed_runs_give(tmp_path, capsys):
    from experiments import cost

    code, out, err = run_in_process(cost, ["--out", str(tmp_path / "cost.json")], capsys, with_stdout=True)
    assert code == 0, err
    made = json.loads((tmp_path / "cost.json").read_text())
    committed = json.load(open(os.path.join(ROOT, "results", "cost.json")))
    assert {k: v for k, v in made.items() if k != "command"} == {k: v for k, v in committed.items() if k != "command"}
    assert made["process_minutes"] < made["summed_over_reports"]  # a cell two suites share is counted once
    assert made["target_suites_process_minutes"] <= made["process_minutes"]
    assert made["target_suites_process_minutes"] >= max(made["suites"][s] for s in made["target_suites"].split(", "))


def test_a_study_the_cost_counts_beside_the_suites_is_a_suites_command_into_its_own_folder():
    from experiments.suites import STUDY_OUT, SUITE_OUT

    for study, folder in STUDY_OUT.items():
        assert study not in SUITE_OUT and folder not in SUITE_OUT.values(), study  # else its runs would count twice
        with open(os.path.join(ROOT, folder, "report.md")) as f:
            command = next(line for line in f if line.startswith("- command: "))
        assert "python reproduce.py --suite " in command and f"--out-dir {folder} " in command, command
        assert os.path.exists(os.path.join(ROOT, folder, "runs.csv")), folder


def test_a_recorded_command_splits_back_into_its_flags_a_value_with_spaces_included():
    import shlex

    from common.outputs import command_line

    argv = ["--seeds", "1", "2", "--train-flags=--total-timesteps 300 --hidden-sizes 8 8", "--out", "a b/t.md", "--overwrite"]
    line = command_line("python benchmarks/precision.py", argv)
    assert shlex.split(line) == ["python", "benchmarks/precision.py", *argv[:-1]]  # less --overwrite, which changes nothing made
    assert command_line("python -m experiments.cost", []) == "python -m experiments.cost"


def test_runs_alone_with_the_same_wall_seconds_are_two_processes_and_a_packs_runs_one():
    from experiments.report import pack_key

    row = dict(task="T", cell="ppo", seeds_in_process="1", seconds="120.0")
    assert pack_key({**row, "seed": "1"}) != pack_key({**row, "seed": "2"})  # a tally by process would have counted these once
    packed = {**row, "seeds_in_process": "2"}
    assert pack_key({**packed, "seed": "1"}) == pack_key({**packed, "seed": "2"})
