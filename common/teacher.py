"""The teacher: a frozen Q-network that PRM reads regret from, and its file format.

Written by train_teacher.py, read by ppo_prm.py. The file carries what a loader must check before it
trusts the Q-values: env id, observation and action sizes, hidden sizes, plus how it was made (training
steps, seed, evaluation, command, code version).
"""

import os

import numpy as np
import torch
import torch.nn as nn

from common.cli import UserError
from common.checkpoint import NETWORK_META, check_env_match, check_network_meta, load_checkpoint, load_weights, save_checkpoint
from common.networks import mlp
from common.outputs import claim

TEACHERS_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "teachers")  # found from any working directory


def default_teacher(env_id: str) -> str:
    """Where the shipped teacher of env_id is: teachers/{env_id}.pt."""
    return os.path.join(TEACHERS_DIR, f"{env_id}.pt")


DEFAULT_TEACHER = default_teacher("LunarLander-v3")  # the paper's teacher
RANDOM_BASELINES = os.path.join(os.path.dirname(TEACHERS_DIR), "results", "random_baselines.json")  # python -m experiments.baselines


def score_range(meta: dict, env_id: str) -> tuple:
    """(random policy's mean return, the teacher's test mean return): the 0 and 1 of a return normalised to the teacher;
    UserError in one line if either is missing or the teacher is no better than random."""
    import json

    with open(RANDOM_BASELINES) as f:
        random_return = json.load(f)["tasks"].get(env_id, {}).get("mean")
    teacher_return = meta.get("evaluation", {}).get("mean_return")
    if random_return is None or teacher_return is None:
        raise UserError(f"no {'random' if random_return is None else 'teacher test'} return for {env_id} to normalise by "
                        f"({'python -m experiments.baselines' if random_return is None else 'train_teacher.py --evaluate'} records it)")
    if teacher_return <= random_return:
        raise UserError(f"the teacher's test return {teacher_return:.1f} is no better than random's {random_return:.1f} on {env_id}")
    return float(random_return), float(teacher_return)
REQUIRED_META = {**NETWORK_META, "total_timesteps": int, "seed": int}


# The activations a teacher's hidden layers may have, by the name its meta gives as "activation" (absent: relu, as DQN's
# and TD3's are); an imported SB3 teacher may have either.
ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh}


def mean_test_length(meta: dict, path: str) -> int:
    """The mean length of the teacher's test episodes (its test's env steps over its episodes); UserError in one line if it
    records none."""
    if "cost" not in meta:
        raise UserError(f"{path} does not record its test episodes' length: give --guide-steps")
    return round(meta["cost"]["test_env_steps"] / meta["evaluation"]["episodes"])


class QNetwork(nn.Module):
    """Observation -> one Q-value per discrete action (a ReLU MLP, as DQN uses, or a Tanh one)."""

    def __init__(self, obs_dim: int, n_actions: int, hidden_sizes=(256, 256), activation: str = "relu"):
        super().__init__()
        self.net = mlp(obs_dim, hidden_sizes, n_actions, activation=ACTIVATIONS[activation])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)


def relu_in_place() -> nn.ReLU:
    """ReLU overwriting its input, a Linear's output that nothing else keeps: the same numbers, one copy fewer (~5% of
    a TD3 gradient step on 400-300 nets)."""
    return nn.ReLU(inplace=True)


def td3_activation(name: str):
    """The hidden activation of a TD3 teacher's networks, by its name in ACTIVATIONS (ReLU in place)."""
    return relu_in_place if name == "relu" else ACTIVATIONS[name]


class TD3Actor(nn.Module):
    """Observation -> a deterministic action in [-1, 1]^act_dim (a ReLU MLP, then tanh), the env's box scaled."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes=(400, 300), activation: str = "relu"):
        super().__init__()
        self.net = nn.Sequential(*mlp(obs_dim, hidden_sizes, act_dim, activation=td3_activation(activation)), nn.Tanh())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)


class TwinQ(nn.Module):
    """Two critics (observation, action in [-1, 1]^act_dim) -> Q, trained alike; TD3 takes their minimum."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes=(400, 300), activation: str = "relu"):
        super().__init__()
        self.q1 = mlp(obs_dim + act_dim, hidden_sizes, 1, activation=td3_activation(activation))
        self.q2 = mlp(obs_dim + act_dim, hidden_sizes, 1, activation=td3_activation(activation))

    def forward(self, obs: torch.Tensor, action: torch.Tensor):
        x = torch.cat([obs, action], -1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


def scaler(low, high):
    """Maps a TD3 teacher's actions in [-1, 1] to the box [low, high] (the env's, as a teacher's meta records it)."""
    low, high = np.asarray(low, np.float32), np.asarray(high, np.float32)
    return lambda action: low + (np.asarray(action, np.float32) + 1.0) * 0.5 * (high - low)


class CriticTeacher(nn.Module):
    """A TD3 teacher: its actor mu and twin critics, for the continuous regret (Q = min of the two)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes=(400, 300), activation: str = "relu"):
        super().__init__()
        self.actor = TD3Actor(obs_dim, act_dim, hidden_sizes, activation)
        self.critic = TwinQ(obs_dim, act_dim, hidden_sizes, activation)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:  # the value of the teacher's own action, min(Q1, Q2)(s, mu(s))
        return torch.minimum(*self.critic(obs, self.actor(obs)))


def save_teacher(path: str, q_network: QNetwork, meta: dict, replace: bool = False):
    missing = [k for k in REQUIRED_META if k not in meta]
    assert not missing, f"teacher metadata lacks {missing}"
    save_checkpoint(path, "teacher", meta, q_network.state_dict(), replace)


def find_teacher(path: str | None, env_id: str) -> str:
    """The teacher file a run uses: path if given, else env_id's shipped one; UserError saying how to train one if it is missing."""
    if path is not None:
        return path
    path = default_teacher(env_id)
    if not os.path.exists(path):
        import gymnasium as gym

        from common.env import make_env

        relative = os.path.join("teachers", os.path.basename(path))
        with make_env(env_id) as env:  # only to name the script that trains this env's kind of teacher
            script = "train_teacher_td3.py" if isinstance(env.action_space, gym.spaces.Box) else "train_teacher.py"
        raise UserError(f"no teacher for {env_id} (looked for {relative}): train one with `python {script} --env-id {env_id} "
                        f"--save-path {relative}`")
    return path


def teacher_json(path: str) -> str:
    """The JSON beside a teacher file (its test, cost and command); UserError if it would be the teacher file itself."""
    json_path = os.path.splitext(path)[0] + ".json"
    if os.path.abspath(json_path) == os.path.abspath(path):
        raise UserError(f"{path}: a teacher's JSON is written beside it as {os.path.basename(json_path)}, the same file; give the "
                        "teacher another suffix (.pt)")
    return json_path


def check_overwrite(paths, overwrite: bool):
    """UserError in one line if a teacher file at one of paths, or the JSON beside it, exists and overwrite is not set: a
    command that makes a teacher never replaces one (a shipped one, say) by accident. Called before any training."""
    claim([file for path in paths for file in (path, teacher_json(path))], overwrite)



# how a loader names the kind of teacher a file holds, and the kind it wanted
FOUND = {"dqn": "a DQN teacher (discrete actions)", "td3": "a td3 teacher (a critic, continuous actions)"}
WANTED = {"dqn": "a DQN teacher (discrete actions)", "td3": "a TD3 critic teacher (continuous actions)"}


def load_kind(path: str, kind: str, network_cls, env_id: str | None, obs_dim: int | None, n_actions: int | None):
    """(frozen network_cls in eval mode, metadata) from a teacher file of the given teacher_kind (a file without one is
    a DQN teacher); UserError in one line if the file is of the other kind or does not fit."""
    payload = load_checkpoint(path, "teacher")
    meta = payload["meta"]
    found = meta.get("teacher_kind", "dqn")
    if found != kind:
        raise UserError(f"{path} is {FOUND.get(found, f'a {found} teacher')}, not {WANTED[kind]}")
    check_network_meta(meta, path, REQUIRED_META)
    activation = meta.get("activation", "relu")
    if activation not in ACTIVATIONS:
        raise UserError(f"{path}: metadata activation is {activation!r}, not one of {', '.join(ACTIVATIONS)}")
    if env_id is not None:
        check_env_match(meta, path, "teacher", env_id, obs_dim, n_actions)
    with torch.random.fork_rng(devices=[]):  # its random init is overwritten: it must not move the caller's RNG
        network = network_cls(meta["obs_dim"], meta["n_actions"], meta["hidden_sizes"], activation)
    load_weights(network, payload, path, probe_dim=meta["obs_dim"])
    network.eval().requires_grad_(False)
    return network, meta


def load_teacher(path: str, env_id: str | None = None, obs_dim: int | None = None, n_actions: int | None = None):
    """(frozen QNetwork in eval mode, metadata); UserError in one line if the file does not fit."""
    return load_kind(path, "dqn", QNetwork, env_id, obs_dim, n_actions)


def save_critic_teacher(path: str, teacher: CriticTeacher, meta: dict, replace: bool = False):
    missing = [k for k in REQUIRED_META if k not in meta]
    assert not missing and meta.get("teacher_kind") == "td3", f"critic teacher metadata lacks {missing or 'teacher_kind'}"
    save_checkpoint(path, "teacher", meta, teacher.state_dict(), replace)


def load_critic_teacher(path: str, env_id: str | None = None, obs_dim: int | None = None, act_dim: int | None = None):
    """(frozen CriticTeacher in eval mode, metadata) from a file of train_teacher_td3.py; UserError in one line if it does not fit.
    Its meta's n_actions is the action vector's size."""
    return load_kind(path, "td3", CriticTeacher, env_id, obs_dim, act_dim)
