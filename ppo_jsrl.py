"""PPO + jump-start RL (Uchendu et al. 2022, arXiv:2204.02372): ppo_baseline.py plus a guide, the teacher's greedy policy.

The paper's settings are Stable-Baselines3's PPO defaults, and everything the paper leaves out follows SB3
too (one env, separate 64-64 tanh actor and critic, vf_coef 0.5, max_grad_norm 0.5, Adam eps 1e-5, no LR
annealing, no value clipping); each is a flag.

The guide (the same frozen DQN PRM reads) acts the first h steps of every episode, the student the rest: h steps down from
--guide-steps to 0 by JSRL's curriculum (common/jump_start.py, on evaluations of the combined policy paid out of the budget:
common.seeds.Budget), or is drawn in 0..--guide-steps as each episode begins (--jsrl-strategy random, no evaluations). Guided
steps enter no loss (the guide acts only at an episode's start, so the student's steps stay on-policy); episodes the guide
began are logged apart (charts/guided_return): the student alone (eval.csv) is the score. --guide-steps 0 is ppo_baseline.py.

    python ppo_jsrl.py --seed 42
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
from common.evaluate import save_agent
from common.jump_start import JumpStartCurriculum
from common.networks import FlatAdam, NumpyMLP, mlp, sample_categorical
from common.seeds import (Budget, PackEnvs, PackRNG, SeedPack, UpdateRecord, check_finite_seeds, close_runs, pack_policy, progress_line,
                          result_line, run_seeds, start_runs)
from common.teacher import find_teacher, load_teacher, mean_test_length

JSRL_RANDOM_STREAM = 5_000_000  # --jsrl-strategy random draws h from np.random.default_rng([seed, this]), a stream of the seed's own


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
    """total environment steps, the curriculum's evaluations included: a seed stops once its rollouts and those reach it"""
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

    # Jump-start RL
    teacher: str | None = None
    """teacher file (made by train_teacher.py); its greedy policy is the guide; default teachers/{env_id}.pt"""
    guide_steps: int | None = None
    """the guide's horizon h at the start; default the teacher's mean test episode length; 0 = ppo_baseline.py exactly"""
    jsrl_strategy: Literal["curriculum", "random"] = "curriculum"
    """curriculum: h steps down by JSRL's rule; random: each env's episode draws its own h uniformly in 0..--guide-steps, no
    evaluations (the SB3 jsrl package draws one h for all envs, in 1..h0 guided steps)"""
    curriculum_stages: int = 10
    """h steps down from --guide-steps to 0 in this many equal stages"""
    jsrl_window: int = 3
    """evaluations of the combined policy in the moving mean that decides when h steps down (the SB3 jsrl package's 3)"""
    jsrl_tolerance: float = 0.05
    """h steps down once that moving mean is at least best - tolerance * |best| (the SB3 jsrl package's 0.05)"""
    jsrl_eval_interval: int = 4096
    """rollout env steps between two evaluations of the combined policy (paid out of the budget: neither the paper nor SB3 jsrl do)"""
    jsrl_eval_episodes: int = 10
    """episodes of each evaluation of the combined policy, on start states of the seed's own (common/jump_start.py)"""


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


def collect_rollout(envs, policy, rng, next_obs: np.ndarray, num_steps: int, guide=None, guide_steps=0, guided_count=None, redraw=None):
    """Step the envs num_steps times, sampling actions from policy (the actor's logits, in numpy), but for guide's greedy action in
    the first guide_steps (h: one, or each env's; redraw(i) gives env i's for the episode it begins) steps of each episode (marked
    in rollout["guided"], each step's h in ["guide_steps"]). guided_count: each env's guided steps so far (in place), fifth in episodes.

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
    guided_count = np.zeros(num_envs, np.int64) if guided_count is None else guided_count
    guided, guide_h = np.zeros((num_steps, num_envs), bool), np.zeros((num_steps, num_envs), np.int64)
    episodes = []
    gumbel_noise = rng.gumbel(size=(num_steps, num_envs, envs.single_action_space.n))  # one draw per rollout
    for step in range(num_steps):
        obs[step], raw_obs[step] = next_obs, envs.raw_obs
        actions[step] = sample_categorical(policy(next_obs), gumbel_noise[step])
        guide_h[step], guided[step] = guide_steps, envs.lengths < guide_steps  # the episode's first guide_steps steps are the guide's
        if guided[step].any():
            actions[step] = np.where(guided[step], guide(envs.raw_obs).argmax(-1), actions[step])  # the teacher sees raw observations
            guided_count += guided[step]
        next_obs, rewards[step], terminated[step], truncated[step], ended_obs, ended = envs.step(actions[step])
        if ended:  # next_obs is already the next episode's first observation; ended_obs the true next one
            final_obs[step], raw_final_obs[step] = ended_obs, envs.raw_final_obs
            episodes += [(step, *episode, int(guided_count[episode[0]])) for episode in ended]
            for i, _, _ in ended:
                guided_count[i] = 0
                if redraw:
                    guide_steps[i] = redraw(i)
    rollout = dict(obs=obs, actions=actions, rewards=rewards, terminated=terminated, truncated=truncated,
                   final_obs=final_obs, raw_obs=raw_obs, raw_final_obs=raw_final_obs, episodes=episodes, guided=guided,
                   guide_steps=guide_h)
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


def check_args(args: Args):
    check_flags(args, positive=("total_timesteps", "reward_scale", "num_steps", "num_envs", "update_epochs", "threads", "learning_rate",
                                "adam_eps", "clip_coef", "max_grad_norm", "target_kl", "hidden_size", "eval_episodes"),
                non_negative=("ent_coef", "vf_coef", "progress_interval", "eval_interval"), unit_interval=("gamma", "gae_lambda"))
    if not 0 < args.minibatch_size <= args.num_envs * args.num_steps:
        raise UserError(f"--minibatch-size must be in 1..{args.num_envs * args.num_steps} (num_envs * num_steps)")
    check_flags(args, positive=("curriculum_stages", "jsrl_window", "jsrl_eval_interval", "jsrl_eval_episodes"),
                non_negative=("guide_steps", "jsrl_tolerance"))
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
    args.teacher = find_teacher(args.teacher, args.env_id)  # the file used, recorded with the flags
    teacher, teacher_meta = load_teacher(args.teacher, args.env_id, obs_dim, n_actions)  # frozen; does not move the RNG
    guide_steps = mean_test_length(teacher_meta, args.teacher) if args.guide_steps is None else args.guide_steps  # h at first
    runs = start_runs(args, seeds, envs, extra_columns=["guided_steps"])  # per seed: its envs, folder, logs, evaluator, RNGs
    if args.capture_video:
        runs[0].envs.record_video(os.path.join(runs[0].run_dir, "videos"))

    for run in runs:
        run.agent = run.build(lambda: Agent(obs_dim, n_actions, args.hidden_size))  # initial weights from the seed's torch RNG
    pack = SeedPack([run.agent for run in runs])  # the seeds' agents as one, a leading seed axis on every weight
    # torch.optim.Adam's update and clip_grad_norm_'s clipping on one flat tensor (a row a seed): see FlatAdam for why
    optimizer = FlatAdam(pack, lr=args.learning_rate, eps=args.adam_eps)
    for run in runs:
        run.policy = NumpyMLP(run.agent.actor)  # evaluates the student; views the actor's weights (made after the pack moved them)
        run.normalize_reward = RewardNormalizer(args.num_envs, args.gamma) if args.norm_reward else None
        first = 0 if args.jsrl_strategy == "random" else guide_steps  # at 0: no evaluations
        run.curriculum = JumpStartCurriculum(first, args.curriculum_stages, args.jsrl_window, args.jsrl_tolerance, args.env_id,
                                             args.jsrl_eval_episodes, args.jsrl_eval_interval, run.seed)

    batch_size = args.num_envs * args.num_steps
    num_iterations = -(-args.total_timesteps // batch_size)  # ceil: at least total_timesteps, as SB3
    # every seed's rollout in one collect_rollout, its envs and RNG its own, one actor forward a step for all (see PackEnvs)
    next_obs = np.concatenate([run.envs.reset(seed=run.seed) for run in runs])
    pack_envs, pack_rng = PackEnvs([run.envs for run in runs]), PackRNG([run.rng for run in runs], args.num_envs)
    pack_actor = pack_policy(pack.stacked.actor, len(runs))
    guide, pack_guide = NumpyMLP(teacher.net), pack_policy(teacher.net, len(runs))  # the guide alone, and acting for every seed
    budget, guided_count = Budget(runs, args.total_timesteps, pack_envs), np.zeros(pack_envs.num_envs, np.int64)
    rngs = [np.random.default_rng([seed, JSRL_RANDOM_STREAM]) for seed in seeds]  # --jsrl-strategy random: each seed's draws of h
    redraw = (lambda i: int(rngs[i // args.num_envs].integers(guide_steps + 1))) if args.jsrl_strategy == "random" else None
    h = np.array([redraw(i) for i in range(pack_envs.num_envs)]) if redraw else None  # env i's, uniform in 0..--guide-steps
    global_step, start_time, last_print = 0, time.time(), 0.0

    try:
        for iteration in budget.iterations(num_iterations):  # 1, 2, ... while any seed has budget left
            raise_if_stopped()  # a Ctrl-C or SIGTERM asked to stop: unwind here, where it is safe
            if args.anneal_lr:
                optimizer.lr = (1.0 - (iteration - 1.0) / num_iterations) * args.learning_rate

            batches = []
            h = h if redraw else np.repeat([run.curriculum.guide_steps for run in runs], args.num_envs)  # drawn, or its seed's stage
            pack_rollout, next_obs = collect_rollout(pack_envs, pack_actor, pack_rng, next_obs, args.num_steps, pack_guide, h, guided_count,
                                                     redraw)  # every seed's
            for run, (rollout, seed_next_obs) in budget.rollouts(pack_envs.split(pack_rollout, next_obs), batches):  # with budget left
                run.stats = {"jsrl/guide_steps": rollout["guide_steps"].mean(), "jsrl/guide_share": rollout["guided"].mean()}
                values, next_values = next_state_values(run.agent, rollout, seed_next_obs)
                rewards = rollout["rewards"] * args.reward_scale
                run.check_finite("reward from the env", rewards, global_step)
                dones = rollout["terminated"] | rollout["truncated"]
                if run.normalize_reward:  # after any shaping: every method's learner sees one scale
                    rewards = run.normalize_reward(rewards, rollout["terminated"])
                advantages, returns = compute_gae(rewards, values, next_values, dones, args.gamma, args.gae_lambda)
                for step, _, raw_return, length, guided_steps in rollout["episodes"]:  # one the guide began is not the student's
                    run.log_episode(global_step + (step + 1) * args.num_envs, raw_return, length, guided_steps, own=not guided_steps)

                # flatten the batch; old log-probs in one batched actor call (the policy was fixed all rollout)
                b_obs = torch.from_numpy(rollout["obs"].reshape(batch_size, obs_dim))
                b_actions = torch.from_numpy(rollout["actions"].reshape(-1))
                with torch.no_grad():
                    b_logprobs, _ = run.agent.log_prob_and_entropy(b_obs, b_actions)
                batches.append(Batch(obs=b_obs, actions=b_actions, logprobs=b_logprobs, advantages=torch.from_numpy(advantages.reshape(-1)),
                                     returns=torch.from_numpy(returns.reshape(-1)), values=torch.from_numpy(values.reshape(-1))))
                if rollout["guided"].any():  # the guide's steps are not the student's policy: out of the update (see the docstring)
                    batches[-1] = Batch(*(field[torch.from_numpy(~rollout["guided"].reshape(-1))] for field in batches[-1]))
                run.stats["losses/explained_variance"] = explained_variance(values, returns)
            global_step += batch_size

            record, active = UpdateRecord(), budget.active()  # active: the seeds whose epochs go on (see --target-kl), with budget left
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
            for s, run in budget.running():  # the seeds with budget left
                if evaluated := run.curriculum.evaluate_if_due(global_step, guide, run.policy, run.envs.normalize):
                    combined, steps = evaluated
                    run.stats.update({"jsrl/combined_return": combined, "jsrl/curriculum_env_steps": budget.charge(run, steps)})
                run.stats["jsrl/env_steps_spent"] = budget.spend(s, global_step)  # rollouts and evaluations: it may stop here
                if record.seed(s) is None:  # every step was the guide's: no update
                    continue
                mean_terms, logratio = record.seed(s)
                run.check_finite("loss", torch.tensor(list(mean_terms.values())), global_step, "is the learning rate too large?")
                run.log_scalars(global_step, {
                    "charts/learning_rate": optimizer.lr, **{f"losses/{name}": value for name, value in mean_terms.items()},
                    "losses/approx_kl": approx_kl(logratio),
                    "losses/clipfrac": ((logratio.exp() - 1.0).abs() > args.clip_coef).float().mean().item(),
                    **run.stats, "charts/SPS": int(budget.rollout_steps(global_step) / (time.time() - start_time))})
            budget.evaluate(global_step)  # every seed's episodes stepped together, but those that stopped before
            if time.time() - last_print >= args.progress_interval or budget.done():
                last_print = time.time()
                print(progress_line(runs, global_step, num_iterations * batch_size, start_time) + " (the episodes it acted alone) | guide h"
                      + (f" random 0..{guide_steps}" if redraw else "".join(f" {run.curriculum.guide_steps}" for run in runs)), flush=True)
    finally:  # a stopped run keeps what it logged
        close_runs(runs)

    seconds = time.time() - start_time
    sps = int(budget.rollout_steps(global_step) / seconds)  # rollout env steps a second, every seed's own
    for run in runs:
        if args.save_model:
            save_agent(os.path.join(run.run_dir, "agent.pt"), run.agent.actor,
                       dict(env_id=args.env_id, obs_dim=obs_dim, n_actions=n_actions, hidden_sizes=run.agent.hidden_sizes, seed=run.seed,
                            **(run.envs.stats() if args.norm_obs else {})))
        run.finish(dict(global_step=run.stopped_at, episodes=len(run.episode_log.returns),
                        final_100_mean_return=run.episode_log.recent_mean(), sps=sps, seconds=seconds, seeds_in_process=len(runs),
                        curriculum_env_steps=run.charged, **made_by))
    print(result_line(runs))
    return [run.run_dir for run in runs]


if __name__ == "__main__":
    run_command(main, parse_args(Args), check_args, "stopped; what was logged so far is kept in its run folder")
