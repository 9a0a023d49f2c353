"""Environment factory shared by every script."""

import functools
import itertools
import operator

import gymnasium as gym
import numpy as np

from common.cli import UserError


# MiniGrid (pip install -e .[minigrid]) for an MLP: each task below is registered again as MiniGridFlat-{task}, MiniGrid's own env
# with a flat observation: the agent's 7x7 view (object, colour and state codes, 147 numbers, as MiniGrid gives them) then its
# direction one-hot (4). rl-zoo's FlatObsWrapper feeds the view and the mission text; the mission is fixed within each of these
# tasks, and the direction is not in the view. The reward is MiniGrid's own, 1 - 0.9 * steps / max_steps on reaching the goal
# and 0 otherwise (truncated at max_steps), so a return of at least MINIGRID_SUCCESS is a success.
MINIGRID_TASKS = ("Empty-5x5-v0", "DoorKey-5x5-v0", "DoorKey-6x6-v0", "DoorKey-8x8-v0", "KeyCorridorS3R1-v0", "KeyCorridorS3R2-v0",
                  "MultiRoom-N2-S4-v0", "Unlock-v0")
MINIGRID_SUCCESS = 0.05  # below every success's return (at least 0.1) and above a failure's (0)
MUJOCO_EXTRA = "mujoco"  # the extra a MuJoCo env (Hopper-v5, ...) needs


class FlatMiniGrid(gym.ObservationWrapper):
    """A MiniGrid env whose observation is its view flattened, then its direction one-hot (see MINIGRID_TASKS)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        view = env.observation_space["image"]
        self.view_size = int(np.prod(view.shape))
        self.observation_space = gym.spaces.Box(0.0, 255.0, (self.view_size + 4,), np.float32)

    def observation(self, obs: dict) -> np.ndarray:
        flat = np.zeros(self.view_size + 4, np.float32)
        flat[:self.view_size] = obs["image"].reshape(-1)
        flat[self.view_size + int(obs["direction"])] = 1.0
        return flat


def minigrid_view(env) -> dict:
    """MiniGridEnv.gen_obs, the same observation (a test holds it equal on every task), computed without the Grid objects
    that its slice, its agent_dir + 1 rotations and its occlusion pass build each step (results/speed_minigrid_view.md: the cost).
    Cell k = i * size + j of the view is i to the right and j ahead, as MiniGrid's own rotated sub-grid indexes it."""
    size, grid = env.agent_view_size, env.grid
    top_x, top_y, _, _ = env.get_view_exts()
    gather = view_cells(size, (env.agent_dir + 1) % 4, top_x, top_y, grid.width, grid.height)
    view = list(gather([*grid.grid, minigrid_wall()]))  # outside the grid, a wall as MiniGrid's slice gives
    agent = (size // 2) * size + size - 1
    if env.see_through_walls:
        seen = [True] * len(view)
    else:  # Grid.process_vis: visibility spreads sideways and forward from the agent, row by row, past cells one sees behind
        clear = [cell is None or cell.see_behind() for cell in view]
        seen = [False] * len(view)
        seen[agent] = True
        for j in range(size - 1, -1, -1):
            for step, order in ((size, range(size - 1)), (-size, range(size - 1, 0, -1))):
                for i in order:
                    k = i * size + j
                    if seen[k] and clear[k]:
                        seen[k + step] = True
                        if j > 0:
                            seen[k + step - 1] = seen[k - 1] = True
    view[agent] = env.carrying  # the agent sees what it carries in its own cell
    codes = [(EMPTY_CODE if cell is None else cell.encode()) if visible else UNSEEN_CODE for cell, visible in zip(view, seen)]
    image = np.frombuffer(bytearray(itertools.chain.from_iterable(codes)), np.uint8).reshape(size, size, 3)
    return {"image": image, "direction": env.agent_dir, "mission": env.mission}


EMPTY_CODE, UNSEEN_CODE = (1, 0, 0), (0, 0, 0)  # MiniGrid's encoding of an empty cell (OBJECT_TO_IDX["empty"]) and an unseen one


@functools.cache
def minigrid_wall():
    from minigrid.core.world_object import Wall

    return Wall()


@functools.cache
def view_cells(size: int, turns: int, top_x: int, top_y: int, width: int, height: int):
    """A getter of the view's cells, k = i * size + j, from a grid's cell list with a wall appended (its index past the cells),
    for MiniGrid's sub-grid at (top_x, top_y) rotated left `turns` times (a rotation takes (a, b) to (b, size - 1 - a))."""
    indices = []
    for i in range(size):
        for j in range(size):
            a, b = i, j
            for _ in range(turns):  # undo one left rotation
                a, b = size - 1 - b, a
            x, y = top_x + a, top_y + b
            indices.append(y * width + x if 0 <= x < width and 0 <= y < height else width * height)
    return operator.itemgetter(*indices)


def make_flat_minigrid(task: str, **kwargs) -> gym.Env:
    try:
        import minigrid  # noqa: F401  registers MiniGrid's envs
    except ImportError:
        raise UserError(f"MiniGridFlat-{task} needs MiniGrid: pip install -e .[minigrid]") from None
    env = gym.make(f"MiniGrid-{task}", **kwargs)
    env.unwrapped.gen_obs = MiniGridView(env.unwrapped)  # the env's own step and reset call it
    return FlatMiniGrid(env)


class MiniGridView:
    """A MiniGrid env's gen_obs: minigrid_view of that env. An object, not a closure, so that a copy or a pickle of the env
    carries one of its own."""

    def __init__(self, env):
        self.env = env

    def __call__(self) -> dict:
        return minigrid_view(self.env)


for _task in MINIGRID_TASKS:
    if f"MiniGridFlat-{_task}" not in gym.registry:
        gym.register(f"MiniGridFlat-{_task}", entry_point=make_flat_minigrid, kwargs=dict(task=_task), reward_threshold=MINIGRID_SUCCESS,
                     disable_env_checker=True)


class IntDiscrete(gym.spaces.Discrete):
    """Discrete whose contains answers a plain int with two comparisons. Gymnasium's path for an int (np.iinfo, a cast,
    np.can_cast) costs ~3 us, which LunarLander's step pays in its action check: a few percent of the env's own step. The
    answer is the same for every input; anything but an int goes to Gymnasium's."""

    def __init__(self, space: gym.spaces.Discrete):
        super().__init__(int(space.n), start=int(space.start), dtype=space.dtype)
        self._np_random = space._np_random  # its sampling stream carries over, seeded or not
        info = np.iinfo(self.dtype)
        self._low, self._high = max(int(space.start), int(info.min)), min(int(space.start) + int(space.n) - 1, int(info.max))

    def contains(self, x) -> bool:
        if type(x) is int:
            return self._low <= x <= self._high
        return super().contains(x)


def make_env(env_id: str, int_discrete: bool = True, **kwargs) -> gym.Env:
    """gym.make, with a one-line UserError for an env whose package is not installed: MuJoCo's (this project's extra), MiniGrid's
    (make_flat_minigrid), or another (Box2D's, say: gym's own message, first line). With int_discrete a Discrete action space
    becomes an IntDiscrete (the same space, its int check fast); a peer's library gets Gymnasium's own with int_discrete=False."""
    try:
        env = gym.make(env_id, **kwargs)
    except gym.error.DependencyNotInstalled as e:
        if str(gym.spec(env_id).entry_point).startswith("gymnasium.envs.mujoco"):
            raise UserError(f"{env_id} needs MuJoCo: pip install -e .[{MUJOCO_EXTRA}]") from None
        raise UserError(f"{env_id}: {str(e).strip().splitlines()[0]}") from None
    if int_discrete and type(env.unwrapped.action_space) is gym.spaces.Discrete:
        env.unwrapped.action_space = IntDiscrete(env.unwrapped.action_space)
    return env


class SameStepEnvs:
    """num_envs copies of an env stepped in turn; an episode that ends is reset in that same step.

    The action space is discrete, or with continuous=True a vector in a box; a continuous action is clipped to
    the box's bounds as it is sent to the env, and the caller keeps the unclipped one (its log-prob is of that).

    This is what Gymnasium's SyncVectorEnv does with AutoresetMode.SAME_STEP: every step is a real
    transition, and the true last observation of an episode is handed over apart, to bootstrap a
    truncated one. (Gymnasium's default, NEXT_STEP, spends one extra step on each reset, whose action
    is ignored and whose reward is 0; such a step must never enter a training batch.) Done here in a
    plain loop because the vector env and its statistics wrapper cost ~24 us a step, almost as much as
    LunarLander's own physics, and a tenth of a whole PPO step. Returns are summed from the env's own
    rewards, so the episodes reported are always raw returns.

    reward_mode "delayed" turns the env's reward into a delayed one, for the learner only: each episode's
    summed reward is paid at its last step (termination or truncation) and 0 before. The episodes listed
    carry the raw return in either mode. A truncation is then a termination for the learner: the payment is the
    whole episode's, so nothing is owed after it, and a value bootstrapped there would be of a sum that depends on
    the history already paid.

    raw_obs and raw_final_obs are the last next_obs and final_obs returned, as the env gave them (a wrapper that normalises
    observations leaves them so); normalize(obs) is what the policy sees of an observation (here: itself).
    """

    def __init__(self, env_id: str, num_envs: int = 1, reward_mode: str = "dense", continuous: bool = False):
        try:
            gym.spec(env_id)
        except gym.error.Error as e:
            raise UserError(f"unknown environment {env_id!r} ({e})") from None
        if reward_mode not in ("dense", "delayed"):
            raise UserError(f"reward mode must be dense or delayed, not {reward_mode!r}")
        self.env_id, self.delayed = env_id, reward_mode == "delayed"
        self.envs = [make_env(env_id) for _ in range(num_envs)]
        self.num_envs = num_envs
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        space = self.single_action_space
        if continuous and not (isinstance(space, gym.spaces.Box) and len(space.shape) == 1):
            raise UserError(f"{env_id} has a {type(space).__name__} action space, not a vector of continuous actions: use a discrete "
                            "script (ppo_baseline.py, ppo_prm.py, ...)")
        if not continuous and not isinstance(space, gym.spaces.Discrete):
            raise UserError(f"{env_id} has a {type(space).__name__} action space, not a discrete one: use a continuous script "
                            "(ppo_continuous.py, ...)")
        self.continuous = continuous
        if continuous:  # an action is clipped to the bounds here, as it is sent to the env: the learner keeps the one it drew
            self.low, self.high = space.low, space.high
        self.obs_dim = int(np.prod(self.single_observation_space.shape))
        self.returns, self.lengths = np.zeros(num_envs), np.zeros(num_envs, np.int64)

    def record_video(self, video_dir: str):
        """Record the first env's episodes to video_dir (call before reset)."""
        self.envs[0].close()
        self.envs[0] = gym.wrappers.RecordVideo(gym.make(self.env_id, render_mode="rgb_array"), video_dir)

    def reset(self, seed: int | None = None) -> np.ndarray:
        """First observations, shape (num_envs, obs_dim); env i is seeded with seed + i."""
        self.returns[:], self.lengths[:] = 0.0, 0
        first = [env.reset(seed=None if seed is None else seed + i)[0] for i, env in enumerate(self.envs)]
        self.raw_obs = np.stack(first).astype(np.float32)
        return self.raw_obs

    def step(self, actions: np.ndarray):
        """(next_obs, rewards, terminated, truncated, final_obs, episodes).

        next_obs of an env whose episode just ended is already the next episode's first observation;
        final_obs is then the true next observation of every env (None when no episode ended), and
        episodes lists (env index, raw return, length) of each episode that ended. rewards are the
        learner's: the env's own, or in delayed mode the episode's raw return at its last step, else 0.
        """
        n = self.num_envs
        next_obs = np.empty((n, self.obs_dim), np.float32)
        rewards, terminated, truncated = np.empty(n, np.float32), np.empty(n, bool), np.empty(n, bool)
        last_obs, episodes = {}, []
        for i, env in enumerate(self.envs):
            action = clip(actions[i], self.low, self.high) if self.continuous else int(actions[i])
            obs, reward, terminated[i], truncated[i], _ = env.step(action)
            self.returns[i] += reward
            self.lengths[i] += 1
            ended_here = terminated[i] or truncated[i]
            rewards[i] = (self.returns[i] if ended_here else 0.0) if self.delayed else reward
            terminated[i] = terminated[i] or (self.delayed and truncated[i])  # the delayed payment ends it (see above)
            if ended_here:
                last_obs[i] = obs
                episodes.append((i, float(self.returns[i]), int(self.lengths[i])))
                self.returns[i], self.lengths[i] = 0.0, 0
                obs, _ = env.reset()
            next_obs[i] = obs
        final_obs = None
        if last_obs:
            final_obs = next_obs.copy()
            for i, obs in last_obs.items():
                final_obs[i] = obs
        self.raw_obs, self.raw_final_obs = next_obs, final_obs
        return next_obs, rewards, terminated, truncated, final_obs, episodes

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        return obs

    def close(self):
        for env in self.envs:
            env.close()


def clip(values: np.ndarray, low, high) -> np.ndarray:
    """np.clip(values, low, high) for low <= high, the same values (NaN kept; a zero bound may differ in a zero's sign), without
    np.clip's dispatch: a few us less a call, and actions and observations are clipped every env step."""
    return np.minimum(np.maximum(values, low), high)


class RunningMeanStd:
    """Mean and variance of a stream of batches (the parallel algorithm), starting from mean 0, variance 1 and a count of
    1e-4, as Gymnasium's and CleanRL's normalisation wrappers keep them; float64."""

    def __init__(self, shape=()):
        self.mean, self.var, self.count = np.zeros(shape), np.ones(shape), 1e-4

    def update(self, batch: np.ndarray):
        if len(batch) == 1:  # a seed's one env, every step: numpy's mean and var of one row, exactly, without their dispatch
            mean, n = batch[0], 1
            var = np.square(mean - mean)  # 0, or NaN where the row is inf or NaN
        else:
            mean, var, n = batch.mean(0), batch.var(0), len(batch)
        delta, total = mean - self.mean, self.count + n
        self.mean = self.mean + delta * n / total
        self.var = (self.var * self.count + var * n + np.square(delta) * self.count * n / total) / total
        self.count = total


class NormalizeObservation:
    """SameStepEnvs whose observations come normalised by their running mean and std, then clipped (CleanRL's
    NormalizeObservation and TransformObservation per env: every observation an env returns, the last one of an episode
    and the first one of the next alike, updates the statistics before it is normalised). raw_obs keeps what the env
    gave (for a teacher, which learned on raw observations); normalize(obs) applies the statistics as they are, updating
    nothing (for evaluation); stats() is what a saved agent carries. raw_obs and raw_final_obs are the wrapped envs'."""

    def __init__(self, envs: SameStepEnvs, clip: float = 10.0, epsilon: float = 1e-8):
        self.envs, self.clip, self.epsilon = envs, clip, epsilon
        self.rms = RunningMeanStd((envs.obs_dim,))

    def __getattr__(self, name):  # everything else is the wrapped envs'
        return getattr(self.envs, name)

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        return clip((obs - self.rms.mean) / np.sqrt(self.rms.var + self.epsilon), -self.clip, self.clip).astype(np.float32)

    def reset(self, seed: int | None = None) -> np.ndarray:
        raw = self.envs.reset(seed)
        self.rms.update(raw)
        return self.normalize(raw)

    def step(self, actions: np.ndarray):
        next_obs, rewards, terminated, truncated, final_obs, episodes = self.envs.step(actions)
        if final_obs is not None:  # an episode's last observation, then the next one's first
            ended = terminated | truncated
            self.rms.update(final_obs[ended])
            final_obs = self.normalize(final_obs)
        self.rms.update(next_obs)
        return self.normalize(next_obs), rewards, terminated, truncated, final_obs, episodes

    def stats(self) -> dict:
        return dict(obs_mean=self.rms.mean.tolist(), obs_var=self.rms.var.tolist(), obs_clip=self.clip, obs_epsilon=self.epsilon)


class RewardNormalizer:
    """The learner's rewards divided by the running std of their discounted sum, then clipped (CleanRL's NormalizeReward
    and TransformReward: the discounted sum restarts after a termination; the mean is not subtracted). Applied to a
    rollout's rewards in time order, after any shaping, so every method's learner sees one scale."""

    def __init__(self, num_envs: int, gamma: float, clip: float = 10.0, epsilon: float = 1e-8):
        self.gamma, self.clip, self.epsilon = gamma, clip, epsilon
        self.discounted, self.rms = np.zeros(num_envs), RunningMeanStd()

    def __call__(self, rewards: np.ndarray, terminated: np.ndarray) -> np.ndarray:
        out = np.empty_like(rewards)
        for t in range(len(rewards)):
            self.discounted = self.discounted * self.gamma * (1 - terminated[t]) + rewards[t]
            self.rms.update(self.discounted)
            out[t] = rewards[t] / np.sqrt(self.rms.var + self.epsilon)
        return np.clip(out, -self.clip, self.clip)


def true_next_obs(rollout: dict, raw_next_obs: np.ndarray) -> np.ndarray:
    """s_{t+1} of every step of a rollout, as the env gave it: the next step's raw observation, or the episode's last one where
    it ended. raw_next_obs: the envs' raw observation after the rollout (their raw_obs)."""
    following = np.concatenate([rollout["raw_obs"][1:], raw_next_obs[None]])
    ended = (rollout["terminated"] | rollout["truncated"])[..., None]
    return np.where(ended, rollout["raw_final_obs"], following)
