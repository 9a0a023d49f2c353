"""DQN + jump-start RL (Uchendu et al. 2022, arXiv:2204.02372): train_teacher.py's DQN as the learner, a teacher as its guide.

The guide (the teacher --teacher, greedy) acts the first h steps of each episode, the learner's epsilon-greedy policy the rest,
every transition stored alike (JSRL's off-policy learner); h steps down by ppo_jsrl.py's curriculum, its evaluations paid out of
the budget, or is drawn in 0..--guide-steps each episode (--jsrl-strategy random). The score is the student alone, evaluated as
a PPO run's (eval.csv: the validation below); episodes the guide began are logged apart (guided_steps). --guide-steps 0 is
train_teacher.py's run. The learner is train_teacher.py's, unchanged:
a DQN (replay buffer, target network, linear epsilon schedule, Huber loss, gradient clipping). Its flags'
defaults follow --env-id: rl-zoo's tuned DQN settings for that env (PRESETS below; --help --env-id X shows
them), and any flag given explicitly wins. During training the greedy policy is validated every
--eval-interval steps and the best one is kept (DQN's last network is often not its best); at the end
that one is tested on 100 episodes whose seeds are disjoint from training and validation, and saved
with the result.

    python dqn_jsrl.py --seed 42 --total-timesteps 200000 --jsrl-strategy random

--snapshot-steps saves the online network as it is at each listed step (not the best so far), tested like the final
teacher, as {save_path stem}_step{N}.pt with its JSON: one run gives teachers of graded strength, each with its cost.

--seeds: one seed a process here (its budget and curriculum are its own), not train_teacher.py's several.

--import-sb3 takes an SB3 DQN (MlpPolicy) instead of training one (common/sb3_import.py: nothing is unpickled), tests it the
same way and records where it came from; its cost is unknown (cost.env_steps None, SB3's num_timesteps as train_env_steps).
An existing --save-path, or its JSON, is refused unless --overwrite is given.
"""

import common  # noqa: F401  first: a Ctrl-C during the slow imports below ends in one line (see common/__init__.py)
import copy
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
from common.evaluate import EVAL_SEED_OFFSET, evaluate_policy, greedy, summarize_returns
from common.metrics import probe_wandb, snapshot_line
from common.networks import FlatAdam, NumpyMLP
from common.seeds import (SeedPack, SeedRun, check_finite_seeds, evaluate_runs, make_run_dirs, pack_policy, progress_line, result_line,
                          run_seeds)
from common.sb3_import import import_dqn
from common.outputs import write_json
from common.jump_start import JumpStartCurriculum
from common.teacher import QNetwork, check_overwrite, find_teacher, load_teacher, mean_test_length, save_teacher, teacher_json

# The random strategy's draws of h: a stream of their own (seeded [seed, this]), apart from training's.
GUIDE_STEPS_SEED = 5_000_000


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
    """where the teacher goes (a JSON with its evaluation is written beside it; with several --seeds it holds {seed});
    default runs/{run_name}/teacher.pt"""
    evaluate: str | None = None
    """evaluate this teacher file on --test-episodes episodes and exit, no training"""
    import_sb3: str | None = None
    """an SB3 DQN (a .zip of an MlpPolicy) to import as the teacher, not train one: it must fit --env-id; tested, saved to --save-path"""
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

    # Algorithm: the shipped LunarLander teacher's settings; other envs take their PRESETS as defaults
    env_id: str = "LunarLander-v3"
    """the id of the Gymnasium environment (discrete actions)"""
    reward_mode: Literal["dense", "delayed"] = "dense"
    """dense: the env's reward each step; delayed: each episode's summed reward paid at its last step, 0 before (logged returns stay raw)"""
    total_timesteps: int = 500_000
    """total environment steps (LunarLander: 500k, the paper's teacher budget)"""
    learning_rate: float = 6.3e-4
    """learning rate of the Adam optimizer"""
    buffer_size: int = 50_000
    """replay buffer capacity (transitions)"""
    gamma: float = 0.99
    """discount factor"""
    target_network_frequency: int = 250
    """environment steps between two copies of the online network into the target network"""
    batch_size: int = 128
    """transitions per gradient step"""
    start_e: float = 1.0
    """exploration epsilon at the start"""
    end_e: float = 0.1
    """exploration epsilon at the end of the schedule"""
    exploration_fraction: float = 0.12
    """fraction of total_timesteps over which epsilon decays linearly from start_e to end_e"""
    learning_starts: int = 1_000
    """environment steps of random actions before learning starts"""
    train_frequency: int = 4
    """environment steps between two training phases"""
    gradient_steps: int = 1
    """gradient steps per training phase (for LunarLander rl-zoo does 4, 1 per env step, ~17 min on this CPU; 1 keeps it ~5)"""
    max_grad_norm: float = 10.0
    """maximum global norm of the gradient (SB3's DQN default)"""
    hidden_sizes: tuple[int, ...] = (256, 256)
    """hidden layer widths of the Q-network"""

    # Choosing and testing the teacher
    eval_interval: int = 10_240
    """env steps between two evaluations of the student alone (eval.csv, eval/return; not training samples; the best is kept)"""
    eval_episodes: int = 10
    """episodes per validation"""
    test_episodes: int = 100
    """episodes of the final test (seeds disjoint from training and validation)"""
    snapshot_steps: tuple[int, ...] = ()
    """env steps at which the online network is saved and tested as a teacher of its own, beside --save-path"""

    # Jump-start RL
    teacher: str | None = None
    """teacher file (made by train_teacher.py); its greedy policy is the guide; default teachers/{env_id}.pt"""
    guide_steps: int | None = None
    """the guide's horizon h at the start; default the teacher's mean test episode length; 0 = train_teacher.py's training exactly"""
    jsrl_strategy: Literal["curriculum", "random"] = "curriculum"
    """curriculum: h steps down by JSRL's rule (below); random: each episode's h uniform in 0..--guide-steps, no evaluations"""
    curriculum_stages: int = 10
    """h steps down from --guide-steps to 0 in this many equal stages"""
    jsrl_window: int = 3
    """evaluations of the combined policy in the moving mean that decides when h steps down (the SB3 jsrl package's 3)"""
    jsrl_tolerance: float = 0.05
    """h steps down once that moving mean is at least best - tolerance * |best| (the SB3 jsrl package's 0.05)"""
    jsrl_eval_interval: int = 4096
    """training env steps between two evaluations of the combined policy (their episodes are env steps spent, out of the budget)"""
    jsrl_eval_episodes: int = 10
    """episodes of each evaluation of the combined policy, on start states of the seed's own (common/jump_start.py)"""


# rl-zoo's tuned DQN hyperparameters (rl-baselines3-zoo, hyperparams/dqn.yml), as the defaults of these flags
# when --env-id is that env; gradient_steps -1 there means one per env step. LunarLander keeps the shipped
# teacher's own settings above (500k steps, 1 gradient step per phase, 1,000 random steps first).
PRESETS = {
    "LunarLander-v3": {},
    "MountainCar-v0": dict(total_timesteps=120_000, learning_rate=4e-3, batch_size=128, buffer_size=10_000, learning_starts=1_000,
                           gamma=0.98, target_network_frequency=600, train_frequency=16, gradient_steps=8,
                           exploration_fraction=0.2, end_e=0.07, hidden_sizes=(256, 256)),
    "Acrobot-v1": dict(total_timesteps=100_000, learning_rate=6.3e-4, batch_size=128, buffer_size=50_000, learning_starts=0,
                       gamma=0.99, target_network_frequency=250, train_frequency=4, gradient_steps=4,
                       exploration_fraction=0.12, end_e=0.1, hidden_sizes=(256, 256)),
    "CartPole-v1": dict(total_timesteps=50_000, learning_rate=2.3e-3, batch_size=64, buffer_size=100_000, learning_starts=1_000,
                        gamma=0.99, target_network_frequency=10, train_frequency=256, gradient_steps=128,
                        exploration_fraction=0.16, end_e=0.04, hidden_sizes=(256, 256)),
    # MiniGrid (rl-zoo has no DQN settings for it): ours. At gamma 0.99 one step's worth of the goal's reward is ~1% of a Q-value,
    # and DQN (ours and SB3's alike) never left a constant Q on Empty-5x5 in 50k steps; at 0.95 or 0.9 it solves DoorKey-5x5.
    **{f"MiniGridFlat-{task}": dict(total_timesteps=steps, gamma=0.95, learning_rate=1e-4, buffer_size=100_000, learning_starts=5_000,
                                    batch_size=64, target_network_frequency=1_000, train_frequency=4, gradient_steps=1,
                                    exploration_fraction=0.5, end_e=0.05)
       for task, steps in (("Empty-5x5-v0", 50_000), ("DoorKey-5x5-v0", 150_000), ("DoorKey-6x6-v0", 300_000),
                           ("DoorKey-8x8-v0", 500_000), ("KeyCorridorS3R1-v0", 300_000), ("KeyCorridorS3R2-v0", 500_000),
                           ("MultiRoom-N2-S4-v0", 300_000), ("Unlock-v0", 300_000))},
}


def parse_with_preset(argv=None) -> Args:
    """The flags, with --env-id's PRESETS entry as their defaults."""
    return cli.parse_with_preset(Args, PRESETS, argv)


def linear_schedule(start_e: float, end_e: float, duration: int, t: int) -> float:
    return max(end_e, start_e + (end_e - start_e) * t / duration) if duration > 0 else end_e


class ReplayBuffer:
    """A ring buffer of transitions in numpy arrays; next_obs is the true next observation."""

    def __init__(self, capacity: int, obs_dim: int):
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.actions = np.zeros(capacity, np.int64)
        self.rewards = np.zeros(capacity, np.float32)
        self.terminated = np.zeros(capacity, np.float32)
        self.capacity, self.size, self.pos = capacity, 0, 0

    def add(self, obs, next_obs, actions, rewards, terminated):
        for i in range(len(obs)):
            self.obs[self.pos], self.next_obs[self.pos] = obs[i], next_obs[i]
            self.actions[self.pos], self.rewards[self.pos], self.terminated[self.pos] = actions[i], rewards[i], terminated[i]
            self.pos = (self.pos + 1) % self.capacity
            self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator):
        idx = rng.integers(0, self.size, batch_size)
        return tuple(torch.from_numpy(a[idx]) for a in (self.obs, self.actions, self.rewards, self.next_obs, self.terminated))


def check_args(args: Args):
    check_flags(args, positive=("total_timesteps", "batch_size", "buffer_size", "train_frequency", "gradient_steps",
                                "target_network_frequency", "eval_interval", "eval_episodes", "test_episodes", "threads",
                                "learning_rate", "max_grad_norm"),
                non_negative=("learning_starts", "progress_interval"), unit_interval=("gamma", "start_e", "end_e", "exploration_fraction"))
    check_flags(args, positive=("curriculum_stages", "jsrl_window", "jsrl_eval_interval", "jsrl_eval_episodes"),
                non_negative=("guide_steps", "jsrl_tolerance"))
    if not all(isinstance(h, int) and h > 0 for h in args.hidden_sizes) or not args.hidden_sizes:
        raise UserError(f"--hidden-sizes must be positive whole numbers, not {args.hidden_sizes}")
    steps = args.snapshot_steps
    if not all(0 < step <= args.total_timesteps for step in steps) or len(set(steps)) != len(steps):
        raise UserError(f"--snapshot-steps must be distinct steps in 1..{args.total_timesteps} (--total-timesteps), not {steps}")
    if args.import_sb3 and args.evaluate:
        raise UserError("--import-sb3 and --evaluate: give one of them")
    if args.track and importlib.util.find_spec("wandb") is None:  # refused before anything runs
        raise UserError("--track needs wandb: pip install -e .[track]")


def check_weights(q_network: QNetwork, global_step: int, seed: int | None = None, seeds: int = 1):
    for name, weight in q_network.state_dict().items():
        check_finite(f"weight ({name})", weight, global_step, "", seed, seeds)


def teacher_paths(args: Args, seeds: tuple) -> list:
    """Each seed's --save-path ({seed} filled in), None for the default (its run folder's teacher.pt); UserError if several
    seeds would share one file."""
    if args.save_path is None:
        return [None] * len(seeds)
    if len(seeds) > 1 and "{seed}" not in args.save_path:
        raise UserError("--save-path must hold {seed} when several --seeds share it (e.g. --save-path 'teachers/q_seed{seed}.pt')")
    return [args.save_path.replace("{seed}", str(seed)) for seed in seeds]


class TeacherRun(SeedRun):
    """One seed's learner: a SeedRun (its folder, logs, RNG for exploration and replay sampling, student evaluator) with its env,
    replay buffer, Q-network and the best of it so far, and the env steps its validations and snapshots spent."""

    def __init__(self, args: Args, seed: int, run_dir: str, save_path: str | None, envs: SameStepEnvs, q_network: QNetwork):
        super().__init__(args, seed, run_dir, extra_columns=["guided_steps"])
        self.pack_size = 1
        self.envs, self.q_network, self.save_path = envs, q_network, save_path or os.path.join(run_dir, "teacher.pt")
        self.buffer = ReplayBuffer(args.buffer_size, envs.obs_dim)
        self.best = {"mean_return": -np.inf, "state_dict": own_copy(q_network), "global_step": 0}
        self.validation_steps, self.snapshot_test_steps, self.snapshots = 0, 0, {}  # env steps, and {step: path}


def own_copy(q_network: QNetwork) -> dict:
    return {k: v.clone() for k, v in q_network.state_dict().items()}  # its weights are views into the pack's tensor


def sample_pack(runs: list, batch_size: int) -> tuple:
    """A minibatch of each seed's own buffer by its own RNG, stacked on a leading seed axis (one seed: no axis, a solo run's)."""
    batches = [run.buffer.sample(batch_size, run.rng) for run in runs]
    return batches[0] if len(runs) == 1 else tuple(torch.stack(field) for field in zip(*batches))


def snapshot_path(save_path: str, step: int) -> str:
    stem, ext = os.path.splitext(save_path)
    return f"{stem}_step{step}{ext or '.pt'}"


def test_and_save(path: str, q_network: QNetwork, args: Args, about: dict, spent: dict, cost_known: bool = True,
                  **evaluation_notes) -> dict:
    """Test q_network on --test-episodes disjoint-seed episodes, then save it with its meta (and a JSON beside it).

    spent: the env steps taken before this test (train_env_steps, validation_env_steps, snapshot_test_env_steps);
    the teacher's cost is those plus its own test's: every env step it took to make and know it. cost_known False (an
    imported teacher): that sum is unknown, env_steps None, and train_env_steps only what its maker counted.
    """
    returns, lengths = evaluate_policy(greedy(q_network), args.env_id, args.test_episodes, EVAL_SEED_OFFSET)
    evaluation = {**summarize_returns(returns, args.env_id), "seeds": f"{EVAL_SEED_OFFSET}..{EVAL_SEED_OFFSET + args.test_episodes - 1}",
                  **evaluation_notes}
    cost = dict(**spent, test_env_steps=int(lengths.sum()))
    cost["env_steps"] = sum(cost.values()) if cost_known else None
    meta = dict(about, total_timesteps=spent["train_env_steps"], evaluation=evaluation, cost=cost)
    save_teacher(path, q_network, meta, args.overwrite)
    write_json(teacher_json(path), meta, args.overwrite, indent=2)
    return meta


def evaluate_file(path: str, episodes: int):
    q_network, meta = load_teacher(path)
    returns, _ = evaluate_policy(greedy(q_network), meta["env_id"], episodes, EVAL_SEED_OFFSET)
    result = summarize_returns(returns, meta["env_id"])
    print(json.dumps({"teacher": path, "env_id": meta["env_id"], **result}))
    return result


def import_teacher(args: Args) -> str:
    """--import-sb3: the SB3 DQN's Q-network as a teacher file at --save-path, tested as a trained teacher is."""
    if args.save_path is None:
        raise UserError("--import-sb3 needs --save-path: where the imported teacher goes")
    check_overwrite([args.save_path], args.overwrite)
    made_by = provenance()
    q_network, about, sb3_steps = import_dqn(args.import_sb3, args.env_id)
    meta = test_and_save(args.save_path, q_network, args, dict(about, **made_by), dict(train_env_steps=sb3_steps), cost_known=False)
    evaluation = meta["evaluation"]
    print(f"{args.import_sb3} imported as a teacher to {args.save_path}: test mean raw return {evaluation['mean_return']:.1f} "
          f"+- {evaluation['std_return']:.1f} (sample std), solved rate {evaluation['solved_rate']} over {args.test_episodes} episodes; "
          f"cost unknown (SB3 counted {sb3_steps:,} training steps)")
    return args.save_path


def main(args: Args):
    torch.set_num_threads(args.threads)
    seeds = run_seeds(args)
    if len(seeds) > 1:
        raise UserError("dqn_jsrl.py trains one seed a process (its budget and curriculum its own): give --seed")
    if args.evaluate:
        return evaluate_file(args.evaluate, args.test_episodes)
    if args.import_sb3:
        return import_teacher(args)
    save_paths = teacher_paths(args, seeds)
    if args.save_path:  # the default, a new run folder, holds nothing yet
        check_overwrite([p for path in save_paths for p in (path, *(snapshot_path(path, step) for step in args.snapshot_steps))],
                        args.overwrite)
    made_by = provenance()  # read now: later edits to the work tree must not change what made this run
    random.seed(seeds[0])
    np.random.seed(seeds[0])
    # Adam's moments of dead ReLU units decay through subnormal floats, which this CPU computes ~5x slower (the
    # fused Adam step went from 60 to 340 us): flush them to zero while training (undone below, it is process-wide)
    torch.set_flush_denormal(True)
    seed_envs = [SameStepEnvs(args.env_id, 1, args.reward_mode) for _ in seeds]
    obs_dim, n_actions = seed_envs[0].obs_dim, int(seed_envs[0].single_action_space.n)
    args.teacher = find_teacher(args.teacher, args.env_id)  # the file used, recorded with the flags
    teacher, teacher_meta = load_teacher(args.teacher, args.env_id, obs_dim, n_actions)  # frozen; does not move the RNG
    guide_steps = mean_test_length(teacher_meta, args.teacher) if args.guide_steps is None else args.guide_steps  # as ppo_jsrl.py's
    guide = NumpyMLP(teacher.net)

    if args.track:
        probe_wandb()  # before the run folder is made: a refused --track leaves nothing behind
    runs, targets = [], []
    for seed, run_dir, save_path, envs in zip(seeds, make_run_dirs(args, seeds), save_paths, seed_envs):
        torch.manual_seed(seed)  # its initial weights, as a run of its own
        q_network = QNetwork(obs_dim, n_actions, args.hidden_sizes)
        targets.append(copy.deepcopy(q_network).requires_grad_(False))
        runs.append(TeacherRun(args, seed, run_dir, save_path, envs, q_network))

    pack, target_pack = SeedPack([run.q_network for run in runs]), SeedPack(targets)  # a leading seed axis; one seed: itself
    q_network, target_network = pack.stacked, target_pack.stacked
    # torch.optim.Adam's update and clip_grad_norm_'s clipping on one flat tensor (a row a seed): a quarter of a step's time saved
    optimizer = FlatAdam(pack, lr=args.learning_rate)
    acting_q = pack_policy(q_network.net, len(runs))  # every seed's greedy action in one numpy forward a step
    for run in runs:
        run.acting = run.policy = NumpyMLP(run.q_network.net)  # the student alone, as run.evaluator evaluates it: never the guide
        run.evaluator.epsilon = args.end_e  # its sampled mode: the epsilon-greedy policy it acts by at the end, not a softmax of Q
        run.curriculum = JumpStartCurriculum(guide_steps if args.jsrl_strategy == "curriculum" else 0, args.curriculum_stages,
                                             args.jsrl_window, args.jsrl_tolerance, args.env_id, args.jsrl_eval_episodes,
                                             args.jsrl_eval_interval, run.seed)  # at 0 (random, --guide-steps 0): no evaluations
        run.curriculum_env_steps = 0
        run.h_rng = np.random.default_rng([run.seed, GUIDE_STEPS_SEED])  # the random strategy's h: training draws none of it
    about = dict(env_id=args.env_id, obs_dim=obs_dim, n_actions=n_actions, hidden_sizes=list(args.hidden_sizes), seed=seeds[0],
                 gamma=args.gamma, **made_by)  # each seed's: dict(about, seed=run.seed)
    if len(runs) > 1:
        about["seeds_in_process"] = len(runs)

    obs = np.concatenate([run.envs.reset(seed=run.seed) for run in runs])
    start_time, last_print, td_loss = time.time(), 0.0, torch.tensor(0.0)
    try:
        for global_step in range(1, args.total_timesteps + 1):
            raise_if_stopped()  # a Ctrl-C or SIGTERM asked to stop: unwind here, where it is safe
            epsilon = linear_schedule(args.start_e, args.end_e, int(args.exploration_fraction * args.total_timesteps), global_step)
            for run in runs:
                if run.envs.lengths[0] == 0:  # an episode starts: its guide horizon h, fixed to its end
                    run.h = int(run.h_rng.integers(0, guide_steps + 1)) if args.jsrl_strategy == "random" else run.curriculum.guide_steps
            guided = [run.envs.lengths[0] < run.h for run in runs]  # the episode's first h steps: the guide's greedy action
            explore = [not guided[s] and (global_step <= args.learning_starts or run.rng.random() < epsilon) for s, run in enumerate(runs)]
            acted = all(e or g for e, g in zip(explore, guided))  # every action the guide's or random: no forward
            actions = np.zeros(len(runs), np.int64) if acted else acting_q(obs).argmax(-1)
            for s, run in enumerate(runs):
                if guided[s]:
                    actions[s:s + 1] = guide(obs[s:s + 1]).argmax(-1)  # the DQN sees raw observations too
                elif explore[s]:
                    actions[s:s + 1] = run.rng.integers(0, n_actions, 1)
                next_obs, rewards, terminated, truncated, ended_obs, ended = run.envs.step(actions[s:s + 1])
                # bootstrap past a truncation: store the true final observation and "not terminated"
                run.buffer.add(obs[s:s + 1], next_obs if ended_obs is None else ended_obs, actions[s:s + 1], rewards, terminated)
                for _, raw_return, length in ended:  # one the guide began is not the student's
                    run.log_episode(global_step, raw_return, length, min(run.h, length), own=not run.h)
                    run.writer.add_scalar("charts/epsilon", epsilon, global_step)
                obs[s] = next_obs[0]

            if global_step > args.learning_starts and global_step % args.train_frequency == 0:
                for _ in range(args.gradient_steps):
                    b_obs, b_actions, b_rewards, b_next_obs, b_terminated = sample_pack(runs, args.batch_size)
                    with torch.no_grad():
                        target = b_rewards + args.gamma * target_network(b_next_obs).max(-1).values * (1.0 - b_terminated)
                    q_taken = q_network(b_obs).gather(-1, b_actions.unsqueeze(-1)).squeeze(-1)
                    td_loss = F.smooth_l1_loss(q_taken, target) * len(runs)  # the sum of each seed's own mean (they share no weight)
                    optimizer.zero_grad()
                    td_loss.backward()
                    optimizer.clip_grad_norm(args.max_grad_norm)  # each seed's gradient's global norm, as nn.utils.clip_grad_norm_
                    optimizer.step()
                if global_step % 1000 == 0:
                    losses = F.smooth_l1_loss(q_taken, target, reduction="none").detach().reshape(len(runs), -1).mean(-1)
                    check_finite_seeds("TD loss", losses, runs, global_step, "is the learning rate too large?")  # a NaN spreads
                    sps = int(global_step / (time.time() - start_time))
                    for run, loss, q_mean in zip(runs, losses.tolist(), q_taken.detach().reshape(len(runs), -1).mean(-1).tolist()):
                        run.writer.add_scalar("losses/td_loss", loss, global_step)
                        run.writer.add_scalar("losses/q_values", q_mean, global_step)
                        run.writer.add_scalar("charts/SPS", sps, global_step)
            if global_step % args.target_network_frequency == 0:
                target_pack.flat.copy_(pack.flat)

            for run in runs:
                if evaluated := run.curriculum.evaluate_if_due(global_step, guide, run.acting, run.envs.normalize):
                    combined, steps = evaluated
                    run.curriculum_env_steps += steps
                    run.log_scalars(global_step, {"jsrl/combined_return": combined, "jsrl/curriculum_env_steps": run.curriculum_env_steps,
                                                  "jsrl/guide_steps": run.curriculum.guide_steps})
            final = global_step + runs[0].curriculum_env_steps >= args.total_timesteps  # training and curriculum steps: the budget
            if runs[0].evaluator.due(global_step, final):
                for run in runs:
                    check_weights(run.q_network, global_step, run.seed, len(runs))
                evaluate_runs(runs, global_step, final)
                for run in runs:
                    mean_return, run.validation_steps = run.evaluator.means["deterministic"][-1], run.evaluator.env_steps
                    if mean_return > run.best["mean_return"]:
                        run.best = {"mean_return": mean_return, "state_dict": own_copy(run.q_network), "global_step": global_step}
            if global_step in args.snapshot_steps:  # the network as it is now, after this step's validation
                for run in runs:
                    check_weights(run.q_network, global_step, run.seed, len(runs))
                    run.snapshots[global_step] = snapshot_path(run.save_path, global_step)
                    meta = test_and_save(run.snapshots[global_step], run.q_network, args, dict(about, seed=run.seed),
                                         dict(train_env_steps=global_step, validation_env_steps=run.validation_steps,
                                              snapshot_test_env_steps=run.snapshot_test_steps,
                                              curriculum_env_steps=run.curriculum_env_steps),
                                         chosen_at_step=global_step, snapshot=True)
                    run.snapshot_test_steps += meta["cost"]["test_env_steps"]
                    run.writer.add_scalar("snapshot/test_return", meta["evaluation"]["mean_return"], global_step)
                    print(snapshot_line(global_step, run.snapshots[global_step], meta), flush=True)
            if time.time() - last_print >= args.progress_interval or final:
                last_print = time.time()
                print(progress_line(runs, global_step, args.total_timesteps, start_time), flush=True)
            if final:
                break
    finally:  # a stopped run keeps what it logged
        torch.set_flush_denormal(False)
        for run in runs:
            run.close()

    train_seconds = time.time() - start_time
    about.update(train_seconds=round(train_seconds, 1), sps=int(global_step / train_seconds))
    for run in runs:
        run.q_network.load_state_dict(run.best["state_dict"])
        # every env step it cost: training, the curriculum's and the validation's (choosing the best network), the snapshots' tests, its own
        spent = dict(train_env_steps=global_step, curriculum_env_steps=run.curriculum_env_steps, validation_env_steps=run.validation_steps,
                     snapshot_test_env_steps=run.snapshot_test_steps)
        meta = test_and_save(run.save_path, run.q_network, args, dict(about, seed=run.seed), spent,
                             chosen_at_step=run.best["global_step"], validation_mean_return=run.best["mean_return"])
        evaluation, cost = meta["evaluation"], meta["cost"]
        run.finish(dict(teacher=run.save_path, snapshots=run.snapshots, **meta, global_step=global_step,
                        episodes=len(run.episode_log.returns), final_100_mean_return=run.episode_log.recent_mean(), seconds=train_seconds,
                        curriculum_env_steps=run.curriculum_env_steps))
        print(result_line(runs))
        print(f"teacher saved to {run.save_path}: test mean raw return {evaluation['mean_return']:.1f} "
              f"+- {evaluation['std_return']:.1f} (sample std), solved rate {evaluation['solved_rate']} over {args.test_episodes} "
              f"episodes; cost {cost['env_steps']:,} env steps in all")
    return runs[0].save_path if len(runs) == 1 else [run.save_path for run in runs]


if __name__ == "__main__":
    run_command(main, parse_with_preset(), check_args, "stopped; what was logged so far is kept in its run folder")
