"""An SB3 (Stable-Baselines3) DQN or TD3 model, a .zip of an MlpPolicy, as a teacher; nothing in it is ever unpickled.

An SB3 .zip holds policy.pth, the policy's state_dict (read here weights-only), and data, JSON of the model's attributes.
SB3 writes an attribute JSON cannot hold as {":type:", ":serialized:" (base64 cloudpickle), readable copies of its fields};
a ":serialized:" value is never decoded here. What an import needs is plain JSON: the policy class's module, policy_kwargs
(an activation_fn there is the str of its class), the spaces' types, shapes, sizes and bounds, gamma, num_timesteps, seed.
The hidden sizes are read off the weights' shapes.

SB3's MLPs are nn.Sequential of Linear and activation layers, as common.networks.mlp builds ours, so each Linear keeps its
index: q_net.q_net.N -> net.N (QNetwork); actor.mu.N -> actor.net.N, critic.qf0.N and qf1.N -> critic.q1.N and q2.N
(CriticTeacher). SB3's TD3 acts in the normalised action space ours does: its actor ends in tanh and its critics learn
on actions in [-1, 1] (its replay buffer stores them scaled), concatenated after the observation; the env gets the box's.
"""

import hashlib
import io
import json
import os
import re
import zipfile

import gymnasium as gym
import numpy as np
import torch

from common.cli import UserError
from common.teacher import CriticTeacher, QNetwork

ALGORITHMS = {"dqn": ("DQN", "train_teacher.py"), "td3": ("TD3", "train_teacher_td3.py")}  # its name, the script importing it
# activation_fn as data shows it -> its name in common.teacher.ACTIVATIONS; without one SB3's DQN and TD3 use ReLU
ACTIVATIONS = {"<class 'torch.nn.modules.activation.ReLU'>": "relu", "<class 'torch.nn.modules.activation.Tanh'>": "tanh"}
FLATTEN = "<class 'stable_baselines3.common.torch_layers.FlattenExtractor'>"  # an MlpPolicy's, with no weights
# policy_kwargs that leave an MlpPolicy's outputs as its weights give them (its sizes and critics are read off the weights)
HARMLESS_KWARGS = {"net_arch", "activation_fn", "n_critics", "share_features_extractor", "normalize_images", "optimizer_class",
                   "optimizer_kwargs"}
# each algorithm's networks in policy.pth -> ours (None: a target network, not needed)
NETWORKS = {"dqn": {"q_net.q_net": "net", "q_net_target.q_net": None},
            "td3": {"actor.mu": "actor.net", "critic.qf0": "critic.q1", "critic.qf1": "critic.q2", "actor_target.mu": None,
                    "critic_target.qf0": None, "critic_target.qf1": None}}
LAYER_KEY = re.compile(r"(?P<network>.+)\.(?P<index>\d+)\.(?P<param>weight|bias)")
VECNORMALIZE_FILES = ("vecnormalize.pkl", "vec_normalize.pkl")  # rl-zoo's (in a folder named as the zip), the HF Hub's
MAX_MEMBER_BYTES = 256 * 2**20  # far above any MLP's: a corrupt or hostile member must not fill the memory


def first_line(error: Exception) -> str:
    text = str(error).strip()
    return (text.splitlines()[0] if text else type(error).__name__)[:120]


def check_no_vecnormalize(path: str):
    """UserError if a VecNormalize statistics file is beside the zip: its networks read normalised observations."""
    folder, stem = os.path.dirname(os.path.abspath(path)), os.path.splitext(os.path.basename(path))[0]
    for where in (folder, os.path.join(folder, stem)):
        for name in VECNORMALIZE_FILES:
            if os.path.exists(os.path.join(where, name)):
                raise UserError(f"{path} has VecNormalize statistics beside it ({os.path.join(where, name)}): its networks read "
                                "normalised observations and a teacher here reads raw ones")


def read_zip(path: str):
    """(data as a dict, policy.pth's tensors by name, the SB3 version, the zip's sha256) of an SB3 model file."""
    if not os.path.isfile(path):
        raise UserError(f"no SB3 model file at {path}")
    check_no_vecnormalize(path)
    with open(path, "rb") as f:
        blob = f.read()
    try:
        with zipfile.ZipFile(io.BytesIO(blob)) as archive:
            members = {}
            for name in {"data", "policy.pth", "_stable_baselines3_version"} & set(archive.namelist()):
                with archive.open(name) as member:
                    members[name] = member.read(MAX_MEMBER_BYTES + 1)
    except Exception as e:  # noqa: BLE001  whatever a corrupt zip makes zipfile or zlib raise
        raise UserError(f"{path} is not a readable zip file ({first_line(e)})") from None
    missing = [name for name in ("policy.pth", "data") if name not in members]
    if missing:
        raise UserError(f"{path} is not an SB3 model: the zip has no {' and no '.join(missing)}")
    if any(len(content) > MAX_MEMBER_BYTES for content in members.values()):
        raise UserError(f"{path}: a member of the zip is over {MAX_MEMBER_BYTES // 2**20} MB, far too large for an MLP policy")
    try:
        data = json.loads(members["data"])
    except (ValueError, RecursionError) as e:  # not UTF-8, not JSON, or nested past Python's stack
        raise UserError(f"{path}: its data is not JSON ({first_line(e)})") from None
    try:
        weights = torch.load(io.BytesIO(members["policy.pth"]), map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001  whatever the weights-only unpickler or torch's zip reader raises
        raise UserError(f"{path}: its policy.pth is not plain weights (torch's weights-only loader refused it: {first_line(e)})") from None
    if not isinstance(data, dict):
        raise UserError(f"{path}: its data is not a JSON object")
    if not isinstance(weights, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in weights.items()):
        raise UserError(f"{path}: its policy.pth is not a state_dict of named tensors")
    version = members.get("_stable_baselines3_version", b"").decode(errors="replace").strip()[:40] or None
    return data, weights, version, hashlib.sha256(blob).hexdigest()


def check_algorithm(data: dict, path: str, algorithm: str):
    """UserError unless data's policy class is SB3's for algorithm (its module, a readable field of policy_class)."""
    policy = data.get("policy_class")
    module = policy.get("__module__") if isinstance(policy, dict) else None
    if not isinstance(module, str):
        raise UserError(f"{path} is not an SB3 model: its data names no policy class")
    match = re.fullmatch(r"stable_baselines3\.(\w+)\.policies", module)
    if not match:
        raise UserError(f"{path}: its policy class is from {module}, not from Stable-Baselines3's DQN or TD3")
    if match[1] != algorithm:
        # PPO and A2C share common.policies' actor-critic; of the two, only PPO saves a clip range
        found, script = ALGORITHMS.get(match[1], (match[1].upper(), None)) if match[1] != "common" else \
            ("PPO" if "clip_range" in data else "A2C", None)
        hint = f": import it with {script}" if script else "; only SB3 DQN and TD3 models are imported"
        raise UserError(f"{path} is an SB3 {found} model, not a {ALGORITHMS[algorithm][0]} one{hint}")


def activation_of(data: dict, path: str) -> str:
    """The hidden layers' activation, from policy_kwargs (SB3's default, ReLU, when it gives none); UserError for a
    policy_kwargs that changes the network in a way a teacher here cannot follow."""
    kwargs = data.get("policy_kwargs")
    if not isinstance(kwargs, dict):
        raise UserError(f"{path}: its data has no readable policy_kwargs, so its activation is unknown")
    readable = {k: v for k, v in kwargs.items() if k not in (":type:", ":serialized:")}
    for key, value in readable.items():
        plain_extractor = (key, value) in (("features_extractor_class", FLATTEN), ("features_extractor_kwargs", {}))
        if key not in HARMLESS_KWARGS and not plain_extractor:
            raise UserError(f"{path}: its policy_kwargs set {key} ({str(value)[:80]}), which a teacher here cannot follow")
    activation = readable.get("activation_fn")
    if activation is None:
        return "relu"
    if not isinstance(activation, str) or activation not in ACTIVATIONS:
        raise UserError(f"{path}: its activation_fn is {str(activation)[:80]}; a teacher here has ReLU or Tanh")
    return ACTIVATIONS[activation]


def space_of(data: dict, name: str, path: str) -> tuple[str, dict]:
    """(type name, e.g. "Box", and the readable fields) of data's observation_space or action_space."""
    space = data.get(name)
    if not isinstance(space, dict) or not isinstance(space.get(":type:"), str):
        raise UserError(f"{path}: its data has no readable {name}")
    return space[":type:"].rsplit(".", 1)[-1].rstrip("'>"), space


def bounds(text, size: int) -> np.ndarray | None:
    """A numpy array's str, as data holds a Box's low and high ("[-2. -2.]"), as floats; None if it is not size of them."""
    try:
        values = np.array([float(x) for x in str(text).replace("[", " ").replace("]", " ").split()])
    except ValueError:  # e.g. numpy's "..." in a long array
        return None
    return values if values.size == size else None


def check_spaces(data: dict, path: str, env_id: str, algorithm: str):
    """env_id's action space; UserError unless data's spaces are env_id's: the observation shape, and the number of
    actions (DQN) or the action box's shape and bounds (TD3: its actions are scaled to that box)."""
    try:
        with gym.make(env_id) as env:
            env_obs, env_actions = env.observation_space, env.action_space
    except gym.error.Error as e:
        raise UserError(f"unknown environment {env_id!r} ({e})") from None
    obs_type, obs = space_of(data, "observation_space", path)
    if obs_type != "Box":
        raise UserError(f"{path}: its observations are a {obs_type} space, not a Box (only an MlpPolicy on vectors is imported)")
    if obs.get("_shape") != list(env_obs.shape):
        raise UserError(f"{path}: its observations have shape {obs.get('_shape')}, {env_id}'s {list(env_obs.shape)}")
    action_type, actions = space_of(data, "action_space", path)
    if algorithm == "dqn":
        if not isinstance(env_actions, gym.spaces.Discrete):
            raise UserError(f"{env_id}'s actions are not Discrete: a DQN teacher is for discrete ones")
        if action_type != "Discrete" or str(actions.get("n")) != str(env_actions.n):
            size = actions.get("n", actions.get("_shape"))
            raise UserError(f"{path}: its actions are {action_type} {size}, {env_id}'s Discrete {env_actions.n}")
        return env_actions
    if not isinstance(env_actions, gym.spaces.Box) or len(env_actions.shape) != 1:
        raise UserError(f"{env_id} has no vector of continuous actions: a TD3 teacher is for those")
    if action_type != "Box" or actions.get("_shape") != list(env_actions.shape):
        size = actions.get("_shape", actions.get("n"))
        raise UserError(f"{path}: its actions are {action_type} {size}, {env_id}'s Box {list(env_actions.shape)}")
    for side, env_bound in (("low", env_actions.low), ("high", env_actions.high)):
        bound = bounds(actions.get(side), env_bound.size)
        if bound is None or not np.allclose(bound, env_bound, rtol=1e-6):
            raise UserError(f"{path}: its actions' {side} bound is {str(actions.get(side))[:80]}, {env_id}'s {env_bound.tolist()}")
    return env_actions


def mlp_weights(weights: dict, path: str, algorithm: str) -> tuple[dict, dict]:
    """(policy.pth's weights under our names, each of our networks' hidden sizes); UserError for a key an SB3 MlpPolicy of
    the algorithm does not have (a CnnPolicy's extractor, a third critic), or a network that is not one MLP."""
    names, layers = NETWORKS[algorithm], {}  # layers: SB3 network -> {Linear index: {"weight": ..., "bias": ...}}
    for key, tensor in weights.items():
        match = LAYER_KEY.fullmatch(key)
        if not match or match["network"] not in names:
            raise UserError(f"{path}: its policy.pth has {key}, which an SB3 {ALGORITHMS[algorithm][0]} MlpPolicy does not "
                            "(CnnPolicy, MultiInputPolicy and custom networks are not imported)")
        layers.setdefault(match["network"], {}).setdefault(int(match["index"]), {})[match["param"]] = tensor
    state, hidden = {}, {}
    for network, ours in names.items():
        if ours is None:
            continue
        if network not in layers:
            twin = " (a TD3 teacher has twin critics, where DDPG has one)" if network.startswith("critic") else ""
            raise UserError(f"{path}: its policy.pth has no {network}{twin}")
        linears = layers[network]
        indices = sorted(linears)
        if (indices != list(range(0, 2 * len(indices), 2)) or any(set(p) != {"weight", "bias"} for p in linears.values())
                or any(p["weight"].dim() != 2 or p["bias"].dim() != 1 for p in linears.values())):
            raise UserError(f"{path}: its {network} is not Linear layers with an activation between each two, as an MlpPolicy's")
        hidden[ours] = [linears[i]["weight"].shape[0] for i in indices[:-1]]
        state.update({f"{ours}.{i}.{param}": tensor for i in indices for param, tensor in linears[i].items()})
    bad = [key for key, tensor in state.items() if not torch.isfinite(tensor).all()]
    if bad:
        raise UserError(f"{path}: its weight {bad[0]} holds NaN or infinite values")
    return state, hidden


def load_into(network: torch.nn.Module, state: dict, path: str) -> torch.nn.Module:
    try:
        network.load_state_dict(state)
    except RuntimeError as e:  # its first line only names the network; the next says which weight and how
        detail = str(e).strip().splitlines()[1:2] or [type(e).__name__]
        raise UserError(f"{path}: its weights do not fit the spaces its data gives ({detail[0].strip()[:160]})") from None
    return network.eval().requires_grad_(False)


def read_model(path: str, env_id: str, algorithm: str):
    """(our-named weights, the teacher's meta but its evaluation and cost, SB3's num_timesteps) of the SB3 model at path,
    checked against env_id."""
    data, weights, version, sha256 = read_zip(path)
    check_algorithm(data, path, algorithm)
    activation = activation_of(data, path)
    env_actions = check_spaces(data, path, env_id, algorithm)
    steps, gamma, seed = data.get("num_timesteps"), data.get("gamma"), data.get("seed")
    if not isinstance(steps, int) or isinstance(steps, bool) or steps < 0:
        raise UserError(f"{path}: its data has no num_timesteps (SB3 always writes one), so its training is unknown")
    state, hidden = mlp_weights(weights, path, algorithm)
    if algorithm == "td3" and not hidden["actor.net"] == hidden["critic.q1"] == hidden["critic.q2"]:
        raise UserError(f"{path}: its actor's hidden sizes {hidden['actor.net']} are not its critics' {hidden['critic.q1']} "
                        f"and {hidden['critic.q2']}; a teacher here has one net_arch for all three")
    meta = dict(env_id=env_id, obs_dim=int(np.prod(data["observation_space"]["_shape"])),
                n_actions=int(env_actions.n) if algorithm == "dqn" else int(env_actions.shape[0]),
                hidden_sizes=hidden["net" if algorithm == "dqn" else "actor.net"], activation=activation,
                seed=seed if isinstance(seed, int) and not isinstance(seed, bool) else -1,  # -1: SB3 ran unseeded
                gamma=float(gamma) if isinstance(gamma, (int, float)) and not isinstance(gamma, bool) else None)
    if algorithm == "td3":
        meta.update(teacher_kind="td3", action_low=env_actions.low.tolist(), action_high=env_actions.high.tolist())
    meta.update(source=f"imported from SB3: {path}, sha256 {sha256}", sb3_version=version)
    return state, meta, steps


def import_dqn(path: str, env_id: str) -> tuple[QNetwork, dict, int]:
    """(frozen QNetwork, its meta but its evaluation and cost, the env steps SB3 trained it) from an SB3 DQN's .zip."""
    state, meta, steps = read_model(path, env_id, "dqn")
    q_network = QNetwork(meta["obs_dim"], meta["n_actions"], meta["hidden_sizes"], meta["activation"])
    return load_into(q_network, state, path), meta, steps


def import_td3(path: str, env_id: str) -> tuple[CriticTeacher, dict, int]:
    """(frozen CriticTeacher, its meta but its evaluation and cost, the env steps SB3 trained it) from an SB3 TD3's .zip."""
    state, meta, steps = read_model(path, env_id, "td3")
    teacher = CriticTeacher(meta["obs_dim"], meta["n_actions"], meta["hidden_sizes"], meta["activation"])
    return load_into(teacher, state, path), meta, steps
