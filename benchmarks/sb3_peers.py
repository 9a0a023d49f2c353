"""Stable-Baselines3 peers of our scripts, on the same hyperparameters, writing the same run files.

SB3 PPO gets the paper's PPO_CONFIG (ppo_baseline.py's defaults, which ppo_continuous.py shares; on a continuous env
such as LunarLanderContinuous-v3 SB3 makes it a diagonal Gaussian, log std 0 at the start); SB3 DQN gets train_teacher.py's
defaults. Each run writes episodes.csv (raw returns, from SB3's Monitor) and summary.json (SPS of the
learning loop), so benchmarks and reproduce.py read SB3 runs and ours alike; a PPO run evaluates the student alone as ours do
(--eval-interval, --eval-episodes: common.evaluate's evaluator on SB3's policy, its eval.csv and summary fields). Needs
`pip install -e .[bench]`.

    python benchmarks/sb3_peers.py --algo ppo --seed 42
"""

import os
import sys
import time
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Literal

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402
import torch  # noqa: E402

import ppo_baseline  # noqa: E402
import train_teacher  # noqa: E402
import train_teacher_td3  # noqa: E402
from common.checkpoint import provenance  # noqa: E402
from common.cli import UserError, check_flags, parse_args, run_command  # noqa: E402
from common.env import make_env  # noqa: E402
from common.evaluate import StudentEvaluator, evaluate_students  # noqa: E402
from common.metrics import EpisodeLog, new_run_dir, write_summary  # noqa: E402


@dataclass
class Args:
    algo: Literal["ppo", "dqn", "td3"] = "ppo"
    """which SB3 algorithm: ppo (vs ppo_baseline.py or ppo_continuous.py), dqn (vs train_teacher.py) or td3 (vs train_teacher_td3.py)"""
    seed: int = 42
    """seed of the run"""
    total_timesteps: int | None = None
    """environment steps; default that of our script (200k for ppo, 500k for dqn)"""
    env_id: str = "LunarLander-v3"
    """the id of the Gymnasium environment"""
    runs_dir: str = "runs"
    """folder of run folders"""
    run_name: str | None = None
    """the run folder's name; default {env_id}__sb3_{algo}__{seed}__{unix time}"""
    threads: int = 1
    """torch threads of this process"""
    validation: bool = False
    """dqn and td3: validate as train_teacher.py / train_teacher_td3.py do (their --eval-episodes greedy episodes every
    --eval-interval env steps), with SB3's EvalCallback, so the two do the same work"""
    eval_interval: int = 10_240
    """ppo: env steps between two evaluations of the student alone (eval.csv, as ppo_baseline.py's; not training samples); 0 = none"""
    eval_episodes: int = 10
    """ppo: episodes per evaluation (env seeds 3,000,000 + i, disjoint from training's)"""


def make_model(args: Args, env):
    from stable_baselines3 import DQN, PPO, TD3

    if args.algo == "ppo":
        ours = ppo_baseline.Args()
        return PPO("MlpPolicy", env, learning_rate=ours.learning_rate, n_steps=ours.num_steps, batch_size=ours.minibatch_size,
                   n_epochs=ours.update_epochs, gamma=ours.gamma, gae_lambda=ours.gae_lambda, clip_range=ours.clip_coef,
                   ent_coef=ours.ent_coef, vf_coef=ours.vf_coef, max_grad_norm=ours.max_grad_norm, seed=args.seed, device="cpu"), ours
    if args.algo == "td3":
        from stable_baselines3.common.noise import NormalActionNoise

        ours = train_teacher_td3.parse_with_preset(["--env-id", args.env_id])
        act_dim = env.action_space.shape[0]
        return TD3("MlpPolicy", env, learning_rate=ours.learning_rate, buffer_size=ours.buffer_size, learning_starts=ours.learning_starts,
                   batch_size=ours.batch_size, tau=ours.tau, gamma=ours.gamma, train_freq=ours.train_frequency,
                   gradient_steps=ours.gradient_steps, policy_delay=ours.policy_frequency, target_policy_noise=ours.policy_noise,
                   target_noise_clip=ours.noise_clip,
                   action_noise=NormalActionNoise(np.zeros(act_dim), np.full(act_dim, ours.exploration_noise)),
                   policy_kwargs=dict(net_arch=list(ours.hidden_sizes)), seed=args.seed, device="cpu"), ours
    ours = train_teacher.Args()
    return DQN("MlpPolicy", env, learning_rate=ours.learning_rate, buffer_size=ours.buffer_size, learning_starts=ours.learning_starts,
               batch_size=ours.batch_size, gamma=ours.gamma, train_freq=ours.train_frequency, gradient_steps=ours.gradient_steps,
               target_update_interval=ours.target_network_frequency, exploration_fraction=ours.exploration_fraction,
               exploration_initial_eps=ours.start_e, exploration_final_eps=ours.end_e, max_grad_norm=ours.max_grad_norm,
               policy_kwargs=dict(net_arch=list(ours.hidden_sizes)), seed=args.seed, device="cpu"), ours


def sb3_policy(model):
    """SB3's policy as our evaluator takes one: a float32 observation batch (numpy) -> its logits, or its Gaussian's mean."""
    def policy(obs):
        with torch.no_grad():
            dist = model.policy.get_distribution(torch.from_numpy(obs)).distribution
        return (dist.logits if getattr(model.policy, "log_std", None) is None else dist.mean).numpy()

    return policy


def student_callback(evaluator: StudentEvaluator):
    """An SB3 callback evaluating the student alone as our PPO scripts do, where they do: ours after each update, so here as
    the next rollout starts (SB3 updates at a rollout's end), and at the end. Its envs and RNG are the evaluator's own."""
    from stable_baselines3.common.callbacks import BaseCallback

    class StudentEvaluation(BaseCallback):
        def evaluate(self, final: bool = False):
            log_std = getattr(self.model.policy, "log_std", None)  # a Gaussian's, state-independent as ours
            evaluate_students([evaluator], [sb3_policy(self.model)], self.model.num_timesteps, final,
                              None if log_std is None else [log_std.detach().numpy().copy()])

        def _on_rollout_start(self):
            self.evaluate()

        def _on_training_end(self):
            self.evaluate(final=True)

        def _on_step(self) -> bool:
            return True

    return StudentEvaluation()


def main(args: Args):
    from stable_baselines3.common.monitor import Monitor

    torch.set_num_threads(args.threads)
    made_by = provenance()
    # Gymnasium's own env, as SB3 would make it; before the run folder: a missing package is refused in one line, leaving nothing
    env = make_env(args.env_id, int_discrete=False)
    run_dir = new_run_dir(args.runs_dir, args.run_name, f"{args.env_id}__sb3_{args.algo}__{args.seed}__{int(time.time())}")
    evaluator = None  # made before SB3 seeds its RNGs (as it makes its model); no TensorBoard: eval.csv and the summary hold it
    if args.algo == "ppo":
        no_board = SimpleNamespace(add_scalar=lambda *_: None)
        evaluator = StudentEvaluator(args.env_id, run_dir, no_board, args.eval_interval, args.eval_episodes, args.seed)
    env = Monitor(env, os.path.join(run_dir, "monitor.csv"))
    model, ours = make_model(args, env)
    total = args.total_timesteps or ours.total_timesteps
    callback = evaluator and student_callback(evaluator)
    if args.validation:
        from stable_baselines3.common.callbacks import EvalCallback

        callback = EvalCallback(Monitor(make_env(args.env_id, int_discrete=False)), n_eval_episodes=ours.eval_episodes,
                                eval_freq=ours.eval_interval, deterministic=True, verbose=0)
    start = time.time()
    model.learn(total_timesteps=total, callback=callback)
    seconds = time.time() - start
    env.close()
    alone = {}
    if evaluator:
        evaluator.close()
        alone = evaluator.summary()

    log = EpisodeLog(run_dir)  # Monitor's raw returns, in our episode file format
    for raw_return, length, step in zip(env.get_episode_rewards(), env.get_episode_lengths(), np.cumsum(env.get_episode_lengths())):
        log.add(int(step), float(raw_return), int(length))
    log.close()
    write_summary(run_dir, dict(args=vars(args), global_step=int(model.num_timesteps), episodes=len(log.returns),
                                final_100_mean_return=log.recent_mean(), sps=int(model.num_timesteps / seconds), seconds=seconds,
                                **made_by, **alone))
    final = alone.get("eval_final_return")
    print(f"sb3 {args.algo} seed {args.seed}: {model.num_timesteps} steps at {int(model.num_timesteps / seconds)} SPS, "
          f"final-100 mean raw return {log.recent_mean():.1f}"
          + ("" if final is None else f", student alone {final:.1f} (deterministic; sampled {alone['eval_final_return_sampled']:.1f})"))


def check_args(args: Args):
    check_flags(args, positive=("total_timesteps", "threads", "eval_episodes"), non_negative=("eval_interval",))
    if args.validation and args.algo == "ppo":
        raise UserError("--validation is for --algo dqn or td3 (ppo evaluates the student alone: --eval-interval)")
    if args.algo != "ppo" and (args.eval_interval, args.eval_episodes) != (Args.eval_interval, Args.eval_episodes):
        raise UserError("--eval-interval and --eval-episodes are for --algo ppo (dqn and td3 validate with --validation)")


if __name__ == "__main__":
    run_command(main, parse_args(Args), check_args)
