"""PPO + a BC warm start: the frozen teacher (PRM's DQN file, greedy on raw observations) plays --bc-episodes episodes in each
seed's own envs out of its budget, the actor alone is fitted to its actions by cross-entropy (the critic starts untrained), then
ppo_baseline.py's PPO; the teacher's returns are logged apart (bc/*). --bc-only scores the clone with no PPO; --bc-episodes 0 is
ppo_baseline.py's run.

The paper's settings are Stable-Baselines3's PPO defaults, and everything the paper leaves out follows SB3
too (one env, separate 64-64 tanh actor and critic, vf_coef 0.5, max_grad_norm 0.5, Adam eps 1e-5, no LR
annealing, no value clipping); each is a flag.

    python ppo_bc.py --seed 42
    tensorboard --logdir runs
"""

import common  # noqa: F401  first: a Ctrl-C during the slow imports below ends in one line (see common/__init__.py)
import importlib.util
import os
import random
import time
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import torch
import torch.nn as nn

from common.checkpoint import provenance
from common.cli import UserError, check_flags, parse_args, raise_if_stopped, run_command
from common.env import NormalizeObservation, RewardNormalizer, SameStepEnvs
from common.evaluate import play_episodes, save_agent
from common.networks import FlatAdam, NumpyMLP, mlp, sample_categorical
from common.seeds import (PackEnvs, PackRNG, SeedPack, UpdateRecord, check_finite_seeds, close_runs, evaluate_runs, pack_policy,
                          progress_line, result_line, run_seeds, start_runs)
from common.teacher import find_teacher, load_teacher


@dataclass
class Args:
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment (part of the run name)"""
    seed: int = 42
    """seed of the run (python, numpy, torch and the env)"""
    seeds: tuple[int, ...] | None = None
    """train each of these seeds as an independent run of its own, all in this process (--seed is then ignored)"""
    torch_deterministic: bool = True
    """if toggled, `torch.backends.cudnn.deterministic=True` and deterministic algorithms"""
    threads: int = 1
    """torch threads of this process; run more seeds with --seeds, or as parallel processes, instead"""
    runs_dir: str = "runs"
    """folder of run folders: TensorBoard events, episodes.csv, summary.json, the saved agent"""
    run_name: str | None = None
    """the run folder's name ({seed} stands for the seed: needed with several); default {env_id}__{exp_name}__{seed}__{unix time}"""
    track: bool = False
    """also log every TensorBoard scalar to Weights & Biases (pip install -e .[track]; WANDB_MODE=offline is honoured)"""
    wandb_project_name: str = "stepscorer"
    """the W&B project of --track"""
    wandb_entity: str | None = None
    """the W&B entity (user or team) of --track; default: yours"""
    capture_video: bool = False
    """record videos of the agent (needs `pip install -e .[video]`) to runs/{run_name}/videos"""
    save_model: bool = False
    """save the actor to runs/{run_name}/agent.pt (evaluate with `python -m common.evaluate`)"""
    progress_interval: float = 5.0
    """seconds between two progress lines on stdout (0 = one per rollout)"""
    eval_interval: int = 10_240
    """env steps between two evaluations of the student alone (eval.csv, eval/return; not training samples); 0 = none"""
    eval_episodes: int = 10
    """episodes per evaluation (env seeds 3,000,000 + i, disjoint from training's)"""

    # Algorithm: the paper's PPO_CONFIG, and SB3's defaults for what it does not give
    env_id: str = "LunarLander-v3"
    """the id of the Gymnasium environment (discrete actions)"""
    norm_obs: bool = False
    """normalise observations by their running mean and std, clipped at 10 (CleanRL's NormalizeObservation; off: the paper's
    config); the statistics travel with the saved agent, and evaluation never updates them"""
    norm_reward: bool = False
    """divide the learner's reward, after any shaping, by the running std of its discounted sum, clipped at 10 (CleanRL's
    NormalizeReward); logged and reported returns stay raw"""
    reward_scale: float = 1.0
    """the env reward the learner sees, times this (before any shaping); logged and reported returns stay raw"""
    reward_mode: Literal["dense", "delayed"] = "dense"
    """dense: the env's reward each step; delayed: each episode's summed reward paid at its last step, 0 before (logged returns stay raw)"""
    total_timesteps: int = 200_000
    """total environment steps; rollouts continue until at least this many are collected, as in SB3"""
    learning_rate: float = 3e-4
    """learning rate of the Adam optimizer"""
    adam_eps: float = 1e-5
    """epsilon of Adam (SB3's PPO uses 1e-5)"""
    num_envs: int = 1
    """number of parallel environments"""
    num_steps: int = 2048
    """steps per environment per rollout (SB3's n_steps)"""
    anneal_lr: bool = False
    """linearly anneal the learning rate to 0 (CleanRL's default; off in SB3)"""
    gamma: float = 0.99
    """discount factor"""
    gae_lambda: float = 0.95
    """lambda of generalized advantage estimation"""
    minibatch_size: int = 64
    """transitions per minibatch (SB3's batch_size)"""
    update_epochs: int = 10
    """passes over the rollout per update"""
    norm_adv: bool = True
    """normalise advantages within each minibatch"""
    clip_coef: float = 0.2
    """surrogate clipping coefficient"""
    clip_vloss: bool = False
    """clip the value loss around the old values, with clip_coef (CleanRL's default; off in SB3)"""
    ent_coef: float = 0.01
    """entropy bonus coefficient"""
    vf_coef: float = 0.5
    """value loss coefficient (the value loss is the plain MSE, as in SB3)"""
    max_grad_norm: float = 0.5
    """maximum global norm of the gradient"""
    target_kl: float | None = None
    """stop the update's epochs early once the approximate KL exceeds this (None = never)"""
    hidden_size: int = 64
    """width of the two hidden layers of the actor and of the critic"""

    # Behaviour cloning
    teacher: str | None = None
    """teacher file (made by train_teacher.py); its greedy policy plays the episodes cloned; default teachers/{env_id}.pt"""
    bc_episodes: int = 20
    """episodes the teacher plays in each seed's training envs before PPO (with several envs, the others' unfinished ones are
    cut when the last ends); their env steps T_bc are the student's: PPO runs ceil((total_timesteps - T_bc) / (num_envs *
    num_steps)) iterations (none if T_bc >= total_timesteps), its global_step from T_bc; 0 = ppo_baseline.py exactly"""
    bc_epochs: int = 100
    """passes of the cross-entropy fit over the teacher's steps, each shuffled from the seed's own torch generator"""
    bc_lr: float = 3e-3
    """learning rate of the fit's Adam (torch's defaults otherwise)"""
    bc_minibatch_size: int = 256
    """teacher steps per minibatch of the fit"""
    bc_only: bool = False
    """no PPO: the clone is evaluated alone on a full run's schedule (eval.csv, summary.json: its steps, its start states), and the
    run ends"""


class Batch(NamedTuple):
    """A flattened rollout, or one minibatch of it: what the PPO loss reads, by name."""

    obs: torch.Tensor
    actions: torch.Tensor
    logprobs: torch.Tensor  # of the actions, under the policy that collected the rollout
    advantages: torch.Tensor
    returns: torch.Tensor  # the critic's targets
    values: torch.Tensor  # the critic's values when the rollout was collected


class Agent(nn.Module):
    """Separate actor and critic MLPs with orthogonal init (gains sqrt(2), 0.01 for logits, 1 for value)."""

    def __init__(self, obs_dim: int, n_actions: int, hidden_size: int = 64):
        super().__init__()
        self.hidden_sizes = [hidden_size, hidden_size]
        self.actor = mlp(obs_dim, self.hidden_sizes, n_actions, out_gain=0.01)
        self.critic = mlp(obs_dim, self.hidden_sizes, 1, out_gain=1.0)

    def get_value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic(obs).squeeze(-1)

    def log_prob_and_entropy(self, obs: torch.Tensor, actions: torch.Tensor):
        log_probs = self.actor(obs).log_softmax(-1)
        entropy = -(log_probs.exp() * log_probs).sum(-1)
        return log_probs.gather(-1, actions.unsqueeze(-1)).squeeze(-1), entropy


def collect_rollout(envs, policy, rng, next_obs: np.ndarray, num_steps: int):
    """Step the envs num_steps times, sampling actions from policy (the actor's logits, in numpy).

    Returns (rollout, next_obs). rollout holds, per step and env, obs, actions, raw rewards, terminated,
    truncated and final_obs (the true next observation where an episode ended, for bootstrapping), raw_obs and
    raw_final_obs (the same as the env gave them, before any normalisation), and
    episodes: (step, env index, raw return, length) of each episode that ended, in order.
    """
    num_envs, obs_dim = next_obs.shape
    obs = np.zeros((num_steps, num_envs, obs_dim), np.float32)
    final_obs = np.zeros_like(obs)
    raw_obs, raw_final_obs = np.zeros_like(obs), np.zeros_like(obs)  # as the env gave them (a teacher reads these)
    actions = np.zeros((num_steps, num_envs), np.int64)
    rewards = np.zeros((num_steps, num_envs), np.float32)
    terminated = np.zeros((num_steps, num_envs), bool)
    truncated = np.zeros((num_steps, num_envs), bool)
    episodes = []
    gumbel_noise = rng.gumbel(size=(num_steps, num_envs, envs.single_action_space.n))  # one draw per rollout
    for step in range(num_steps):
        obs[step], raw_obs[step] = next_obs, envs.raw_obs
        actions[step] = sample_categorical(policy(next_obs), gumbel_noise[step])
        next_obs, rewards[step], terminated[step], truncated[step], ended_obs, ended = envs.step(actions[step])
        if ended:  # next_obs is already the next episode's first observation; ended_obs the true next one
            final_obs[step], raw_final_obs[step] = ended_obs, envs.raw_final_obs
            episodes += [(step, *episode) for episode in ended]
    rollout = dict(obs=obs, actions=actions, rewards=rewards, terminated=terminated, truncated=truncated,
                   final_obs=final_obs, raw_obs=raw_obs, raw_final_obs=raw_final_obs, episodes=episodes)
    return rollout, next_obs


def next_state_values(agent: Agent, rollout: dict, next_obs: np.ndarray):
    """(V(s_t), V(s_{t+1})) for the whole rollout in batched critic calls (two, three with truncations).

    V(s_{t+1}) is 0 where the episode terminated, and the value of the final observation where it was
    truncated (the time limit is not part of the task, so the return goes on past it).
    """
    num_steps, num_envs, obs_dim = rollout["obs"].shape
    with torch.no_grad():
        values = agent.get_value(torch.from_numpy(rollout["obs"])).numpy()
        next_values = np.concatenate([values[1:], agent.get_value(torch.from_numpy(next_obs))[None].numpy()])
        cut = rollout["truncated"] & ~rollout["terminated"]
        if cut.any():
            next_values[cut] = agent.get_value(torch.from_numpy(rollout["final_obs"][cut])).numpy()
    next_values[rollout["terminated"]] = 0.0
    return values, next_values


def compute_gae(rewards, values, next_values, dones, gamma: float, gae_lambda: float):
    """Generalized advantage estimation; arrays of shape (num_steps, num_envs).

    next_values[t] is the value of the true next state (0 after termination); dones[t] (terminated or
    truncated) stops the recursion, because step t+1 then belongs to the next episode.
    """
    deltas = rewards + gamma * next_values - values
    carry = gamma * gae_lambda * (1.0 - dones)
    advantages = np.zeros_like(deltas)
    last = np.zeros(deltas.shape[1], deltas.dtype)
    for t in reversed(range(len(deltas))):
        last = deltas[t] + carry[t] * last
        advantages[t] = last
    return advantages, advantages + values


def normalize_per_minibatch(advantages: torch.Tensor, minibatch_size: int) -> torch.Tensor:
    """Advantages standardised (mean 0, std 1) within each minibatch of minibatch_size consecutive ones.

    What SB3 and CleanRL do to each minibatch inside the update loop, done for a whole epoch's
    minibatches in one batched operation (five operations a minibatch are a tenth of its cost here).
    A minibatch of a single advantage is left as it is, as in SB3.
    """
    def standardize(rows):  # one minibatch a row
        return (rows - rows.mean(1, keepdim=True)) / (rows.std(1, keepdim=True) + 1e-8)

    full = len(advantages) - len(advantages) % minibatch_size
    head, tail = advantages[:full].view(-1, minibatch_size), advantages[full:]
    if minibatch_size > 1 and len(head):
        head = standardize(head)
    if len(tail) > 1:
        tail = standardize(tail[None])[0]
    return torch.cat([head.reshape(-1), tail])


def approx_kl(logratio: torch.Tensor) -> float:
    """Unbiased low-variance estimate of KL(old || new) from log(new/old) of sampled actions (Schulman, 2020)."""
    return ((logratio.exp() - 1) - logratio).mean().item()


def explained_variance(values: np.ndarray, returns: np.ndarray) -> float:
    """1 - Var(returns - values) / Var(returns): how much of the returns' variance the critic explains (NaN if none)."""
    var_returns = np.var(returns)
    return np.nan if var_returns == 0 else float(1 - np.var(returns - values) / var_returns)


def behaviour_clone(run, obs: torch.Tensor, actions: torch.Tensor, args: Args) -> dict:
    """Fit run.agent.actor to the teacher's actions by cross-entropy, Adam over minibatches shuffled from the seed's own
    generator; logs bc/loss and bc/agreement (the clone's greedy action is the teacher's) each pass, x the pass."""
    optimizer = torch.optim.Adam(run.agent.actor.parameters(), lr=args.bc_lr)
    for epoch in range(1, args.bc_epochs + 1):
        for index in torch.randperm(len(obs), generator=run.generator).split(args.bc_minibatch_size):
            loss = nn.functional.cross_entropy(run.agent.actor(obs[index]), actions[index])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        with torch.no_grad():  # on all of the teacher's steps, after the pass
            logits = run.agent.actor(obs)
        fit = dict(bc_loss=nn.functional.cross_entropy(logits, actions).item(),
                   bc_agreement=(logits.argmax(-1) == actions).float().mean().item())
        run.check_finite("BC loss", fit["bc_loss"], 0, "is --bc-lr too large?")
        for name, value in fit.items():
            run.writer.add_scalar(name.replace("_", "/"), value, epoch)  # TensorBoard only: updates.csv is PPO's updates
    return fit


def check_args(args: Args):
    check_flags(args, positive=("total_timesteps", "reward_scale", "num_steps", "num_envs", "update_epochs", "threads", "learning_rate",
                                "adam_eps", "clip_coef", "max_grad_norm", "target_kl", "hidden_size", "eval_episodes"),
                non_negative=("ent_coef", "vf_coef", "progress_interval", "eval_interval"), unit_interval=("gamma", "gae_lambda"))
    check_flags(args, positive=("bc_epochs", "bc_lr", "bc_minibatch_size"), non_negative=("bc_episodes",))
    if args.bc_only and not args.bc_episodes:
        raise UserError("--bc-only scores a clone of the teacher's episodes: give --bc-episodes > 0")
    if not 0 < args.minibatch_size <= args.num_envs * args.num_steps:
        raise UserError(f"--minibatch-size must be in 1..{args.num_envs * args.num_steps} (num_envs * num_steps)")
    for wanted, module, extra in ((args.capture_video, "moviepy", "video"), (args.track, "wandb", "track")):
        if wanted and importlib.util.find_spec(module) is None:  # refused before anything runs
            raise UserError(f"--{'capture-video' if extra == 'video' else 'track'} needs {module}: pip install -e .[{extra}]")


def main(args: Args):
    made_by = provenance()  # read now: later edits to the work tree must not change what made this run
    seeds = run_seeds(args)  # each an independent run; several share this process's update (see common/seeds.py)
    random.seed(seeds[0])
    np.random.seed(seeds[0])
    torch.set_num_threads(args.threads)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    envs = [SameStepEnvs(args.env_id, args.num_envs, args.reward_mode) for _ in seeds]
    envs = [NormalizeObservation(seed_envs) for seed_envs in envs] if args.norm_obs else envs  # an env transform
    obs_dim, n_actions = envs[0].obs_dim, int(envs[0].single_action_space.n)
    if args.bc_episodes:  # frozen: eval mode, no gradients; loading does not move the RNG
        args.teacher = find_teacher(args.teacher, args.env_id)  # the file used, recorded with the flags
        teacher, _ = load_teacher(args.teacher, args.env_id, obs_dim, n_actions)
        greedy_teacher = NumpyMLP(teacher.net)
    runs = start_runs(args, seeds, envs)  # per seed: its envs, folder, logs, evaluator, RNGs
    if args.capture_video:
        runs[0].envs.record_video(os.path.join(runs[0].run_dir, "videos"))

    for run in runs:
        run.agent = run.build(lambda: Agent(obs_dim, n_actions, args.hidden_size))  # initial weights from the seed's torch RNG
        run.bc_steps, run.bc = 0, dict(bc_teacher_steps=0, bc_teacher_episodes=0)
    bc_start = time.time()
    for run in runs if args.bc_episodes else []:  # before the pack, seed by seed: a pack's clone is its solo run's, bit for bit
        raw_obs, actions, episodes = play_episodes(run.envs, run.seed, lambda obs: greedy_teacher(obs).argmax(-1), args.bc_episodes)
        run.bc_steps = len(raw_obs) * args.num_envs
        for step, _, raw_return, length in episodes:  # the teacher's, never the student's returns
            run.writer.add_scalar("bc/teacher_return", raw_return, (step + 1) * args.num_envs)
        obs = torch.from_numpy(run.envs.normalize(raw_obs.reshape(-1, obs_dim)))  # by the statistics as its play left them
        run.bc = dict(bc_teacher_steps=run.bc_steps, bc_teacher_episodes=len(episodes),
                      bc_teacher_return=float(np.mean([episode[2] for episode in episodes])),
                      **behaviour_clone(run, obs, torch.from_numpy(actions.reshape(-1)), args))
    bc_seconds = time.time() - bc_start
    pack = SeedPack([run.agent for run in runs])  # the seeds' agents as one, a leading seed axis on every weight
    # torch.optim.Adam's update and clip_grad_norm_'s clipping on one flat tensor (a row a seed): see FlatAdam for why
    optimizer = FlatAdam(pack, lr=args.learning_rate, eps=args.adam_eps)
    for run in runs:
        run.policy = NumpyMLP(run.agent.actor)  # evaluates the student; views the actor's weights (made after the pack moved them)
        run.normalize_reward = RewardNormalizer(args.num_envs, args.gamma) if args.norm_reward else None

    batch_size = args.num_envs * args.num_steps
    num_iterations = -(-args.total_timesteps // batch_size)  # ceil: at least total_timesteps, as SB3
    for run in runs:  # less the teacher's steps (see --bc-episodes)
        run.iterations = 0 if args.bc_only else max(0, -(-(args.total_timesteps - run.bc_steps) // batch_size))
    last = max(run.iterations for run in runs)
    # every seed's rollout in one collect_rollout, its envs and RNG its own, one actor forward a step for all (see PackEnvs)
    next_obs = np.concatenate([run.envs.reset(seed=None if args.bc_episodes else run.seed) for run in runs])  # past the teacher's
    pack_envs, pack_rng = PackEnvs([run.envs for run in runs]), PackRNG([run.rng for run in runs], args.num_envs)
    pack_actor = pack_policy(pack.stacked.actor, len(runs))
    global_step, start_time, last_print = 0, time.time(), 0.0

    try:
        for run in (run for run in runs if not run.iterations):  # the clone is all it has (--bc-only): evaluated as a full run
            for k in range(1, num_iterations + 1):  # is, at its steps and on its start states, as every run it is ranked with
                evaluate_runs([run], k * batch_size, final=k == num_iterations)
        for iteration in range(1, last + 1):
            raise_if_stopped()  # a Ctrl-C or SIGTERM asked to stop: unwind here, where it is safe
            if args.anneal_lr:
                optimizer.lr = (1.0 - (iteration - 1.0) / num_iterations) * args.learning_rate

            batches = []
            going = [run for run in runs if iteration <= run.iterations]  # a seed whose teacher took more steps stops sooner
            for s in (s for s, run in enumerate(runs) if run not in going):
                pack_envs.sit_out(s)  # its budget spent: its envs are stepped no more, it has no batch (None)
            pack_rollout, next_obs = collect_rollout(pack_envs, pack_actor, pack_rng, next_obs, args.num_steps)  # every seed's
            for run, (rollout, seed_next_obs) in zip(runs, pack_envs.split(pack_rollout, next_obs)):  # each seed's advantages, as alone
                if run not in going:
                    batches.append(None)
                    continue
                run.stats = {}  # this update's scalars of the seed, logged with its losses
                values, next_values = next_state_values(run.agent, rollout, seed_next_obs)
                rewards = rollout["rewards"] * args.reward_scale
                run.check_finite("reward from the env", rewards, global_step)
                dones = rollout["terminated"] | rollout["truncated"]
                if run.normalize_reward:  # after any shaping: every method's learner sees one scale
                    rewards = run.normalize_reward(rewards, rollout["terminated"])
                advantages, returns = compute_gae(rewards, values, next_values, dones, args.gamma, args.gae_lambda)
                for step, _, raw_return, length in rollout["episodes"]:
                    run.log_episode(run.bc_steps + global_step + (step + 1) * args.num_envs, raw_return, length)

                # flatten the batch; old log-probs in one batched actor call (the policy was fixed all rollout)
                b_obs = torch.from_numpy(rollout["obs"].reshape(batch_size, obs_dim))
                b_actions = torch.from_numpy(rollout["actions"].reshape(-1))
                with torch.no_grad():
                    b_logprobs, _ = run.agent.log_prob_and_entropy(b_obs, b_actions)
                batches.append(Batch(obs=b_obs, actions=b_actions, logprobs=b_logprobs, advantages=torch.from_numpy(advantages.reshape(-1)),
                                     returns=torch.from_numpy(returns.reshape(-1)), values=torch.from_numpy(values.reshape(-1))))
                run.stats["losses/explained_variance"] = explained_variance(values, returns)
            global_step += batch_size

            record, active = UpdateRecord(), [runs.index(run) for run in going]  # active: the seeds whose epochs go on (see --target-kl)
            for epoch in range(args.update_epochs):
                record.new_epoch()
                shuffled = []
                for s, (run, batch) in enumerate(zip(runs, batches)):
                    if s in active:  # each seed shuffles its own batch once an epoch; minibatches are then slices
                        perm = torch.randperm(len(batch.obs), generator=run.generator)
                        batch = Batch(*(field[perm] for field in batch))
                        if args.norm_adv:
                            batch = batch._replace(advantages=normalize_per_minibatch(batch.advantages, args.minibatch_size))
                    shuffled.append(batch)
                for stack in pack.minibatches(shuffled, args.minibatch_size, active):  # minibatch j of every seed, stacked
                    agent, mb = stack.agent, stack.batch  # every field, and every loss below, has a leading seed axis
                    newlogprob, entropy = agent.log_prob_and_entropy(mb.obs, mb.actions)
                    newvalue = agent.get_value(mb.obs)
                    logratio = newlogprob - mb.logprobs
                    ratio = logratio.exp()

                    clipped_ratio = ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)
                    pg_loss = torch.max(-mb.advantages * ratio, -mb.advantages * clipped_ratio).mean(-1)
                    if args.clip_vloss:
                        v_clipped = mb.values + (newvalue - mb.values).clamp(-args.clip_coef, args.clip_coef)
                        v_loss = torch.max((newvalue - mb.returns) ** 2, (v_clipped - mb.returns) ** 2).mean(-1)
                    else:
                        v_loss = ((newvalue - mb.returns) ** 2).mean(-1)
                    terms = dict(policy_loss=pg_loss, value_loss=v_loss, entropy=entropy.mean(-1))  # logged as losses/{name}
                    loss = terms["policy_loss"] - args.ent_coef * terms["entropy"] + args.vf_coef * terms["value_loss"]

                    optimizer.zero_grad()
                    loss.sum().backward()  # the seeds share no weight: each gets the gradient of its own loss
                    optimizer.clip_grad_norm(args.max_grad_norm, stack.seeds)  # each seed's gradient to its own global norm
                    optimizer.step(stack.seeds)
                    record.add(stack, terms, logratio)

                # KL from the saved log-ratios, not per minibatch: a tenth of its cost
                if args.target_kl is not None:
                    active = [s for s in active if approx_kl(record.epoch_logratio(s)) <= args.target_kl]
                    if not active:
                        break

            # once an update, not per minibatch: a NaN loss spreads to the weights, so both show it here
            check_finite_seeds("weight", optimizer.flat, runs, global_step, "is the learning rate too large?")
            for s, run in [(runs.index(run), run) for run in going]:
                mean_terms, logratio = record.seed(s)
                run.check_finite("loss", torch.tensor(list(mean_terms.values())), global_step, "is the learning rate too large?")
                run.log_scalars(run.bc_steps + global_step, {
                    "charts/learning_rate": optimizer.lr, **{f"losses/{name}": value for name, value in mean_terms.items()},
                    "losses/approx_kl": approx_kl(logratio),
                    "losses/clipfrac": ((logratio.exp() - 1.0).abs() > args.clip_coef).float().mean().item(),
                    **run.stats, "charts/SPS": int(global_step * len(runs) / (time.time() - start_time))})
            for run in going:  # seed by seed, their steps apart by their teacher's: the rows stepping together gives (evaluate_students)
                evaluate_runs([run], run.bc_steps + global_step, final=iteration == run.iterations)
            if time.time() - last_print >= args.progress_interval or iteration == last:
                last_print = time.time()
                print(progress_line(runs, global_step, last * batch_size, start_time) + " (PPO's steps)", flush=True)
    finally:  # a stopped run keeps what it logged
        close_runs(runs)

    seconds = time.time() - start_time + bc_seconds  # the teacher's episodes and the fit too
    sps = int(sum(run.bc_steps + run.iterations * batch_size for run in runs) / seconds)  # env steps a second, every seed's
    for run in runs:
        if args.save_model:
            save_agent(os.path.join(run.run_dir, "agent.pt"), run.agent.actor,
                       dict(env_id=args.env_id, obs_dim=obs_dim, n_actions=n_actions, hidden_sizes=run.agent.hidden_sizes, seed=run.seed,
                            **(run.envs.stats() if args.norm_obs else {})))
        run.finish(dict(global_step=run.bc_steps + run.iterations * batch_size, episodes=len(run.episode_log.returns),
                        final_100_mean_return=run.episode_log.recent_mean() if run.episode_log.returns else None,  # JSON has no NaN
                        sps=sps, seconds=seconds, seeds_in_process=len(runs), **run.bc, bc_seconds=bc_seconds, **made_by))
    print(result_line(runs))
    return [run.run_dir for run in runs]


if __name__ == "__main__":
    run_command(main, parse_args(Args), check_args, "stopped; what was logged so far is kept in its run folder")
