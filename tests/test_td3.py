"""train_teacher_td3.py: a critic teacher file, its kind, and the loaders that refuse the other kind."""

import json

import pytest
import torch

import train_teacher_td3
from common.cli import UserError
from common.teacher import DEFAULT_TEACHER, CriticTeacher, load_critic_teacher, load_teacher


@pytest.fixture(scope="module")
def td3_teacher(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("td3")
    args = train_teacher_td3.parse_with_preset(["--env-id", "Pendulum-v1", "--total-timesteps", "300", "--learning-starts", "100",
                                                "--eval-interval", "150", "--eval-episodes", "1", "--test-episodes", "2",
                                                "--hidden-sizes", "16", "16", "--batch-size", "32", "--runs-dir", str(tmp_path),
                                                "--run-name", "td3", "--progress-interval", "1e9"])
    return train_teacher_td3.main(args)


def test_a_td3_teacher_is_a_critic_teacher_file_with_its_test_and_cost(td3_teacher):
    teacher, meta = load_critic_teacher(td3_teacher)
    assert meta["teacher_kind"] == "td3" and meta["env_id"] == "Pendulum-v1" and meta["n_actions"] == 1
    with open(td3_teacher[: -len(".pt")] + ".json") as f:
        assert json.load(f)["evaluation"] == meta["evaluation"]
    cost = meta["cost"]
    assert cost["train_env_steps"] == 300 and cost["test_env_steps"] == 2 * 200  # Pendulum's episodes are 200 steps
    assert cost["validation_env_steps"] == 2 * 200 and cost["env_steps"] == 300 + 400 + 400  # validated at 150 and 300
    assert meta["action_low"] == [-2.0] and meta["action_high"] == [2.0]


def test_the_critic_teachers_value_is_the_smaller_critic_at_its_own_action():
    torch.manual_seed(0)
    teacher = CriticTeacher(3, 2, (8, 8))
    obs = torch.randn(6, 3)
    with torch.no_grad():
        mu = teacher.actor(obs)
        q1, q2 = teacher.critic(obs, mu)
        assert (mu.abs() <= 1).all()
        torch.testing.assert_close(teacher(obs), torch.minimum(q1, q2))


def test_each_loader_refuses_the_other_kind_of_teacher_in_one_line(td3_teacher):
    with pytest.raises(UserError, match="is a td3 teacher .*not a DQN teacher") as e:
        load_teacher(td3_teacher)
    assert "\n" not in str(e.value)
    with pytest.raises(UserError, match="is a DQN teacher .*not a TD3 critic teacher") as e:
        load_critic_teacher(DEFAULT_TEACHER)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("policy_frequency", [2, 3])
def test_the_actor_updates_once_every_policy_frequency_critic_updates(tmp_path, monkeypatch, policy_frequency):
    made = []

    class CountingAdam(train_teacher_td3.FlatAdam):
        def __init__(self, module, **kwargs):
            super().__init__(module, **kwargs)
            made.append(self)

    monkeypatch.setattr(train_teacher_td3, "FlatAdam", CountingAdam)
    args = train_teacher_td3.parse_with_preset(["--env-id", "Pendulum-v1", "--total-timesteps", "160", "--learning-starts", "60",
                                                "--eval-interval", "1000", "--eval-episodes", "1", "--test-episodes", "1",
                                                "--hidden-sizes", "8", "--batch-size", "16", "--policy-frequency", str(policy_frequency),
                                                "--runs-dir", str(tmp_path), "--run-name", "td3", "--progress-interval", "1e9"])
    train_teacher_td3.main(args)
    actor_adam, critic_adam = made
    assert critic_adam.steps[0].item() == 100  # one critic update a step after the 60 random ones
    assert actor_adam.steps[0].item() == 100 // policy_frequency


def test_the_in_place_relus_give_the_same_losses_and_gradients_as_plain_ones():
    torch.manual_seed(0)
    in_place = CriticTeacher(5, 2, (16, 12))
    plain = CriticTeacher(5, 2, (16, 12))
    plain.load_state_dict(in_place.state_dict())
    for module in plain.modules():
        if isinstance(module, torch.nn.ReLU):
            module.inplace = False
    assert any(isinstance(m, torch.nn.ReLU) and m.inplace for m in in_place.modules())
    obs, actions = torch.randn(32, 5), torch.rand(32, 2) * 2 - 1
    for teacher in (in_place, plain):  # a critic loss and an actor loss through the critic, as train_teacher_td3.py has them
        q1, q2 = teacher.critic(obs, actions)
        ((q1 - 1.0) ** 2 + (q2 - 1.0) ** 2).mean().backward()
        teacher.critic.q1(torch.cat([obs, teacher.actor(obs)], -1)).mean().backward()
    for a, b in zip(in_place.parameters(), plain.parameters()):
        assert torch.equal(a.grad, b.grad)
    torch.testing.assert_close(in_place(obs), plain(obs), rtol=0, atol=0)


def tiny_run_argv(tmp_path, name: str, total: int, *extra) -> list:
    """A Pendulum TD3 of a few hundred steps on tiny networks, its teacher at tmp_path/name/teacher.pt."""
    return ["--env-id", "Pendulum-v1", "--total-timesteps", str(total), "--learning-starts", "100", "--eval-interval", "150",
            "--eval-episodes", "1", "--test-episodes", "2", "--hidden-sizes", "16", "16", "--batch-size", "32",
            "--runs-dir", str(tmp_path / "runs"), "--run-name", name, "--save-path", str(tmp_path / name / "teacher.pt"),
            "--progress-interval", "1e9", *extra]


def test_a_td3_snapshot_is_the_networks_at_its_step_with_the_cost_spent_up_to_it(tmp_path):
    train_teacher_td3.main(train_teacher_td3.parse_with_preset(tiny_run_argv(tmp_path, "full", 300, "--snapshot-steps", "150", "300")))
    train_teacher_td3.main(train_teacher_td3.parse_with_preset(tiny_run_argv(tmp_path, "short", 150)))  # its teacher: the step-150 networks
    snapshot, snapshot_meta = load_critic_teacher(str(tmp_path / "full" / "teacher_step150.pt"))
    stopped, stopped_meta = load_critic_teacher(str(tmp_path / "short" / "teacher.pt"))
    assert all(torch.equal(a, b) for a, b in zip(snapshot.state_dict().values(), stopped.state_dict().values()))
    assert snapshot_meta["cost"] == stopped_meta["cost"] and snapshot_meta["total_timesteps"] == 150
    assert snapshot_meta["evaluation"]["snapshot"] and snapshot_meta["evaluation"]["chosen_at_step"] == 150
    with open(tmp_path / "full" / "teacher_step150.json") as f:
        assert json.load(f)["evaluation"] == snapshot_meta["evaluation"]
    last = load_critic_teacher(str(tmp_path / "full" / "teacher_step300.pt"))[1]["cost"]
    assert last["snapshot_test_env_steps"] == snapshot_meta["cost"]["test_env_steps"] == 2 * 200  # two Pendulum episodes
    with open(tmp_path / "full" / "teacher.json") as f:
        assert json.load(f)["cost"]["snapshot_test_env_steps"] == 2 * 2 * 200


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_precision_sets_the_networks_matmuls_and_a_bf16_run_writes_a_loadable_teacher(tmp_path, monkeypatch, precision):
    import types

    losses = []  # (the dtype the networks computed in, the loss)

    def recording_mse_loss(q, target):
        loss = torch.nn.functional.mse_loss(q, target)
        losses.append((torch.get_autocast_dtype("cpu") if torch.is_autocast_enabled("cpu") else torch.float32, loss.item()))
        return loss

    monkeypatch.setattr(train_teacher_td3, "F", types.SimpleNamespace(mse_loss=recording_mse_loss))
    path = train_teacher_td3.main(train_teacher_td3.parse_with_preset(tiny_run_argv(tmp_path, precision, 200, "--precision", precision)))
    assert len(losses) == 2 * 100  # both critics' losses at each of the 100 critic updates
    assert {dtype for dtype, _ in losses} == {torch.bfloat16 if precision == "bf16" else torch.float32}
    assert all(torch.isfinite(torch.tensor(loss)) for _, loss in losses)
    teacher, meta = load_critic_teacher(path)
    assert all(p.dtype == torch.float32 and p.isfinite().all() for p in teacher.parameters())  # fp32 master weights
    assert meta["evaluation"]["episodes"] == 2


@pytest.mark.parametrize("argv, message", [
    (["--precision", "fp16"], "fp16"),
    (["--total-timesteps", "800", "--snapshot-steps", "0"], "--snapshot-steps must be distinct steps in 1..800"),
    (["--total-timesteps", "800", "--snapshot-steps", "900"], "--snapshot-steps must be distinct steps in 1..800"),
    (["--total-timesteps", "800", "--snapshot-steps", "400", "400"], "--snapshot-steps must be distinct steps in 1..800")])
def test_bad_precision_and_snapshot_steps_are_refused_in_one_line(argv, message, capsys):
    from tests.helpers import run_in_process

    code, err = run_in_process(train_teacher_td3, argv, capsys)
    assert code == 2 and err.startswith("error: ") and message in err and err.count("\n") == 1, err


def test_an_existing_snapshot_is_kept_unless_overwrite_is_given(tmp_path, capsys):
    from tests.helpers import run_in_process

    (tmp_path / "ladder").mkdir()
    (tmp_path / "ladder" / "teacher_step400.json").write_text("{}")
    argv = ["--save-path", str(tmp_path / "ladder" / "teacher.pt"), "--total-timesteps", "800", "--snapshot-steps", "400"]
    code, err = run_in_process(train_teacher_td3, argv, capsys)
    assert code == 2 and err == f"error: {tmp_path / 'ladder' / 'teacher_step400.json'} exists: give --overwrite to replace it " \
                                "(nothing was written)\n"
    assert (tmp_path / "ladder" / "teacher_step400.json").read_text() == "{}"


def pack_of_td3_teachers(tmp_path, seeds):
    """Small Pendulum TD3 teachers of these seeds trained in one process (--seeds); {seed: (teacher weights, episodes, its JSON)}."""
    from common.metrics import read_episodes

    folder = tmp_path / "_".join(map(str, seeds))
    argv = tiny_run_argv(tmp_path, "unused", 1200, "--snapshot-steps", "1000")
    argv[argv.index("--run-name") + 1], argv[argv.index("--save-path") + 1] = "r{seed}", str(folder / "t{seed}.pt")
    argv[argv.index("--runs-dir") + 1] = str(folder)
    train_teacher_td3.main(train_teacher_td3.parse_with_preset([*argv, "--learning-starts", "200", "--seeds", *map(str, seeds)]))
    out = {}
    for seed in seeds:
        with open(folder / f"t{seed}.json") as f:
            meta = json.load(f)
        out[seed] = (torch.load(folder / f"t{seed}.pt", weights_only=True)["state_dict"], read_episodes(str(folder / f"r{seed}")), meta)
    return out


def test_td3_teachers_trained_in_one_process_are_each_a_run_of_its_own(tmp_path):
    """Seed 3's TD3 teacher is bit for bit the same first beside seed 4 as second beside seed 5 (no data, weight or draw is
    shared), its episodes of random actions are its solo run's and its weights close to them, and each seed has its own."""
    import numpy as np

    with_4, with_5, alone = (pack_of_td3_teachers(tmp_path, seeds) for seeds in ([3, 4], [5, 3], [3]))
    weights, episodes, meta = with_4[3]
    assert all(torch.equal(weights[k], with_5[3][0][k]) for k in weights)
    assert all(np.array_equal(episodes[c], with_5[3][1][c]) for c in ("global_step", "return", "length"))
    assert meta["cost"] == with_5[3][2]["cost"] == alone[3][2]["cost"]  # its test: the same weights, in another row of the pack's
    assert meta["evaluation"]["mean_return"] == pytest.approx(with_5[3][2]["evaluation"]["mean_return"], rel=1e-6)  # memory
    assert not any(torch.equal(weights[k], with_4[4][0][k]) for k in weights)  # and the two seeds' are not the same
    early = int((alone[3][1]["global_step"] <= 200).sum())  # Pendulum's first episode is 200 random steps: no actor has acted
    assert early == 1 and np.array_equal(episodes["return"][:early], alone[3][1]["return"][:early])
    assert all(torch.allclose(weights[k], alone[3][0][k], atol=1e-4) for k in weights)  # a pack rounds its matmuls otherwise
    assert meta["seed"] == 3 and with_4[4][2]["seed"] == 4 and meta["seeds_in_process"] == 2 and "seeds_in_process" not in alone[3][2]
    assert (tmp_path / "3_4" / "t4_step1000.pt").exists() and (tmp_path / "3_4" / "r4" / "summary.json").exists()


@pytest.mark.parametrize("argv, message", [
    (["--seeds", "1", "2", "--save-path", "t.pt"], "--save-path must hold {seed} when several --seeds share it"),
    (["--seeds", "1", "2", "--run-name", "r"], "--run-name must hold {seed} when several --seeds share it"),
    (["--seeds", "1", "2", "--evaluate", "teachers/LunarLanderContinuous-v3.pt"], "--evaluate and --import-sb3 take one file")])
def test_td3_teachers_of_several_seeds_refuse_what_they_cannot_share(tmp_path, argv, message, capsys):
    import os

    from tests.helpers import run_in_process

    code, err = run_in_process(train_teacher_td3, ["--total-timesteps", "800", "--runs-dir", str(tmp_path), *argv], capsys)
    assert code == 2 and message in err and not os.listdir(tmp_path), err


BEFORE_TD3_PACKS = "b3712f6"  # the last commit before train_teacher_td3.py had --seeds


@pytest.mark.slow
def test_one_seed_is_bit_for_bit_the_td3_teacher_the_code_before_td3_packs_made(tmp_path, tmp_path_factory):
    import subprocess
    import sys

    import numpy as np

    from common.metrics import read_episodes
    from tests.helpers import ROOT
    from tests.test_seeds import old_tree

    before = old_tree(tmp_path_factory, BEFORE_TD3_PACKS)
    if before is None:
        pytest.skip(f"needs git and commit {BEFORE_TD3_PACKS} (a clone with its history)")
    out = {}
    for name, cwd in (("before", before), ("now", ROOT)):
        argv = tiny_run_argv(tmp_path, name, 1200, "--snapshot-steps", "1000", "--learning-starts", "200", "--seed", "3")
        result = subprocess.run([sys.executable, "train_teacher_td3.py", *argv], cwd=cwd, capture_output=True, text=True, timeout=300)
        assert result.returncode == 0, result.stderr[-800:]
        out[name] = [torch.load(tmp_path / name / f, weights_only=True)["state_dict"] for f in ("teacher.pt", "teacher_step1000.pt")]
    for now, then in zip(out["now"], out["before"]):
        assert now.keys() == then.keys() and all(torch.equal(now[k], then[k]) for k in now)
    now, then = read_episodes(str(tmp_path / "runs" / "now")), read_episodes(str(tmp_path / "runs" / "before"))
    assert all(np.array_equal(now[c], then[c]) for c in then)


def tiny_precision_check(tmp_path) -> list:
    """benchmarks/precision.py's argv for a check of two seeds of tiny Pendulum teachers, its runs and table under tmp_path."""
    tiny = ("--total-timesteps 300 --learning-starts 150 --hidden-sizes 8 8 --batch-size 16 --eval-interval 300 --eval-episodes 1 "
            "--test-episodes 2")
    return ["benchmarks/precision.py", "--seeds", "1", "2", f"--train-flags={tiny}", "--runs-dir", str(tmp_path / "runs"),
            "--out", str(tmp_path / "out" / "table.md"), "--bootstrap-resamples", "100"]


@pytest.mark.slow
def test_the_precision_check_tabulates_each_runs_own_test_and_a_rerun_trains_nothing(tmp_path):
    import numpy as np

    from experiments.stats import probability_of_improvement
    from tests.helpers import run_script

    argv = tiny_precision_check(tmp_path)
    first = run_script(*argv)
    assert first.returncode == 0, first.stderr + first.stdout
    value = json.loads((tmp_path / "out" / "table.json").read_text())
    (task_dir,) = (tmp_path / "runs").iterdir()  # a trial's flags: a folder of its own beside the preset's
    assert task_dir.name.startswith("Pendulum-v1__")
    for precision in ("fp32", "bf16"):
        for seed, test_return, cpu in zip((1, 2), value["test_return"][precision], value["cpu_seconds"][precision], strict=True):
            summary = json.loads((task_dir / precision / f"train_teacher_td3__seed{seed}" / "summary.json").read_text())
            assert summary["args"]["precision"] == precision and summary["args"]["total_timesteps"] == 300
            assert test_return == summary["evaluation"]["mean_return"] and cpu == summary["cpu_seconds"] > 0
    bf16, fp32 = np.array(value["test_return"]["bf16"]), np.array(value["test_return"]["fp32"])
    assert not np.array_equal(bf16, fp32)  # bf16 rounds otherwise: two different runs compared
    prob, (low, high) = probability_of_improvement(bf16, fp32, 100)
    assert value["p_bf16_above_fp32"] == [prob, low, high]  # P(bf16 > fp32), not the other way
    table = (tmp_path / "out" / "table.md").read_text()
    for name, x in (("bf16", bf16), ("fp32", fp32)):
        assert f"| {name} | {x.mean():.1f} ± {x.std(ddof=1):.1f} |" in table
        assert f"| {np.mean(value['cpu_seconds'][name]):.0f} |" in table
    assert "bf16 is not distinguishable from fp32" in table and "cannot go below p = 0.333" in table  # two seeds a side
    again = run_script(*argv)
    assert again.returncode == 0 and again.stdout.count("2 of 2 runs already finished; running 0") == 2, again.stderr + again.stdout
    assert (tmp_path / "out" / "table.md").read_text().split("\n")[4:] == table.split("\n")[4:]
    other = run_script(*[a if a != "2" else "3" for a in argv])  # another command's table is never overwritten
    assert other.returncode == 2 and other.stderr.startswith("error:") and (tmp_path / "out" / "table.md").read_text() == table
    # a fresh clone: no runs folder, the committed archive only; the check resumes from it and trains nothing
    import shutil

    archive = (tmp_path / "out" / "table_runs.tar.xz").read_bytes()
    shutil.rmtree(tmp_path / "runs")
    fresh = run_script(*argv)
    assert fresh.returncode == 0 and "4 finished runs restored from" in fresh.stdout, fresh.stderr + fresh.stdout
    assert fresh.stdout.count("2 of 2 runs already finished; running 0") == 2, fresh.stdout
    assert (tmp_path / "out" / "table.md").read_text().split("\n")[4:] == table.split("\n")[4:]
    assert (tmp_path / "out" / "table_runs.tar.xz").read_bytes() == archive  # rewritten from the same runs: the same bytes
    shutil.rmtree(tmp_path / "runs")  # a run stopped mid-way left its folder: the archive's finished copy wins, nothing retrains
    (tmp_path / "runs" / task_dir.name / "bf16" / "train_teacher_td3__seed2").mkdir(parents=True)
    (tmp_path / "runs" / task_dir.name / "bf16" / "train_teacher_td3__seed2" / "log.txt").write_text("stopped\n")
    stale = run_script(*argv)
    assert "4 finished runs restored" in stale.stdout and stale.stdout.count("running 0") == 2, stale.stderr + stale.stdout
    # an archive of three of the four runs (a check stopped during bf16): the fourth alone is trained, then archived too
    from experiments import store

    shutil.rmtree(tmp_path / "runs")
    kept = ["fp32/train_teacher_td3__seed1", "fp32/train_teacher_td3__seed2", "bf16/train_teacher_td3__seed1"]
    path, partial = str(tmp_path / "out" / "table_runs.tar.xz"), str(tmp_path / "partial")
    names = store.archive_commands(path)
    assert len(store.restore_runs(path, partial, {k: names[k] for k in kept})) == 3
    store.write_archive(path, partial, kept, replace=True)
    resumed = run_script(*argv)
    assert resumed.returncode == 0 and "3 finished runs restored" in resumed.stdout, resumed.stderr + resumed.stdout
    assert "2 of 2 runs already finished; running 0" in resumed.stdout and "1 of 2 runs already finished; running 1" in resumed.stdout
    assert json.loads((tmp_path / "out" / "table.json").read_text())["test_return"] == value["test_return"]  # one machine: bitwise
    assert store.archive_commands(path) == names
    archive = (tmp_path / "out" / "table_runs.tar.xz").read_bytes()
    for written in (tmp_path / "out" / "table.md", tmp_path / "out" / "table.json"):  # stopped before its table: the archive only
        written.unlink()
    refused = run_script(*[a if a != "2" else "3" for a in argv])  # its seed 2 runs would be lost from the archive
    assert refused.returncode == 2 and "holds runs of another check" in refused.stderr, refused.stderr
    assert (tmp_path / "out" / "table_runs.tar.xz").read_bytes() == archive and not (tmp_path / "out" / "table.md").exists()


@pytest.mark.slow
def test_the_precision_check_split_across_machines_tables_the_runs_each_made(tmp_path):
    from experiments import store
    from tests.helpers import run_script

    argv = tiny_precision_check(tmp_path)
    only = run_script(*argv, "--only", "bf16")  # the bf16 machine: its runs only, archived, no table
    assert only.returncode == 0 and "no table (--only)" in only.stdout, only.stderr + only.stdout
    archive = str(tmp_path / "out" / "table_runs.tar.xz")
    assert sorted(store.archive_commands(archive)) == ["bf16/train_teacher_td3__seed1", "bf16/train_teacher_td3__seed2"]
    assert not (tmp_path / "out" / "table.md").exists() and not (tmp_path / "out" / "table.json").exists()
    import shutil

    shutil.rmtree(tmp_path / "runs")  # another machine: the committed archive only; it trains fp32's runs and tables all four
    rest = run_script(*argv)
    assert rest.returncode == 0 and "2 finished runs restored" in rest.stdout, rest.stderr + rest.stdout
    assert "0 of 2 runs already finished; running 2" in rest.stdout and "2 of 2 runs already finished; running 0" in rest.stdout
    value = json.loads((tmp_path / "out" / "table.json").read_text())
    assert len(value["test_return"]["fp32"]) == len(value["test_return"]["bf16"]) == 2 and len(store.archive_commands(archive)) == 4
