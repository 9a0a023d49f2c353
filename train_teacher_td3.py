"""Teacher for continuous actions: TD3 (Fujimoto et al., 2018), whose actor and twin critics the continuous regret reads.

TD3 is DDPG with three changes, each visible below: twin critics and the minimum of their targets (against
over-estimation), target policy smoothing (clipped noise on the target action), and actor and target updates
every --policy-frequency critic updates. The defaults follow --env-id: rl-zoo's tuned TD3 settings (PRESETS). As
train_teacher.py does for DQN, the greedy actor is validated every --eval-interval steps and the best networks are
kept; they are tested on 100 disjoint-seed episodes and saved as a teacher file whose teacher_kind is "td3".

    python train_teacher_td3.py --save-path teachers/LunarLanderContinuous-v3.pt
    python train_teacher_td3.py --env-id Pendulum-v1 --save-path teachers/Pendulum-v1.pt
    python train_teacher_td3.py --evaluate teachers/LunarLanderContinuous-v3.pt
    python train_teacher_td3.py --snapshot-steps 100000 200000 --save-path teachers/ladder/LunarLanderContinuous-v3.pt
    python train_teacher_td3.py --import-sb3 td3-Pendulum-v1.zip --env-id Pendulum-v1 --save-path teachers/sb3/Pendulum-v1.pt

Actions: the actor's tanh gives [-1, 1]^act_dim, the space the critics see and the noise is added in; the env gets
it scaled to its box.

--precision bf16 runs the networks' matmuls in bfloat16 (torch.autocast; weights and Adam state stay fp32), for a CPU
with bf16 units (AVX512-BF16, AMX); without them it is emulated and slower, and a warning says so. fp32 is the default.

--snapshot-steps saves the networks as they are at each listed step (not the best so far), tested like the final teacher,
as {save_path stem}_step{N}.pt with its JSON, as train_teacher.py does: one run gives teachers of graded strength.

--import-sb3 takes an SB3 TD3 (MlpPolicy) instead of training one (common/sb3_import.py: nothing is unpickled; SB3's
actions are in the same [-1, 1] space), tests it the same way and records where it came from; its cost is unknown. An
existing --save-path, or its JSON, is refused unless --overwrite is given.
"""

import common  # noqa: F401  first: a Ctrl-C during the slow imports below ends in one line (see common/__init__.py)
import copy
import functools
import importlib.util
import json
import os
import random
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F

from common.checkpoint import provenance
from common import cli
from common.cli import UserError, check_finite, check_flags, raise_if_stopped, run_command
from common.env import SameStepEnvs
from common.evaluate import EVAL_SEED_OFFSET, evaluate_policy, summarize_returns
from common.metrics import EpisodeLog, new_run_dir, probe_wandb, run_writer, snapshot_line, teacher_progress_line, write_summary
from common.networks import FlatAdam, NumpyMLP, flatten_parameters
from common.sb3_import import import_td3
from common.outputs import write_json
from common.teacher import CriticTeacher, check_overwrite, load_critic_teacher, save_critic_teacher, teacher_json
from train_teacher import snapshot_path

VALIDATION_SEED_OFFSET = 2_000_000  # as train_teacher.py: disjoint from training's and the test's


@dataclass
class Args:
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment (part of the run name)"""
    seed: int = 1
    """seed of the run (python, numpy, torch and the env)"""
    threads: int = 1
    """torch threads of this process"""
    runs_dir: str = "runs"
    """folder of run folders: TensorBoard events, episodes.csv, summary.json"""
    run_name: str | None = None
    """the run folder's name; default {env_id}__{exp_name}__{seed}__{unix time}"""
    save_path: str | None = None
    """where the teacher goes (a JSON with its evaluation is written beside it); default runs/{run_name}/teacher.pt"""
    evaluate: str | None = None
    """evaluate this teacher file on --test-episodes episodes and exit, no training"""
    import_sb3: str | None = None
    """an SB3 TD3 (a .zip of an MlpPolicy) to import as the teacher, not train one: it must fit --env-id; tested, saved to --save-path"""
    overwrite: bool = False
    """replace an existing --save-path (and its JSON, and its snapshots'); without it one is refused before any training"""
    progress_interval: float = 10.0
    """seconds between two progress lines on stdout"""
    track: bool = False
    """also log every TensorBoard scalar to Weights & Biases (pip install -e .[track]; WANDB_MODE=offline is honoured)"""
    wandb_project_name: str = "stepscorer"
    """the W&B project of --track"""
    wandb_entity: str | None = None
    """the W&B entity (user or team) of --track; default: yours"""

    # Algorithm: rl-zoo's tuned TD3 for LunarLanderContinuous; other envs take their PRESETS as defaults
    env_id: str = "LunarLanderContinuous-v3"
    """the id of the Gymnasium environment (continuous actions)"""
    total_timesteps: int = 300_000
    """total environment steps"""
    learning_rate: float = 1e-3
    """learning rate of the actor's and the critics' Adam"""
    buffer_size: int = 200_000
    """replay buffer capacity (transitions)"""
    gamma: float = 0.98
    """discount factor"""
    tau: float = 0.005
    """target networks move this fraction of the way to the online ones at each actor update"""
    batch_size: int = 256
    """transitions per gradient step (SB3's TD3 default)"""
    exploration_noise: float = 0.1
    """std of the Gaussian noise on the actor's action while collecting, in the [-1, 1] action space"""
    learning_starts: int = 10_000
    """environment steps of uniformly random actions before learning starts"""
    train_frequency: int = 1
    """environment steps between two training phases"""
    gradient_steps: int = 1
    """critic updates per training phase"""
    policy_noise: float = 0.2
    """std of the target policy smoothing noise"""
    noise_clip: float = 0.5
    """the smoothing noise is clipped to +- this"""
    policy_frequency: int = 2
    """critic updates per actor update (and target update)"""
    hidden_sizes: tuple[int, ...] = (400, 300)
    """hidden layer widths of the actor and of each critic"""
    precision: Literal["fp32", "bf16"] = "fp32"
    """the networks' matmuls in fp32, or in bf16 (torch.autocast; weights and Adam state stay fp32; fast only with bf16 units)"""

    # Choosing and testing the teacher
    eval_interval: int = 10_000
    """environment steps between two validations of the greedy actor (the best is kept)"""
    eval_episodes: int = 10
    """episodes per validation"""
    test_episodes: int = 100
    """episodes of the final test (seeds disjoint from training and validation)"""
    snapshot_steps: tuple[int, ...] = ()
    """env steps at which the networks are saved and tested as a teacher of their own, beside --save-path"""


# rl-zoo's tuned TD3 hyperparameters (rl-baselines3-zoo, hyperparams/td3.yml) as these flags' defaults for that env; rl-zoo
# trains once an episode with as many gradient steps as it had steps, here one gradient step per env step.
PRESETS = {
    "LunarLanderContinuous-v3": {},
    "Pendulum-v1": dict(total_timesteps=20_000, learning_starts=10_000, eval_interval=2_000),
    # rl-zoo's MuJoCo defaults (Hopper, HalfCheetah, Walker2d, Ant: 1M steps, a gradient step an env step); validated every
    # 25k steps, as rl-zoo evaluates, since an episode is up to 1,000 steps
    **{env_id: dict(total_timesteps=1_000_000, buffer_size=1_000_000, gamma=0.99, learning_starts=10_000, eval_interval=25_000)
       for env_id in ("Hopper-v5", "HalfCheetah-v5", "Walker2d-v5", "Ant-v5")},
}


def parse_with_preset(argv=None) -> Args:
    """The flags, with --env-id's PRESETS entry as their defaults."""
    return cli.parse_with_preset(Args, PRESETS, argv)


class ReplayBuffer:
    """A ring buffer of transitions in numpy arrays; next_obs is the true next observation, actions are in [-1, 1]."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int):
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.actions = np.zeros((capacity, act_dim), np.float32)
        self.rewards = np.zeros(capacity, np.float32)
        self.terminated = np.zeros(capacity, np.float32)
        self.capacity, self.size, self.pos = capacity, 0, 0

    def add(self, obs, next_obs, action, reward, terminated):
        self.obs[self.pos], self.next_obs[self.pos], self.actions[self.pos] = obs, next_obs, action
        self.rewards[self.pos], self.terminated[self.pos] = reward, terminated
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator):
        idx = rng.integers(0, self.size, batch_size)
        return tuple(torch.from_numpy(a[idx]) for a in (self.obs, self.actions, self.rewards, self.next_obs, self.terminated))


def check_args(args: Args):
    check_flags(args, positive=("total_timesteps", "batch_size", "buffer_size", "train_frequency", "gradient_steps", "policy_frequency",
                                "eval_interval", "eval_episodes", "test_episodes", "threads", "learning_rate"),
                non_negative=("learning_starts", "progress_interval", "exploration_noise", "policy_noise", "noise_clip"),
                unit_interval=("gamma", "tau"))
    steps = args.snapshot_steps
    if not all(0 < step <= args.total_timesteps for step in steps) or len(set(steps)) != len(steps):
        raise UserError(f"--snapshot-steps must be distinct steps in 1..{args.total_timesteps} (--total-timesteps), not {steps}")
    if not args.hidden_sizes or not all(isinstance(h, int) and h > 0 for h in args.hidden_sizes):
        raise UserError(f"--hidden-sizes must be positive whole numbers, not {args.hidden_sizes}")
    if args.import_sb3 and args.evaluate:
        raise UserError("--import-sb3 and --evaluate: give one of them")
    if args.track and importlib.util.find_spec("wandb") is None:  # refused before anything runs
        raise UserError("--track needs wandb: pip install -e .[track]")


def scaler(low, high):
    """Maps actions in [-1, 1] to the box [low, high] (the env's, as a teacher's meta records it)."""
    low, high = np.asarray(low, np.float32), np.asarray(high, np.float32)
    return lambda action: low + (np.asarray(action, np.float32) + 1.0) * 0.5 * (high - low)


def test_and_save(path: str, teacher: CriticTeacher, args: Args, about: dict, spent: dict, cost_known: bool = True,
                  **evaluation_notes) -> dict:
    """Test the greedy actor on --test-episodes disjoint-seed episodes, then save the teacher with its meta (and a JSON).
    spent: the env steps taken before this test (train_env_steps, validation_env_steps, snapshot_test_env_steps); the
    cost is those plus this test's. cost_known False (an imported teacher): its env steps in all are unknown, env_steps None."""
    to_env = scaler(about["action_low"], about["action_high"])
    returns, lengths = evaluate_policy(lambda obs: to_env(teacher.actor(obs)[0].detach().numpy()), args.env_id, args.test_episodes,
                                       EVAL_SEED_OFFSET)
    evaluation = {**summarize_returns(returns, args.env_id), "seeds": f"{EVAL_SEED_OFFSET}..{EVAL_SEED_OFFSET + args.test_episodes - 1}",
                  **evaluation_notes}
    cost = dict(**spent, test_env_steps=int(lengths.sum()))
    cost["env_steps"] = sum(cost.values()) if cost_known else None
    meta = dict(about, total_timesteps=spent["train_env_steps"], evaluation=evaluation, cost=cost)
    save_critic_teacher(path, teacher, meta, args.overwrite)
    write_json(teacher_json(path), meta, args.overwrite, indent=2)
    return meta


def evaluate_file(path: str, episodes: int):
    teacher, meta = load_critic_teacher(path)
    to_env = scaler(meta["action_low"], meta["action_high"])
    returns, _ = evaluate_policy(lambda obs: to_env(teacher.actor(obs)[0].numpy()), meta["env_id"], episodes, EVAL_SEED_OFFSET)
    result = summarize_returns(returns, meta["env_id"])
    print(json.dumps({"teacher": path, "env_id": meta["env_id"], **result}))
    return result


def import_teacher(args: Args) -> str:
    """--import-sb3: the SB3 TD3's actor and critics as a teacher file at --save-path, tested as a trained teacher is."""
    if args.save_path is None:
        raise UserError("--import-sb3 needs --save-path: where the imported teacher goes")
    check_overwrite([args.save_path], args.overwrite)
    made_by = provenance()
    teacher, about, sb3_steps = import_td3(args.import_sb3, args.env_id)
    meta = test_and_save(args.save_path, teacher, args, dict(about, **made_by), dict(train_env_steps=sb3_steps), cost_known=False)
    evaluation = meta["evaluation"]
    print(f"{args.import_sb3} imported as a teacher to {args.save_path}: test mean raw return {evaluation['mean_return']:.1f} "
          f"+- {evaluation['std_return']:.1f} (sample std), solved rate {evaluation['solved_rate']} over {args.test_episodes} episodes; "
          f"cost unknown (SB3 counted {sb3_steps:,} training steps)")
    return args.save_path


def main(args: Args):
    torch.set_num_threads(args.threads)
    if args.evaluate:
        return evaluate_file(args.evaluate, args.test_episodes)
    if args.import_sb3:
        return import_teacher(args)
    if args.save_path:  # the default, a new run folder, holds nothing yet
        check_overwrite([args.save_path, *(snapshot_path(args.save_path, step) for step in args.snapshot_steps)], args.overwrite)
    if args.precision == "bf16" and not torch.ops.mkldnn._is_mkldnn_bf16_supported():
        cli.warn("this CPU has no bf16 matmul units (AVX512-BF16 or AMX): --precision bf16 is emulated, several times slower than fp32")
    made_by = provenance()
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.set_flush_denormal(True)  # as train_teacher.py: subnormal Adam moments of dead ReLU units are ~5x slower
    envs = SameStepEnvs(args.env_id, 1, continuous=True)
    obs_dim, act_dim = envs.obs_dim, envs.single_action_space.shape[0]
    to_env = scaler(envs.single_action_space.low, envs.single_action_space.high)

    if args.track:
        probe_wandb()  # before the run folder is made: a refused --track leaves nothing behind
    run_dir = new_run_dir(args.runs_dir, args.run_name, f"{args.env_id}__{args.exp_name}__{args.seed}__{int(time.time())}")
    save_path = args.save_path or os.path.join(run_dir, "teacher.pt")
    writer = run_writer(args, vars(args), run_dir)
    episode_log = EpisodeLog(run_dir)

    teacher = CriticTeacher(obs_dim, act_dim, args.hidden_sizes)
    actor, critic = teacher.actor, teacher.critic
    actor_optimizer = FlatAdam(actor, lr=args.learning_rate)
    critic_optimizer = FlatAdam(critic, lr=args.learning_rate)  # one Adam over both critics, as SB3's TD3
    # the networks' forward passes in bf16 or fp32; gradients flow back to the fp32 weights either way
    networks_precision = functools.partial(torch.autocast, "cpu", dtype=torch.bfloat16, enabled=args.precision == "bf16")
    actor_target, critic_target = copy.deepcopy(actor).requires_grad_(False), copy.deepcopy(critic).requires_grad_(False)
    # the targets as flat tensors too: a soft update of a whole network is then one lerp_
    actor_target_flat, critic_target_flat = flatten_parameters(actor_target, False), flatten_parameters(critic_target, False)
    acting = NumpyMLP(actor.net)  # numpy view of the online actor's weights, for acting per step
    buffer = ReplayBuffer(args.buffer_size, obs_dim, act_dim)
    rng = np.random.default_rng(args.seed)
    best = {"mean_return": -np.inf, "state_dict": copy.deepcopy(teacher.state_dict()), "global_step": 0}
    validation_steps = 0
    snapshot_test_steps, snapshots = 0, {}  # env steps of the snapshots' tests, and {step: path}
    about = dict(env_id=args.env_id, obs_dim=obs_dim, n_actions=act_dim, hidden_sizes=list(args.hidden_sizes), seed=args.seed,
                 gamma=args.gamma, teacher_kind="td3", action_low=envs.single_action_space.low.tolist(),
                 action_high=envs.single_action_space.high.tolist(), **made_by)

    obs = envs.reset(seed=args.seed)
    start_time, last_print, critic_updates = time.time(), 0.0, 0
    critic_loss = actor_loss = torch.tensor(0.0)
    try:
        for global_step in range(1, args.total_timesteps + 1):
            raise_if_stopped()
            if global_step <= args.learning_starts:
                action = rng.uniform(-1.0, 1.0, act_dim).astype(np.float32)
            else:
                action = np.clip(acting(obs)[0] + rng.normal(0.0, args.exploration_noise, act_dim), -1.0, 1.0).astype(np.float32)
            next_obs, rewards, terminated, truncated, ended_obs, ended = envs.step(to_env(action)[None])
            # bootstrap past a truncation: store the true final observation and "not terminated"
            buffer.add(obs[0], (next_obs if ended_obs is None else ended_obs)[0], action, rewards[0], terminated[0])
            for _, raw_return, length in ended:
                episode_log.add(global_step, raw_return, length)
                writer.add_scalar("charts/episodic_return", raw_return, global_step)
                writer.add_scalar("charts/episodic_length", length, global_step)
            obs = next_obs

            if global_step > args.learning_starts and global_step % args.train_frequency == 0:
                for _ in range(args.gradient_steps):
                    b_obs, b_actions, b_rewards, b_next_obs, b_terminated = buffer.sample(args.batch_size, rng)
                    with torch.no_grad(), networks_precision():
                        # target policy smoothing: the target actor's action plus clipped noise, kept in the box
                        noise = (torch.randn_like(b_actions) * args.policy_noise).clamp(-args.noise_clip, args.noise_clip)
                        next_actions = (actor_target(b_next_obs) + noise).clamp(-1.0, 1.0)
                        next_q = torch.minimum(*critic_target(b_next_obs, next_actions))  # twin critics: the smaller target
                        target = b_rewards + args.gamma * (1.0 - b_terminated) * next_q.float()
                    with networks_precision():
                        q1, q2 = critic(b_obs, b_actions)
                        critic_loss = F.mse_loss(q1.float(), target) + F.mse_loss(q2.float(), target)
                    critic_optimizer.zero_grad()
                    critic_loss.backward()
                    critic_optimizer.step()
                    critic_updates += 1
                    if critic_updates % args.policy_frequency == 0:  # delayed actor and target updates
                        critic.requires_grad_(False)  # the actor's loss needs no gradient for the critics' weights
                        with networks_precision():
                            actor_loss = -critic.q1(torch.cat([b_obs, actor(b_obs)], -1)).float().mean()
                        actor_optimizer.zero_grad()
                        actor_loss.backward()
                        actor_optimizer.step()
                        critic.requires_grad_(True)
                        with torch.no_grad():
                            actor_target_flat.lerp_(actor_optimizer.flat, args.tau)
                            critic_target_flat.lerp_(critic_optimizer.flat, args.tau)
                if global_step % 1000 == 0:
                    check_finite("critic loss", critic_loss, global_step, "is the learning rate too large?")
                    check_finite("actor loss", actor_loss, global_step, "is the learning rate too large?")
                    writer.add_scalar("losses/critic_loss", critic_loss.item(), global_step)
                    writer.add_scalar("losses/actor_loss", actor_loss.item(), global_step)
                    writer.add_scalar("losses/q_values", q1.mean().item(), global_step)
                    writer.add_scalar("charts/SPS", int(global_step / (time.time() - start_time)), global_step)

            if global_step % args.eval_interval == 0 or global_step == args.total_timesteps:
                for name, flat in (("actor", actor_optimizer.flat), ("critic", critic_optimizer.flat)):
                    check_finite(f"weight ({name})", flat, global_step)
                returns, lengths = evaluate_policy(lambda o: to_env(acting(o.numpy())[0]), args.env_id, args.eval_episodes,
                                                   VALIDATION_SEED_OFFSET)
                validation_steps += int(lengths.sum())
                writer.add_scalar("eval/mean_return", returns.mean(), global_step)
                if returns.mean() > best["mean_return"]:
                    best = {"mean_return": float(returns.mean()), "state_dict": copy.deepcopy(teacher.state_dict()),
                            "global_step": global_step}
            if global_step in args.snapshot_steps:  # the networks as they are now, after this step's validation
                for name, flat in (("actor", actor_optimizer.flat), ("critic", critic_optimizer.flat)):
                    check_finite(f"weight ({name})", flat, global_step)
                snapshots[global_step] = snapshot_path(save_path, global_step)
                meta = test_and_save(snapshots[global_step], teacher, args, about,
                                     dict(train_env_steps=global_step, validation_env_steps=validation_steps,
                                          snapshot_test_env_steps=snapshot_test_steps), chosen_at_step=global_step, snapshot=True)
                snapshot_test_steps += meta["cost"]["test_env_steps"]
                writer.add_scalar("snapshot/test_return", meta["evaluation"]["mean_return"], global_step)
                print(snapshot_line(global_step, snapshots[global_step], meta), flush=True)
            if time.time() - last_print >= args.progress_interval or global_step == args.total_timesteps:
                last_print = time.time()
                print(teacher_progress_line(global_step, args.total_timesteps, start_time, episode_log, best), flush=True)
    finally:
        torch.set_flush_denormal(False)
        writer.close()
        episode_log.close()
        envs.close()

    train_seconds = time.time() - start_time
    teacher.load_state_dict(best["state_dict"])
    about.update(train_seconds=round(train_seconds, 1), sps=int(args.total_timesteps / train_seconds))
    spent = dict(train_env_steps=args.total_timesteps, validation_env_steps=validation_steps, snapshot_test_env_steps=snapshot_test_steps)
    meta = test_and_save(save_path, teacher, args, about, spent, chosen_at_step=best["global_step"],
                         validation_mean_return=best["mean_return"])
    evaluation, cost = meta["evaluation"], meta["cost"]
    write_summary(run_dir, dict(args=vars(args), teacher=save_path, snapshots=snapshots, **meta))
    print(f"teacher saved to {save_path}: test mean raw return {evaluation['mean_return']:.1f} "
          f"+- {evaluation['std_return']:.1f} (sample std), solved rate {evaluation['solved_rate']} over {args.test_episodes} episodes; "
          f"cost {cost['env_steps']:,} env steps in all")
    return save_path


if __name__ == "__main__":
    run_command(main, parse_with_preset(), check_args, "stopped; what was logged so far is kept in its run folder")
