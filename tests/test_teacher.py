"""The teacher file format: round trip, clear refusals, and the shipped teacher."""

import glob
import os

import numpy as np
import pytest
import torch

from common.checkpoint import save_checkpoint
from common.cli import UserError
from common.teacher import DEFAULT_TEACHER, load_teacher
from tests.helpers import ROOT, run_script, tiny_teacher


def test_round_trip_gives_the_same_q_values(tmp_path):
    original = tiny_teacher(tmp_path / "t.pt")
    loaded, meta = load_teacher(str(tmp_path / "t.pt"), "LunarLander-v3", 8, 4)
    obs = torch.randn(64, 8)
    assert torch.equal(original(obs), loaded(obs))
    assert not loaded.training and not any(p.requires_grad for p in loaded.parameters())
    assert meta["env_id"] == "LunarLander-v3" and meta["hidden_sizes"] == [16]


def test_loading_is_weights_only(tmp_path):
    """A pickle that would run code is refused, not run."""

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {tmp_path / 'pwned'}",))

    torch.save({"format": "stepscorer", "kind": "teacher", "x": Evil()}, tmp_path / "evil.pt")
    with pytest.raises(UserError, match="not a readable teacher file"):
        load_teacher(str(tmp_path / "evil.pt"))
    assert not (tmp_path / "pwned").exists()


def make_bad_files(tmp_path):
    tiny_teacher(tmp_path / "good.pt")
    data = (tmp_path / "good.pt").read_bytes()
    (tmp_path / "truncated.pt").write_bytes(data[: len(data) // 2])
    (tmp_path / "random.pt").write_bytes(np.random.default_rng(0).bytes(3000))
    torch.save({"weights": torch.zeros(3)}, tmp_path / "foreign.pt")
    save_checkpoint(str(tmp_path / "agent.pt"), "agent", {"env_id": "LunarLander-v3"}, {})
    tiny_teacher(tmp_path / "cartpole.pt", env_id="CartPole-v1", obs_dim=4, n_actions=2)


BAD_FILES = [
    ("truncated.pt", "not a readable teacher file"),
    ("random.pt", "not a readable teacher file"),
    ("foreign.pt", "is not a StepScorer checkpoint"),
    ("agent.pt", "holds an agent, not a teacher"),
    ("cartpole.pt", "is a teacher for CartPole-v1, not for LunarLander-v3"),
    ("missing.pt", "no teacher file at"),
]


@pytest.mark.parametrize("name, message", BAD_FILES)
def test_bad_teacher_file_gives_a_clear_error(tmp_path, name, message):
    make_bad_files(tmp_path)
    with pytest.raises(UserError, match=message):
        load_teacher(str(tmp_path / name), "LunarLander-v3", 8, 4)


@pytest.mark.slow
@pytest.mark.parametrize("name, message", [BAD_FILES[0], BAD_FILES[2]])
def test_no_traceback_reaches_the_user(tmp_path, name, message):
    make_bad_files(tmp_path)
    for script in ("ppo_prm.py", "train_teacher.py"):
        flag = "--teacher" if script == "ppo_prm.py" else "--evaluate"
        result = run_script(script, flag, str(tmp_path / name), "--runs-dir", str(tmp_path / "runs"))
        assert result.returncode != 0 and "Traceback" not in result.stderr
        assert result.stderr.startswith("error:") and message in result.stderr and result.stderr.strip().count("\n") == 0


SHIPPED = os.path.join(ROOT, DEFAULT_TEACHER)
# Greedy actions of the shipped teacher on fixed_states(); regenerate only when the teacher is replaced on purpose.
SHIPPED_GREEDY_ACTIONS = [1, 3, 1, 2, 1, 1, 2, 2, 3, 1, 1, 0, 2, 1, 3, 2, 1, 1, 2, 1, 1, 1, 2, 1, 1, 3, 1, 1, 1, 0, 1, 2]


def fixed_states():
    rng = np.random.default_rng(12345)
    low = np.array([-1.0, 0.0, -1.0, -1.0, -0.5, -0.5, 0.0, 0.0], np.float32)
    high = np.array([1.0, 1.4, 1.0, 0.5, 0.5, 0.5, 1.0, 1.0], np.float32)
    states = rng.uniform(low, high, size=(32, 8)).astype(np.float32)
    states[:, 6:] = states[:, 6:] > 0.5  # leg contacts are 0 or 1
    return torch.from_numpy(states)


def test_shipped_teacher_fits_lunar_lander_and_its_greedy_actions_are_stable():
    import gymnasium as gym

    env = gym.make("LunarLander-v3")
    q_network, meta = load_teacher(SHIPPED, "LunarLander-v3", env.observation_space.shape[0], int(env.action_space.n))
    assert meta["evaluation"]["episodes"] == 100
    assert meta["evaluation"]["mean_return"] >= 200 and meta["evaluation"]["solved_rate"] >= 0.75
    cost = meta["cost"]  # every env step it took: training, validation and its test
    assert cost["env_steps"] == cost["train_env_steps"] + cost["validation_env_steps"] + cost["test_env_steps"] > 500_000
    assert os.path.getsize(SHIPPED) < 1_000_000
    actions = q_network(fixed_states()).argmax(-1).tolist()
    assert actions == SHIPPED_GREEDY_ACTIONS


def train_small_teacher(tmp_path, name, total, *extra):
    """A CartPole DQN of a few hundred steps with a constant epsilon, so nothing in training depends on --total-timesteps."""
    import json

    import train_teacher

    args = train_teacher.parse_with_preset(["--env-id", "CartPole-v1", "--total-timesteps", str(total), "--learning-starts", "100",
                                            "--train-frequency", "4", "--gradient-steps", "1", "--target-network-frequency", "50",
                                            "--start-e", "0.3", "--end-e", "0.3", "--eval-interval", "400", "--eval-episodes", "2",
                                            "--test-episodes", "3", "--runs-dir", str(tmp_path / "runs"), "--run-name", name,
                                            "--save-path", str(tmp_path / name / "teacher.pt"), *extra])
    train_teacher.main(args)
    with open(tmp_path / name / "teacher.json") as f:
        return json.load(f)


def test_a_snapshot_is_the_network_at_its_step_with_the_cost_spent_up_to_it(tmp_path):
    full = train_small_teacher(tmp_path, "full", 800, "--snapshot-steps", "400", "800")
    train_small_teacher(tmp_path, "short", 400)  # stops at 400 and validates only there: its teacher is the step-400 network
    snapshot, snapshot_meta = load_teacher(str(tmp_path / "full" / "teacher_step400.pt"))
    stopped, stopped_meta = load_teacher(str(tmp_path / "short" / "teacher.pt"))
    assert all(torch.equal(a, b) for a, b in zip(snapshot.state_dict().values(), stopped.state_dict().values()))
    # the same network, the same validation and test episodes: the same cost, counted the same way
    assert snapshot_meta["cost"] == stopped_meta["cost"]
    assert snapshot_meta["evaluation"]["mean_return"] == stopped_meta["evaluation"]["mean_return"]
    assert snapshot_meta["cost"]["train_env_steps"] == 400 and snapshot_meta["total_timesteps"] == 400
    # later ones add the earlier snapshots' tests
    last = load_teacher(str(tmp_path / "full" / "teacher_step800.pt"))[1]["cost"]
    assert last["snapshot_test_env_steps"] == snapshot_meta["cost"]["test_env_steps"]
    assert last["env_steps"] == 800 + last["validation_env_steps"] + last["snapshot_test_env_steps"] + last["test_env_steps"]
    assert full["cost"]["snapshot_test_env_steps"] == snapshot_meta["cost"]["test_env_steps"] + last["test_env_steps"]
    assert full["cost"]["validation_env_steps"] == last["validation_env_steps"] > snapshot_meta["cost"]["validation_env_steps"]
    # validated often, the run's best network so far is not its step-400 one, and the snapshot still is that one
    often = train_small_teacher(tmp_path, "often", 400, "--snapshot-steps", "400", "--eval-interval", "100")
    assert often["evaluation"]["chosen_at_step"] != 400
    often_snapshot = load_teacher(str(tmp_path / "often" / "teacher_step400.pt"))[0]
    assert all(torch.equal(a, b) for a, b in zip(often_snapshot.state_dict().values(), stopped.state_dict().values()))


@pytest.mark.parametrize("steps", [["0"], ["900"], ["400", "400"]])
def test_snapshot_steps_outside_the_run_are_refused(steps, capsys):
    import train_teacher
    from tests.helpers import run_in_process

    code, err = run_in_process(train_teacher, ["--total-timesteps", "800", "--snapshot-steps", *steps], capsys)
    assert code == 2 and "--snapshot-steps must be distinct steps in 1..800" in err


@pytest.mark.parametrize("path", sorted(glob.glob(os.path.join(ROOT, "teachers", "**", "*.pt"), recursive=True)))
def test_every_shipped_teacher_loads_matches_its_json_and_counts_its_cost(path):
    import json

    from common.checkpoint import load_checkpoint
    from common.teacher import load_critic_teacher

    critic = load_checkpoint(path, "teacher")["meta"].get("teacher_kind") == "td3"  # a TD3 critic teacher: actor and twin critics
    _, meta = (load_critic_teacher if critic else load_teacher)(path)
    with open(os.path.splitext(path)[0] + ".json") as f:
        assert json.load(f)["evaluation"] == meta["evaluation"]
    assert meta["evaluation"]["episodes"] == 100 and meta["cost"]["train_env_steps"] == meta["total_timesteps"]
    cost = meta["cost"]
    assert cost["env_steps"] == sum(v for k, v in cost.items() if k != "env_steps")
    assert os.path.getsize(path) < (2_000_000 if critic else 450_000)  # a MiniGrid Q-network: 151 inputs, 256x256


def test_an_existing_teacher_is_kept_byte_for_byte_unless_overwrite_is_given(tmp_path, capsys):
    import json

    import train_teacher
    import train_teacher_td3
    from common.teacher import load_critic_teacher
    from tests.helpers import run_in_process

    tiny_teacher(tmp_path / "full" / "teacher.pt", env_id="CartPole-v1", obs_dim=4, n_actions=2)
    shipped = (tmp_path / "full" / "teacher.pt").read_bytes()
    for module in (train_teacher, train_teacher_td3):  # refused before any training: these would run for minutes
        code, err = run_in_process(module, ["--save-path", str(tmp_path / "full" / "teacher.pt")], capsys)
        assert code == 2, err
        assert err == f"error: {tmp_path / 'full' / 'teacher.pt'} exists: give --overwrite to replace it (nothing was written)\n"
    assert (tmp_path / "full" / "teacher.pt").read_bytes() == shipped and not (tmp_path / "runs").exists()
    (tmp_path / "lone" / "teacher.json").parent.mkdir()
    (tmp_path / "lone" / "teacher.json").write_text("{}")  # its JSON alone counts too, and so does a snapshot's
    (tmp_path / "ladder").mkdir()
    (tmp_path / "ladder" / "teacher_step400.pt").write_bytes(shipped)
    for argv in (["--save-path", str(tmp_path / "lone" / "teacher.pt")],
                 ["--save-path", str(tmp_path / "ladder" / "teacher.pt"), "--total-timesteps", "800", "--snapshot-steps", "400"]):
        code, err = run_in_process(train_teacher, argv, capsys)
        assert code == 2 and "exists: give --overwrite to replace it" in err
    assert (tmp_path / "lone" / "teacher.json").read_text() == "{}" and (tmp_path / "ladder" / "teacher_step400.pt").read_bytes() == shipped

    meta = train_small_teacher(tmp_path, "full", 200, "--overwrite")
    assert (tmp_path / "full" / "teacher.pt").read_bytes() != shipped and meta["gamma"] == 0.99  # a new teacher records its gamma
    train_teacher_td3.main(train_teacher_td3.parse_with_preset([
        "--env-id", "Pendulum-v1", "--total-timesteps", "80", "--learning-starts", "60", "--hidden-sizes", "8", "--batch-size", "16",
        "--eval-episodes", "1", "--test-episodes", "1", "--runs-dir", str(tmp_path / "runs"), "--run-name", "td3",
        "--progress-interval", "1e9", "--save-path", str(tmp_path / "full" / "teacher.pt"), "--overwrite"]))
    with open(tmp_path / "full" / "teacher.json") as f:
        assert json.load(f)["gamma"] == 0.98 and load_critic_teacher(str(tmp_path / "full" / "teacher.pt"))[1]["gamma"] == 0.98


def test_evaluate_honours_threads(tmp_path, monkeypatch, capsys):
    import train_teacher
    from tests.helpers import run_in_process

    tiny_teacher(tmp_path / "t.pt", env_id="CartPole-v1", obs_dim=4, n_actions=2)
    threads = []
    monkeypatch.setattr(torch, "set_num_threads", threads.append)
    code, err = run_in_process(train_teacher, ["--evaluate", str(tmp_path / "t.pt"), "--test-episodes", "1", "--threads", "2"], capsys)
    assert code == 0 and threads == [2], err


def pack_of_teachers(tmp_path, seeds, *extra):
    """Small CartPole teachers of these seeds trained in one process (--seeds); {seed: (teacher weights, episodes, its JSON)}."""
    import json

    import train_teacher
    from common.metrics import read_episodes

    folder = tmp_path / "_".join(map(str, seeds))
    args = train_teacher.parse_with_preset(["--env-id", "CartPole-v1", "--total-timesteps", "1200", "--learning-starts", "200",
                                            "--train-frequency", "4", "--gradient-steps", "2", "--batch-size", "32", "--hidden-sizes",
                                            "16", "--target-network-frequency", "100", "--eval-interval", "400", "--eval-episodes", "2",
                                            "--test-episodes", "2", "--seeds", *map(str, seeds), "--runs-dir", str(folder), "--run-name",
                                            "r{seed}", "--save-path", str(folder / "t{seed}.pt"), "--snapshot-steps", "600", *extra])
    train_teacher.main(args)
    out = {}
    for seed in seeds:
        with open(folder / f"t{seed}.json") as f:
            meta = json.load(f)
        out[seed] = (torch.load(folder / f"t{seed}.pt", weights_only=True)["state_dict"], read_episodes(str(folder / f"r{seed}")), meta)
    return out


def test_teachers_trained_in_one_process_are_each_a_run_of_its_own(tmp_path):
    """Seed 3's teacher is bit for bit the same first beside seed 4 as second beside seed 5 (no data, weight or draw is shared),
    its episodes before learning starts are its solo run's, and each seed has its own weights, validation and cost."""
    with_4, with_5, alone = pack_of_teachers(tmp_path, [3, 4]), pack_of_teachers(tmp_path, [5, 3]), pack_of_teachers(tmp_path, [3])
    weights, episodes, meta = with_4[3]
    assert all(torch.equal(weights[k], with_5[3][0][k]) for k in weights)
    assert all(np.array_equal(episodes[c], with_5[3][1][c]) for c in ("global_step", "return", "length"))
    assert meta["evaluation"] == with_5[3][2]["evaluation"] and meta["cost"] == with_5[3][2]["cost"]
    assert not any(torch.equal(weights[k], with_4[4][0][k]) for k in weights)  # and the two seeds' are not the same
    early = int((alone[3][1]["global_step"] <= 200).sum())  # episodes of random actions only: no network has acted yet
    assert early >= 5 and all(np.array_equal(episodes[c][:early], alone[3][1][c][:early]) for c in ("global_step", "return"))
    assert meta["seed"] == 3 and with_4[4][2]["seed"] == 4 and meta["seeds_in_process"] == 2 and "seeds_in_process" not in alone[3][2]
    assert os.path.exists(tmp_path / "3_4" / "t4_step600.pt") and os.path.exists(tmp_path / "3_4" / "r4" / "summary.json")


@pytest.mark.parametrize("argv, message", [
    (["--seeds", "1", "2", "--save-path", "t.pt"], "--save-path must hold {seed} when several --seeds share it"),
    (["--seeds", "1", "2", "--run-name", "r"], "--run-name must hold {seed} when several --seeds share it"),
    (["--seeds", "1", "1"], "--seeds must be distinct"),
    (["--seeds", "1", "2", "--evaluate", "teachers/LunarLander-v3.pt"], "--evaluate and --import-sb3 take one file")])
def test_teachers_of_several_seeds_refuse_what_they_cannot_share(tmp_path, argv, message, capsys):
    import train_teacher
    from tests.helpers import run_in_process

    code, err = run_in_process(train_teacher, ["--total-timesteps", "800", "--runs-dir", str(tmp_path), *argv], capsys)
    assert code == 2 and message in err and not os.listdir(tmp_path)


# The last commit before train_teacher.py had --seeds: one seed must still be its teacher, bit for bit (dqn_jsrl.py too).
BEFORE_TEACHER_PACKS = "476a965"
TINY_CARTPOLE = ["--env-id", "CartPole-v1", "--total-timesteps", "1500", "--learning-starts", "200", "--train-frequency", "4",
                 "--gradient-steps", "2", "--batch-size", "32", "--buffer-size", "2000", "--hidden-sizes", "16",
                 "--target-network-frequency", "100", "--eval-interval", "500", "--eval-episodes", "2", "--test-episodes", "2",
                 "--snapshot-steps", "1000", "--seed", "3", "--progress-interval", "1e9"]


@pytest.mark.slow
@pytest.mark.parametrize("script", ["train_teacher.py", "dqn_jsrl.py"])
def test_one_seed_is_bit_for_bit_the_teacher_the_code_before_teacher_packs_made(script, tmp_path, tmp_path_factory):
    import subprocess
    import sys

    from common.metrics import read_episodes
    from tests.test_seeds import old_tree

    before = old_tree(tmp_path_factory, BEFORE_TEACHER_PACKS)
    if before is None:
        pytest.skip(f"needs git and commit {BEFORE_TEACHER_PACKS} (a clone with its history)")
    extra = []
    if script == "dqn_jsrl.py":  # a guide that acts, its curriculum evaluating: JSRL's own lines run too
        tiny_teacher(tmp_path / "guide.pt", env_id="CartPole-v1", obs_dim=4, n_actions=2)
        extra = ["--teacher", str(tmp_path / "guide.pt"), "--guide-steps", "6", "--jsrl-eval-interval", "300", "--jsrl-eval-episodes", "2"]
    out = {}
    for name, cwd in (("before", before), ("now", ROOT)):
        result = subprocess.run([sys.executable, script, *TINY_CARTPOLE, *extra, "--runs-dir", str(tmp_path), "--run-name", name,
                                 "--save-path", str(tmp_path / name / "teacher.pt")], cwd=cwd, capture_output=True, text=True, timeout=300)
        assert result.returncode == 0, result.stderr[-800:]
        out[name] = [torch.load(tmp_path / name / f, weights_only=True)["state_dict"] for f in ("teacher.pt", "teacher_step1000.pt")]
    for now, then in zip(out["now"], out["before"]):
        assert now.keys() == then.keys() and all(torch.equal(now[k], then[k]) for k in now)
    now, then = read_episodes(str(tmp_path / "now")), read_episodes(str(tmp_path / "before"))
    assert all(np.array_equal(now[c], then[c]) for c in then)
    if script == "dqn_jsrl.py":  # its sampled mode is epsilon-greedy since 2530eb1 (a softmax of Q before): the same episodes' seeds
        lines = {name: (tmp_path / name / "eval.csv").read_bytes().splitlines() for name in ("now", "before")}
        assert [x for x in lines["now"] if b",sampled," not in x] == [x for x in lines["before"] if b",sampled," not in x]
        assert [x.split(b",")[:4] for x in lines["now"]] == [x.split(b",")[:4] for x in lines["before"]]
