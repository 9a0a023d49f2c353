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

--seeds trains several teachers in one process, each seed's run its own (env, RNG streams, initial weights, buffer, Adam
state, validation, folder), as train_teacher.py's: their actors and critics are stacked (common/seeds.py's SeedPack), so one
batched gradient step serves every seed. --save-path and --run-name then hold {seed}. One seed is exactly the solo run.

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
from common.cli import UserError, check_flags, raise_if_stopped, run_command
from common.env import SameStepEnvs
from common.evaluate import EVAL_SEED_OFFSET, evaluate_policy, summarize_returns
from common.metrics import EpisodeLog, probe_wandb, run_writer, snapshot_line, teacher_progress_line, write_summary
from common.networks import FlatAdam, NumpyMLP
from common.sb3_import import import_td3
from common.seeds import SeedPack, check_finite_seeds, make_run_dirs, pack_policy, run_seeds
from common.outputs import write_json
from common.teacher import CriticTeacher, check_overwrite, load_critic_teacher, save_critic_teacher, scaler, teacher_json
from train_teacher import check_weights, snapshot_path, teacher_paths

VALIDATION_SEED_OFFSET = 2_000_000  # as train_teacher.py: disjoint from training's and the test's


@dataclass
class Args:
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment (part of the run name)"""
    seed: int = 1
    """seed of the run (python, numpy, torch and the env)"""
    seeds: tuple[int, ...] | None = None
    """train a teacher for each of these seeds, each an independent run of its own, all in this process (--seed is then ignored)"""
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


class TeacherRun:
    """One seed's teacher (of one or several in a process): its env, RNGs (numpy: exploration and replay sampling; torch: the
    target smoothing noise), replay buffer, run folder and logs, its networks and the best of them so far, and the env steps
    its validations and snapshots spent."""

    def __init__(self, args: Args, seed: int, run_dir: str, save_path: str | None, envs: SameStepEnvs, teacher: CriticTeacher):
        self.seed, self.run_dir, self.args = seed, run_dir, {**vars(args), "seed": seed}
        self.writer = run_writer(args, self.args, run_dir)
        self.episode_log = EpisodeLog(run_dir)
        self.rng = np.random.default_rng(seed)
        self.generator = torch.Generator()
        self.generator.set_state(torch.get_rng_state())  # the torch RNG as a solo run's is once its networks are made
        self.envs, self.teacher, self.save_path = envs, teacher, save_path or os.path.join(run_dir, "teacher.pt")
        self.buffer = ReplayBuffer(args.buffer_size, envs.obs_dim, envs.single_action_space.shape[0])
        self.best = {"mean_return": -np.inf, "state_dict": own_copy(teacher), "global_step": 0}
        self.validation_steps, self.snapshot_test_steps, self.snapshots = 0, 0, {}  # env steps, and {step: path}

    def close(self):
        for part in (self.writer, self.episode_log, self.envs):
            part.close()


def own_copy(teacher: CriticTeacher) -> dict:
    return {k: v.clone() for k, v in teacher.state_dict().items()}  # its weights are views into the packs' tensors


def sample_pack(runs: list, batch_size: int) -> tuple:
    """A minibatch of each seed's own buffer by its own RNG, stacked on a leading seed axis (one seed: no axis, a solo run's)."""
    batches = [run.buffer.sample(batch_size, run.rng) for run in runs]
    return batches[0] if len(runs) == 1 else tuple(torch.stack(field) for field in zip(*batches))


def smoothing_noise(runs: list, like: torch.Tensor, std: float, clip: float) -> torch.Tensor:
    """Target policy smoothing noise, each seed's from its own torch RNG (one seed: no seed axis), clipped to +- clip."""
    shape = like.shape[1:] if len(runs) > 1 else like.shape
    noise = [torch.randn(shape, generator=run.generator) for run in runs]
    return ((noise[0] if len(runs) == 1 else torch.stack(noise)) * std).clamp(-clip, clip)


def seed_means(values: torch.Tensor, seeds: int) -> torch.Tensor:
    """Each seed's mean of a pack's values (a leading seed axis; one seed: the mean), for its logs and checks."""
    return values.detach().float().reshape(seeds, -1).mean(-1)


def main(args: Args):
    torch.set_num_threads(args.threads)
    seeds = run_seeds(args)
    if len(seeds) > 1 and (args.evaluate or args.import_sb3):
        raise UserError("--seeds trains teachers; --evaluate and --import-sb3 take one file")
    if args.evaluate:
        return evaluate_file(args.evaluate, args.test_episodes)
    if args.import_sb3:
        return import_teacher(args)
    save_paths = teacher_paths(args, seeds)
    if args.save_path:  # the default, a new run folder, holds nothing yet
        check_overwrite([p for path in save_paths for p in (path, *(snapshot_path(path, step) for step in args.snapshot_steps))],
                        args.overwrite)
    if args.precision == "bf16" and not torch.ops.mkldnn._is_mkldnn_bf16_supported():
        cli.warn("this CPU has no bf16 matmul units (AVX512-BF16 or AMX): --precision bf16 is emulated, several times slower than fp32")
    made_by = provenance()
    random.seed(seeds[0])
    np.random.seed(seeds[0])
    torch.set_flush_denormal(True)  # as train_teacher.py: subnormal Adam moments of dead ReLU units are ~5x slower
    seed_envs = [SameStepEnvs(args.env_id, 1, continuous=True) for _ in seeds]
    obs_dim, act_dim = seed_envs[0].obs_dim, seed_envs[0].single_action_space.shape[0]
    to_env = scaler(seed_envs[0].single_action_space.low, seed_envs[0].single_action_space.high)

    if args.track:
        probe_wandb()  # before the run folder is made: a refused --track leaves nothing behind
    runs = []
    for seed, run_dir, save_path, envs in zip(seeds, make_run_dirs(args, seeds), save_paths, seed_envs):
        torch.manual_seed(seed)  # its initial weights, as a run of its own
        runs.append(TeacherRun(args, seed, run_dir, save_path, envs, CriticTeacher(obs_dim, act_dim, args.hidden_sizes)))
    # every seed's actors, critics and targets as one network each, a leading seed axis (one seed: the network itself)
    actor_pack, critic_pack = SeedPack([run.teacher.actor for run in runs]), SeedPack([run.teacher.critic for run in runs])
    actor_target_pack = SeedPack([copy.deepcopy(run.teacher.actor).requires_grad_(False) for run in runs])
    critic_target_pack = SeedPack([copy.deepcopy(run.teacher.critic).requires_grad_(False) for run in runs])
    actor, critic, actor_target, critic_target = (pack.stacked for pack in (actor_pack, critic_pack, actor_target_pack, critic_target_pack))
    actor_optimizer = FlatAdam(actor_pack, lr=args.learning_rate)
    critic_optimizer = FlatAdam(critic_pack, lr=args.learning_rate)  # one Adam over both critics, as SB3's TD3
    # the networks' forward passes in bf16 or fp32; gradients flow back to the fp32 weights either way
    networks_precision = functools.partial(torch.autocast, "cpu", dtype=torch.bfloat16, enabled=args.precision == "bf16")
    acting = pack_policy(actor.net, len(runs))  # every seed's action in one numpy forward a step
    for run in runs:
        run.acting = NumpyMLP(run.teacher.actor.net)  # numpy view of its own (packed) actor, for validation
    about = dict(env_id=args.env_id, obs_dim=obs_dim, n_actions=act_dim, hidden_sizes=list(args.hidden_sizes), seed=seeds[0],
                 gamma=args.gamma, teacher_kind="td3", action_low=seed_envs[0].single_action_space.low.tolist(),
                 action_high=seed_envs[0].single_action_space.high.tolist(), **made_by)  # each seed's: dict(about, seed=run.seed)
    if len(runs) > 1:
        about["seeds_in_process"] = len(runs)

    obs = np.concatenate([run.envs.reset(seed=run.seed) for run in runs])
    start_time, last_print, critic_updates = time.time(), 0.0, 0
    q1 = q2 = target = actor_q = torch.zeros(len(runs), 1)  # what step 1000 logs, if no update has come yet
    try:
        for global_step in range(1, args.total_timesteps + 1):
            raise_if_stopped()
            if global_step <= args.learning_starts:
                actions = np.stack([run.rng.uniform(-1.0, 1.0, act_dim).astype(np.float32) for run in runs])
            else:
                mean = acting(obs)
                actions = np.stack([np.clip(mean[s] + run.rng.normal(0.0, args.exploration_noise, act_dim), -1.0, 1.0).astype(np.float32)
                                    for s, run in enumerate(runs)])
            for s, run in enumerate(runs):
                next_obs, rewards, terminated, truncated, ended_obs, ended = run.envs.step(to_env(actions[s])[None])
                # bootstrap past a truncation: store the true final observation and "not terminated"
                run.buffer.add(obs[s], (next_obs if ended_obs is None else ended_obs)[0], actions[s], rewards[0], terminated[0])
                for _, raw_return, length in ended:
                    run.episode_log.add(global_step, raw_return, length)
                    run.writer.add_scalar("charts/episodic_return", raw_return, global_step)
                    run.writer.add_scalar("charts/episodic_length", length, global_step)
                obs[s] = next_obs[0]

            if global_step > args.learning_starts and global_step % args.train_frequency == 0:
                for _ in range(args.gradient_steps):
                    b_obs, b_actions, b_rewards, b_next_obs, b_terminated = sample_pack(runs, args.batch_size)
                    with torch.no_grad(), networks_precision():
                        # target policy smoothing: the target actor's action plus clipped noise, kept in the box
                        noise = smoothing_noise(runs, b_actions, args.policy_noise, args.noise_clip)
                        next_actions = (actor_target(b_next_obs) + noise).clamp(-1.0, 1.0)
                        next_q = torch.minimum(*critic_target(b_next_obs, next_actions))  # twin critics: the smaller target
                        target = b_rewards + args.gamma * (1.0 - b_terminated) * next_q.float()
                    with networks_precision():
                        q1, q2 = critic(b_obs, b_actions)
                        # the sum of each seed's own mean (a pack's mean over every seed's rows, times the seeds: they share no weight)
                        critic_loss = (F.mse_loss(q1.float(), target) + F.mse_loss(q2.float(), target)) * len(runs)
                    critic_optimizer.zero_grad()
                    critic_loss.backward()
                    critic_optimizer.step()
                    critic_updates += 1
                    if critic_updates % args.policy_frequency == 0:  # delayed actor and target updates
                        critic.requires_grad_(False)  # the actor's loss needs no gradient for the critics' weights
                        with networks_precision():
                            actor_q = critic.q1(torch.cat([b_obs, actor(b_obs)], -1)).float()
                            actor_loss = -actor_q.mean() * len(runs)
                        actor_optimizer.zero_grad()
                        actor_loss.backward()
                        actor_optimizer.step()
                        critic.requires_grad_(True)
                        with torch.no_grad():
                            actor_target_pack.flat.lerp_(actor_optimizer.flat, args.tau)
                            critic_target_pack.flat.lerp_(critic_optimizer.flat, args.tau)
                if global_step % 1000 == 0:
                    critic_losses = (q1.float() - target).square() + (q2.float() - target).square()  # each row's, both critics'
                    losses, actor_losses, q_means = (seed_means(x, len(runs)) for x in (critic_losses, -actor_q, q1))
                    check_finite_seeds("critic loss", losses, runs, global_step, "is the learning rate too large?")
                    check_finite_seeds("actor loss", actor_losses, runs, global_step, "is the learning rate too large?")
                    sps = int(global_step / (time.time() - start_time))
                    for run, *logged in zip(runs, losses.tolist(), actor_losses.tolist(), q_means.tolist()):
                        for name, value in zip(("losses/critic_loss", "losses/actor_loss", "losses/q_values"), logged):
                            run.writer.add_scalar(name, value, global_step)
                        run.writer.add_scalar("charts/SPS", sps, global_step)

            if global_step % args.eval_interval == 0 or global_step == args.total_timesteps:
                for run in runs:
                    check_weights(run.teacher, global_step, run.seed, len(runs))
                    returns, lengths = evaluate_policy(lambda o, a=run.acting: to_env(a(o.numpy())[0]), args.env_id, args.eval_episodes,
                                                       VALIDATION_SEED_OFFSET)
                    run.validation_steps += int(lengths.sum())
                    run.writer.add_scalar("eval/mean_return", returns.mean(), global_step)
                    if returns.mean() > run.best["mean_return"]:
                        run.best = {"mean_return": float(returns.mean()), "state_dict": own_copy(run.teacher), "global_step": global_step}
            if global_step in args.snapshot_steps:  # the networks as they are now, after this step's validation
                for run in runs:
                    check_weights(run.teacher, global_step, run.seed, len(runs))
                    run.snapshots[global_step] = snapshot_path(run.save_path, global_step)
                    meta = test_and_save(run.snapshots[global_step], run.teacher, args, dict(about, seed=run.seed),
                                         dict(train_env_steps=global_step, validation_env_steps=run.validation_steps,
                                              snapshot_test_env_steps=run.snapshot_test_steps), chosen_at_step=global_step, snapshot=True)
                    run.snapshot_test_steps += meta["cost"]["test_env_steps"]
                    run.writer.add_scalar("snapshot/test_return", meta["evaluation"]["mean_return"], global_step)
                    print(snapshot_line(global_step, run.snapshots[global_step], meta), flush=True)
            if time.time() - last_print >= args.progress_interval or global_step == args.total_timesteps:
                last_print = time.time()
                for run in runs:
                    print(("" if len(runs) == 1 else f"seed {run.seed} | ")
                          + teacher_progress_line(global_step, args.total_timesteps, start_time, run.episode_log, run.best), flush=True)
    finally:
        torch.set_flush_denormal(False)
        for run in runs:
            run.close()

    train_seconds = time.time() - start_time
    about.update(train_seconds=round(train_seconds, 1), sps=int(args.total_timesteps / train_seconds))  # each seed's steps a second
    for run in runs:
        run.teacher.load_state_dict(run.best["state_dict"])
        spent = dict(train_env_steps=args.total_timesteps, validation_env_steps=run.validation_steps,
                     snapshot_test_env_steps=run.snapshot_test_steps)
        meta = test_and_save(run.save_path, run.teacher, args, dict(about, seed=run.seed), spent, chosen_at_step=run.best["global_step"],
                             validation_mean_return=run.best["mean_return"])
        evaluation, cost = meta["evaluation"], meta["cost"]
        write_summary(run.run_dir, dict(args=run.args, teacher=run.save_path, snapshots=run.snapshots, **meta))
        print(f"teacher saved to {run.save_path}: test mean raw return {evaluation['mean_return']:.1f} "
              f"+- {evaluation['std_return']:.1f} (sample std), solved rate {evaluation['solved_rate']} over {args.test_episodes} "
              f"episodes; cost {cost['env_steps']:,} env steps in all")
    return runs[0].save_path if len(runs) == 1 else [run.save_path for run in runs]


if __name__ == "__main__":
    run_command(main, parse_with_preset(), check_args, "stopped; what was logged so far is kept in its run folder")
