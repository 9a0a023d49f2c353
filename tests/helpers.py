"""Small fixtures shared by the tests: a toy env with known episodes, tiny teachers, short run configs."""

import os
import subprocess
import sys

import gymnasium as gym
import numpy as np

from common.teacher import QNetwork, save_teacher

ROOT = __file__.rsplit("/tests/", 1)[0]
# the suites tests/test_reproduce.py runs whole, tiny, checking each section of their reports; README's bare command for one is
# not run a second time by tests/test_readme.py (CI's time)
TINY_SUITES = ("sparse", "teacher", "continuous", "controls")


def ppo_scripts() -> list:
    """Every discrete-action PPO method file (ppo_*.py), so a new method is tested without editing a list."""
    import glob
    import os

    return sorted(os.path.basename(p) for p in glob.glob(os.path.join(ROOT, "ppo_*.py")) if not p.endswith("_continuous.py"))


def continuous_scripts() -> list:
    """Every continuous-action PPO method file (ppo*_continuous.py)."""
    import glob
    import os

    return sorted(os.path.basename(p) for p in glob.glob(os.path.join(ROOT, "ppo*_continuous.py")))


def script_modules() -> list:
    import importlib

    return [importlib.import_module(name[: -len(".py")]) for name in ppo_scripts()]


class CounterEnv(gym.Env):
    """obs = [t, episode number]; reward 1 a step. Odd episodes terminate at t = 3, even ones are
    truncated by the time limit at t = 5 (registered with max_episode_steps=5)."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self):
        self.episode = -1

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.episode, self.t = self.episode + 1, 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        return self._obs(), 1.0, self.episode % 2 == 1 and self.t == 3, False, {}

    def _obs(self):
        return np.array([self.t, self.episode], np.float32)


gym.register("Counter-v0", entry_point=CounterEnv, max_episode_steps=5, disable_env_checker=True)


class EchoEnv(gym.Env):
    """Continuous actions in [-1, 1]^2; obs = [t, the action the env received]; reward = the sum of that action.
    Every episode is truncated by the time limit at t = 4 (registered with max_episode_steps=4)."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(3, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.array([self.t, *action], np.float32), float(np.sum(action)), False, False, {}


gym.register("Echo-v0", entry_point=EchoEnv, max_episode_steps=4, disable_env_checker=True)


def tiny_teacher(path, env_id="LunarLander-v3", obs_dim=8, n_actions=4, seed=0):
    """A random (untrained) teacher file, enough to exercise PRM's code paths."""
    import torch

    torch.manual_seed(seed)
    q = QNetwork(obs_dim, n_actions, (16,))
    save_teacher(str(path), q, dict(env_id=env_id, obs_dim=obs_dim, n_actions=n_actions, hidden_sizes=[16],
                                    total_timesteps=0, seed=seed))
    return q


def tiny_critic_teacher(path, env_id="LunarLanderContinuous-v3", obs_dim=8, act_dim=2, seed=0):
    """A random (untrained) TD3 critic teacher file, enough to exercise the continuous scores' code paths."""
    import torch

    from common.teacher import CriticTeacher, save_critic_teacher

    torch.manual_seed(seed)
    teacher = CriticTeacher(obs_dim, act_dim, (16,))
    save_critic_teacher(str(path), teacher, dict(env_id=env_id, obs_dim=obs_dim, n_actions=act_dim, hidden_sizes=[16], total_timesteps=0,
                                                 seed=seed, teacher_kind="td3"))
    return teacher


def short_run(args_cls, tmp_path, name, **overrides):
    """Args for a run of two 512-step rollouts, one epoch, writing under tmp_path."""
    fields = dict(total_timesteps=1024, num_steps=512, update_epochs=1, runs_dir=str(tmp_path), run_name=name, progress_interval=1e9)
    fields.update(overrides)
    return args_cls(**fields)


def run_script(*argv, cwd=None):
    """Run a script as a user would; returns the CompletedProcess (text output)."""
    return subprocess.run([sys.executable, *argv], cwd=cwd or ROOT, capture_output=True, text=True, timeout=300)


def run_in_process(module, argv, capsys, with_stdout=False):
    """(exit code, stderr), or (exit code, stdout, stderr) with_stdout, of `python <module> argv`, run in this process
    through the script's own parse_args,
    check_args and run_command: seconds cheaper than a new process. Only for commands that stop early (bad
    input): a valid one would run. The signal handlers and numpy error state run_command sets are restored."""
    import signal

    from common import cli

    saved_signals = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    saved_numpy = np.geterr()
    capsys.readouterr()
    try:
        cli.run_command(module.main, cli.parse_args(module.Args, argv), getattr(module, "check_args", None))
        code = 0
    except SystemExit as e:
        code = e.code
    finally:
        for s, handler in saved_signals.items():
            signal.signal(s, handler)
        np.seterr(**saved_numpy)
        cli._stop_requested = False
    captured = capsys.readouterr()
    return (code, captured.out, captured.err) if with_stdout else (code, captured.err)


def run_pids(runs_dir) -> list:
    """Pids of the live (not zombie) ppo_baseline.py processes whose command line names runs_dir."""
    pids = []
    for entry in filter(str.isdigit, os.listdir("/proc")):
        try:
            cmdline = open(f"/proc/{entry}/cmdline", "rb").read().decode(errors="replace")
            state = open(f"/proc/{entry}/stat").read().split(") ")[1].split()[0]
        except OSError:
            continue
        if str(runs_dir) in cmdline and "ppo_baseline.py" in cmdline and state != "Z":
            pids.append(int(entry))
    return pids
