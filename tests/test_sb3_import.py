"""--import-sb3: an SB3 DQN or TD3 (MlpPolicy) made a teacher, whose outputs are SB3's own, and broken zips refused in one line."""

import hashlib
import io
import json
import os
import shutil
import zipfile

import pytest
import torch

sb3 = pytest.importorskip("stable_baselines3")  # an optional extra: skipped, saying so, on README's install

import train_teacher  # noqa: E402
import train_teacher_td3  # noqa: E402
from common.teacher import load_critic_teacher, load_teacher  # noqa: E402
from tests.helpers import run_in_process, run_script  # noqa: E402


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """{"dqn": (zip path, model), "td3": ...}: a tiny SB3 DQN on CartPole-v1 and TD3 on Pendulum-v1, 300 steps, net_arch [32, 32]."""
    folder = tmp_path_factory.mktemp("sb3")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        dqn = sb3.DQN("MlpPolicy", "CartPole-v1", learning_starts=50, policy_kwargs=dict(net_arch=[32, 32]), seed=0, device="cpu")
        td3 = sb3.TD3("MlpPolicy", "Pendulum-v1", learning_starts=100, policy_kwargs=dict(net_arch=[32, 32]), seed=0, device="cpu")
        for name, model in (("dqn", dqn), ("td3", td3)):
            model.learn(300)
            (folder / name).mkdir()
            model.save(folder / name / "model.zip")
    finally:
        torch.set_num_threads(threads)
    return {"dqn": (folder / "dqn" / "model.zip", dqn), "td3": (folder / "td3" / "model.zip", td3)}


def imported_json(save_path) -> dict:
    with open(os.path.splitext(save_path)[0] + ".json") as f:
        return json.load(f)


def check_source_and_cost(meta: dict, zip_path, episodes: int):
    digest = hashlib.sha256(zip_path.read_bytes()).hexdigest()
    assert meta["source"] == f"imported from SB3: {zip_path}, sha256 {digest}"
    assert meta["evaluation"]["episodes"] == episodes and meta["evaluation"]["seeds"] == f"1000000..{1000000 + episodes - 1}"
    assert meta["cost"]["env_steps"] is None and meta["cost"]["train_env_steps"] == meta["total_timesteps"] == 300  # SB3's num_timesteps
    assert meta["cost"]["test_env_steps"] > 0 and meta["gamma"] == 0.99 and meta["activation"] == "relu"


def test_an_imported_dqn_gives_sb3s_q_values_and_is_a_teacher_file(models, tmp_path):
    zip_path, model = models["dqn"]
    save_path = tmp_path / "teachers" / "CartPole-v1.pt"
    result = run_script("train_teacher.py", "--import-sb3", str(zip_path), "--env-id", "CartPole-v1", "--save-path", str(save_path))
    assert result.returncode == 0, result.stderr
    q_network, meta = load_teacher(str(save_path), "CartPole-v1", 4, 2)
    assert meta["hidden_sizes"] == [32, 32] and meta == imported_json(save_path)
    check_source_and_cost(meta, zip_path, 100)  # the project's 100 test seeds
    obs = torch.randn(256, 4, generator=torch.Generator().manual_seed(0)) * 2
    with torch.no_grad():
        torch.testing.assert_close(q_network(obs), model.q_net(obs))

    from experiments.collect import teacher_info  # the report's reader: the cost is a bound, SB3's training steps

    info = teacher_info(str(save_path))
    assert info["cost"] == 300 and info["cost_is_bound"] and info["source"] == meta["source"]


def test_an_imported_td3_gives_sb3s_actor_and_critics_and_is_a_critic_teacher_file(models, tmp_path):
    zip_path, model = models["td3"]
    save_path = tmp_path / "Pendulum-v1.pt"
    result = run_script("train_teacher_td3.py", "--import-sb3", str(zip_path), "--env-id", "Pendulum-v1", "--save-path", str(save_path),
                        "--test-episodes", "5")
    assert result.returncode == 0, result.stderr
    teacher, meta = load_critic_teacher(str(save_path), "Pendulum-v1", 3, 1)
    assert meta["teacher_kind"] == "td3" and meta["action_low"] == [-2.0] and meta["action_high"] == [2.0]
    check_source_and_cost(meta, zip_path, 5)
    generator = torch.Generator().manual_seed(0)
    obs, actions = torch.randn(256, 3, generator=generator) * 3, torch.rand(256, 1, generator=generator) * 2 - 1
    with torch.no_grad():
        torch.testing.assert_close(teacher.actor(obs), model.actor(obs))  # both in [-1, 1], scaled to the box alike
        for ours, theirs in zip(teacher.critic(obs, actions), model.critic(obs, actions)):
            torch.testing.assert_close(ours, theirs.squeeze(-1))
    observation = obs[:8].numpy()
    to_env = train_teacher_td3.scaler(meta["action_low"], meta["action_high"])
    torch.testing.assert_close(torch.from_numpy(to_env(teacher.actor(obs[:8]).numpy())),
                               torch.from_numpy(model.predict(observation, deterministic=True)[0]))


def test_a_tanh_dqn_is_imported_with_its_activation(tmp_path):
    model = sb3.DQN("MlpPolicy", "CartPole-v1", policy_kwargs=dict(net_arch=[8], activation_fn=torch.nn.Tanh), seed=0, device="cpu")
    model.save(tmp_path / "tanh.zip")  # untrained: num_timesteps 0
    train_teacher.main(train_teacher.parse_with_preset(["--import-sb3", str(tmp_path / "tanh.zip"), "--env-id", "CartPole-v1",
                                                        "--save-path", str(tmp_path / "tanh.pt"), "--test-episodes", "2"]))
    q_network, meta = load_teacher(str(tmp_path / "tanh.pt"))
    assert meta["activation"] == "tanh" and any(isinstance(m, torch.nn.Tanh) for m in q_network.modules())
    obs = torch.randn(64, 4) * 2
    with torch.no_grad():
        torch.testing.assert_close(q_network(obs), model.q_net(obs))


def rezip(source, target, replace=None, drop=()):
    """A copy of the zip at source written to target, with the members in drop left out and those in replace replaced."""
    replace = replace or {}
    with zipfile.ZipFile(source) as old, zipfile.ZipFile(target, "w") as new:
        for name in old.namelist():
            if name not in drop and name not in replace:
                new.writestr(name, old.read(name))
        for name, content in replace.items():
            new.writestr(name, content)
    return target


def weights_bytes(obj) -> bytes:
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return buffer.getvalue()


def with_data(source, target, **fields):
    """The zip with its data's fields replaced."""
    with zipfile.ZipFile(source) as z:
        data = json.loads(z.read("data"))
    return rezip(source, target, replace={"data": json.dumps({**data, **fields})})


def with_weights(source, target, change):
    with zipfile.ZipFile(source) as z:
        weights = torch.load(io.BytesIO(z.read("policy.pth")), weights_only=True)
    return rezip(source, target, replace={"policy.pth": weights_bytes(change(weights))})


class CodeOnLoad:
    """A pickle that runs a command when it is loaded: it must be refused, never run."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def cnn_keys(weights):
    """A CnnPolicy's key set: a convolutional features extractor before the same head."""
    return {"q_net.features_extractor.cnn.0.weight": torch.zeros(32, 4, 8, 8), "q_net.features_extractor.cnn.0.bias": torch.zeros(32),
            **weights}


def copied(source, target):
    shutil.copy(source, target)
    return target


def written(target, content: bytes):
    target.write_bytes(content)
    return target


def saved(model, target):
    model.save(target)
    return target


def vecnormalize_beside(source, target):
    (target.parent / "vecnormalize.pkl").write_bytes(b"statistics")
    return copied(source, target)


# (what is wrong, the script's algorithm [<the zip's, if another], --env-id, how the bad zip is made from the good one at a path,
#  the error, or the errors any of which it may be)
BROKEN = [
    ("random bytes", "dqn", "CartPole-v1", lambda good, bad: written(bad, os.urandom(5000)), "is not a readable zip file"),
    ("no policy.pth", "dqn", "CartPole-v1", lambda good, bad: rezip(good, bad, drop=("policy.pth",)), "the zip has no policy.pth"),
    ("no data", "dqn", "CartPole-v1", lambda good, bad: rezip(good, bad, drop=("data",)), "the zip has no data"),
    ("data not JSON", "dqn", "CartPole-v1", lambda good, bad: rezip(good, bad, replace={"data": b"{net_arch: [32"}),
     "its data is not JSON"),
    ("pickled code", "dqn", "CartPole-v1",
     lambda good, bad: rezip(good, bad, replace={"policy.pth": weights_bytes({"q_net.q_net.0.weight": CodeOnLoad(bad.parent / "ran")})}),
     "its policy.pth is not plain weights"),
    # a truncated zip may still show a zip: policy.pth inside it is one (torch's format), stored as it is
    ("truncated", "dqn", "CartPole-v1", lambda good, bad: written(bad, good.read_bytes()[:-300]),
     ("is not a readable zip file", "is not an SB3 model: the zip has no policy.pth")),
    ("truncated to half", "dqn", "CartPole-v1", lambda good, bad: written(bad, good.read_bytes()[: len(good.read_bytes()) // 2]),
     ("is not a readable zip file", "is not an SB3 model: the zip has no policy.pth")),
    ("CnnPolicy keys", "dqn", "CartPole-v1", lambda good, bad: with_weights(good, bad, cnn_keys),
     "policy.pth has q_net.features_extractor.cnn.0.weight, which an SB3 DQN MlpPolicy does not"),
    ("ELU activation", "dqn", "CartPole-v1",
     lambda good, bad: with_data(good, bad, policy_kwargs={":type:": "<class 'dict'>", ":serialized:": "never decoded", "net_arch": [32],
                                                            "activation_fn": "<class 'torch.nn.modules.activation.ELU'>"}),
     "its activation_fn is <class 'torch.nn.modules.activation.ELU'>; a teacher here has ReLU or Tanh"),
    ("no policy_kwargs", "dqn", "CartPole-v1", lambda good, bad: with_data(good, bad, policy_kwargs=None), "its activation is unknown"),
    ("a custom extractor", "dqn", "CartPole-v1",
     lambda good, bad: with_data(good, bad, policy_kwargs={"features_extractor_class": "<class 'my.Extractor'>"}),
     "its policy_kwargs set features_extractor_class"),
    ("vecnormalize.pkl beside", "dqn", "CartPole-v1", vecnormalize_beside, "has VecNormalize statistics beside it"),
    ("another env's observations", "dqn", "Acrobot-v1", copied,
     "its observations have shape [4], Acrobot-v1's [6]"),
    ("another env's actions", "dqn", "CartPole-v1",
     lambda good, bad: with_data(good, bad, action_space={":type:": "<class 'gymnasium.spaces.discrete.Discrete'>", "n": "3"}),
     "its actions are Discrete 3, CartPole-v1's Discrete 2"),
    ("weights unlike its spaces", "dqn", "CartPole-v1",
     lambda good, bad: with_weights(good, bad, lambda w: {**w, "q_net.q_net.0.weight": torch.zeros(32, 5)}),
     "its weights do not fit the spaces its data gives (size mismatch for net.0.weight"),
    ("a NaN weight", "dqn", "CartPole-v1",
     lambda good, bad: with_weights(good, bad, lambda w: {**w, "q_net.q_net.0.bias": torch.full((32,), float("nan"))}),
     "its weight net.0.bias holds NaN"),
    ("another algorithm", "dqn", "CartPole-v1",
     lambda good, bad: with_data(good, bad, policy_class={":type:": "<class 'abc.ABCMeta'>",
                                                           "__module__": "stable_baselines3.sac.policies"}),
     "is an SB3 SAC model, not a DQN one; only SB3 DQN and TD3 models are imported"),
    ("no policy class", "dqn", "CartPole-v1", lambda good, bad: with_data(good, bad, policy_class=None), "its data names no policy class"),
    ("a PPO", "dqn", "CartPole-v1", lambda good, bad: saved(sb3.PPO("MlpPolicy", "CartPole-v1", n_steps=8, batch_size=8), bad),
     "is an SB3 PPO model, not a DQN one; only SB3 DQN and TD3 models are imported"),
    ("an A2C", "td3", "Pendulum-v1", lambda good, bad: saved(sb3.A2C("MlpPolicy", "Pendulum-v1", n_steps=8), bad),
     "is an SB3 A2C model, not a TD3 one; only SB3 DQN and TD3 models are imported"),
    ("a DQN to the TD3 script", "td3<dqn", "Pendulum-v1", copied,
     "is an SB3 DQN model, not a TD3 one: import it with train_teacher.py"),
    ("a TD3 to the DQN script", "dqn<td3", "Pendulum-v1", copied,
     "is an SB3 TD3 model, not a DQN one: import it with train_teacher_td3.py"),
    ("one critic (DDPG)", "td3", "Pendulum-v1",
     lambda good, bad: with_weights(good, bad, lambda w: {k: v for k, v in w.items() if ".qf1." not in k}),
     "its policy.pth has no critic.qf1"),
    ("actor and critics of other sizes", "td3", "Pendulum-v1",
     lambda good, bad: saved(sb3.TD3("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=dict(pi=[8], qf=[16]))), bad),
     "its actor's hidden sizes [8] are not its critics' [16] and [16]"),
    ("another action box", "td3", "Pendulum-v1",
     lambda good, bad: with_data(good, bad, action_space={":type:": "<class 'gymnasium.spaces.box.Box'>", "_shape": [1], "low": "[-1.]",
                                                          "high": "[1.]"}),
     "its actions' low bound is [-1.], Pendulum-v1's [-2.0]"),
]


@pytest.mark.parametrize("what, algorithms, env_id, make, message", BROKEN, ids=[case[0] for case in BROKEN])
def test_a_broken_or_unfit_zip_is_refused_in_one_line_and_nothing_is_written(models, tmp_path, capsys, what, algorithms, env_id, make,
                                                                               message):
    script_algorithm, _, zip_algorithm = algorithms.partition("<")
    bad = make(models[zip_algorithm or script_algorithm][0], tmp_path / "model.zip")
    out = tmp_path / "out"
    module = train_teacher if script_algorithm == "dqn" else train_teacher_td3
    code, err = run_in_process(module, ["--import-sb3", str(bad), "--env-id", env_id, "--save-path", str(out / "teacher.pt")], capsys)
    assert code == 2 and err.startswith("error: ") and err.strip().count("\n") == 0, err
    assert any(m in err for m in ((message,) if isinstance(message, str) else message)), err
    assert not out.exists() and not (tmp_path / "ran").exists()


def test_a_user_sees_one_line_from_a_new_process_too(tmp_path):
    (tmp_path / "model.zip").write_bytes(b"PK\x03\x04 not really a zip")
    result = run_script("train_teacher_td3.py", "--import-sb3", str(tmp_path / "model.zip"), "--env-id", "Pendulum-v1",
                        "--save-path", str(tmp_path / "out.pt"))
    assert result.returncode == 2 and result.stderr.startswith("error: ") and result.stderr.strip().count("\n") == 0, result.stderr
    assert "is not a readable zip file" in result.stderr and not (tmp_path / "out.pt").exists()


@pytest.mark.parametrize("algorithm", ["dqn", "td3"])
def test_an_import_replaces_an_existing_teacher_only_with_overwrite(models, tmp_path, capsys, algorithm):
    zip_path, _ = models[algorithm]
    module, env_id = (train_teacher, "CartPole-v1") if algorithm == "dqn" else (train_teacher_td3, "Pendulum-v1")
    save_path = tmp_path / "teacher.pt"
    save_path.write_bytes(b"a shipped teacher")
    (tmp_path / "teacher.json").write_text("{}")
    argv = ["--import-sb3", str(zip_path), "--env-id", env_id, "--save-path", str(save_path), "--test-episodes", "1"]
    code, err = run_in_process(module, argv, capsys)
    assert code == 2 and f"{save_path} exists: give --overwrite to replace it" in err and err.strip().count("\n") == 0
    assert save_path.read_bytes() == b"a shipped teacher" and (tmp_path / "teacher.json").read_text() == "{}"
    code, err = run_in_process(module, [*argv, "--overwrite"], capsys)
    assert code == 0, err
    assert (load_teacher if algorithm == "dqn" else load_critic_teacher)(str(save_path))[1]["source"].startswith("imported from SB3")


def test_an_import_needs_a_save_path(models, capsys):
    code, err = run_in_process(train_teacher, ["--import-sb3", str(models["dqn"][0]), "--env-id", "CartPole-v1"], capsys)
    assert code == 2 and "--import-sb3 needs --save-path" in err
