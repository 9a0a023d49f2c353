"""Several seeds in one process: each seed an independent run, their networks updated in one batched step.

Each seed keeps what a run of its own has: its env(s), RNG streams, initial weights, Adam state, gradient clipping,
advantage normalisation, evaluation and run folder (SeedRun). What they share is the cost of the update: a SeedPack
holds the seeds' copies of one network as one network with a leading seed axis, whose matrix products are batched
(baddbmm), so one minibatch step serves every seed. On these 64-64 nets a step is dominated by per-operation overhead,
which the seeds then share. The seeds share no weights, so the gradient of the sum of their losses is each seed's own.
Acting is shared the same way: one collect_rollout steps every seed's envs, one actor forward a step for all (PackEnvs),
and the seeds' evaluation episodes step together (evaluate_runs). A method that spends env steps beside its rollouts (its
own evaluations) keeps each seed to its budget with Budget: a seed whose budget is spent sits out while its pack goes on.

A pack of one seed is the plain network itself: the run is bit for bit a solo run's (tested against the code before
packs existed). In a pack of several, seed k's first rollout is its solo run's (same initial weights and RNG streams).
"""

import copy
import warnings
from typing import NamedTuple

import numpy as np
import torch
import torch.nn as nn

from common.cli import UserError, check_finite
from common.evaluate import StudentEvaluator, evaluate_students
from common.metrics import EVAL_WINDOW, EpisodeLog, UpdateLog, new_run_dir, probe_wandb, run_writer, write_summary
from common.networks import NumpyMLP, StackedLinear

# The stacked parameters are strided views of one (seeds, parameters) tensor, and so are their gradients: autograd warns
# that such a layout may be slower; it is what lets one clipping and one Adam call cover every seed.
warnings.filterwarnings("ignore", message="grad and param do not obey the gradient layout contract")


def run_seeds(args) -> tuple:
    """The seeds a command trains: --seeds, else --seed alone; UserError for an empty or duplicated list."""
    seeds = (args.seed,) if args.seeds is None else tuple(args.seeds)
    if not seeds:
        raise UserError("--seeds needs at least one seed")
    if len(set(seeds)) != len(seeds):
        raise UserError(f"--seeds must be distinct, not {' '.join(map(str, seeds))}")
    if len(seeds) > 1 and args.run_name is not None and "{seed}" not in args.run_name:
        raise UserError("--run-name must hold {seed} when several --seeds share it (e.g. --run-name 'mine__seed{seed}')")
    return seeds


class SeedRun:
    """One seed's own things: its seed, envs, torch generator (set by build), numpy generator, run folder, TensorBoard writer,
    episodes.csv, updates.csv and student evaluator. The script sets the algorithm's objects on it (agent, policy, ...)."""

    def __init__(self, args, seed: int, run_dir: str, extra_columns=()):
        self.seed, self.run_dir = seed, run_dir
        self.args = {**vars(args), "seed": seed}
        self.writer = run_writer(args, self.args, run_dir)
        self.episode_log = EpisodeLog(run_dir, extra_columns)
        self.update_log = UpdateLog(run_dir)
        self.evaluator = StudentEvaluator(args.env_id, run_dir, self.writer, args.eval_interval, args.eval_episodes, seed)
        self.rng = np.random.default_rng(seed)  # draws the rollout's actions
        self.generator = None

    def build(self, make):
        """make() under this seed's torch RNG (its initial weights, as a solo run's); the RNG then shuffles its minibatches."""
        torch.manual_seed(self.seed)
        module = make()
        self.generator = torch.Generator()
        self.generator.set_state(torch.get_rng_state())
        return module

    def check_finite(self, what: str, values, global_step: int, hint: str = ""):
        """check_finite naming this seed when the process has several: all of them stop (a pack stops as a whole)."""
        check_finite(what, values, global_step, hint, self.seed, self.pack_size)

    def log_episode(self, global_step: int, raw_return: float, length: int, *extra, own: bool = True):
        """A finished episode: a row of episodes.csv (extra: the script's own columns) and its raw return, as the student's
        (charts/episodic_return, EpisodeLog.own_returns) if it acted alone (own), else apart (charts/guided_return: a guide began it)."""
        self.episode_log.add(global_step, raw_return, length, *extra, own=own)
        self.writer.add_scalar("charts/episodic_return" if own else "charts/guided_return", raw_return, global_step)  # raw, never shaped
        self.writer.add_scalar("charts/episodic_length", length, global_step)

    def log_scalars(self, global_step: int, scalars: dict):
        """TensorBoard scalars, and the same as one row of updates.csv (committed with results: TensorBoard is not)."""
        for name, value in scalars.items():
            self.writer.add_scalar(name, value, global_step)
        self.update_log.add(global_step, scalars)

    def finish(self, summary: dict):
        write_summary(self.run_dir, dict(args=self.args, **summary, **self.evaluator.summary()))

    def close(self):
        for part in (self.evaluator, self.writer, self.episode_log, self.update_log, getattr(self, "envs", None)):
            if part is not None:
                part.close()


def make_run_dirs(args, seeds) -> list:
    """Each seed's run folder, made (and checked writable) now: --run-name with {seed} filled in, or the default name."""
    import time

    stamp = int(time.time())
    names = [None if args.run_name is None else args.run_name.replace("{seed}", str(seed)) for seed in seeds]
    return [new_run_dir(args.runs_dir, name, f"{args.env_id}__{args.exp_name}__{seed}__{stamp}") for seed, name in zip(seeds, names)]


def start_runs(args, seeds, envs: list, extra_columns=()) -> list:
    """A SeedRun per seed, with its envs; every run folder is made (and checked writable) before any run starts."""
    if getattr(args, "track", False):
        probe_wandb()  # before any run folder is made: a refused --track leaves nothing behind
    runs = [SeedRun(args, seed, run_dir, extra_columns) for seed, run_dir in zip(seeds, make_run_dirs(args, seeds))]
    for run, seed_envs in zip(runs, envs):
        run.envs, run.pack_size = seed_envs, len(runs)
    return runs


def progress_line(runs: list, global_step: int, total: int, start_time: float) -> str:
    """One line of progress over the seeds: steps of each, seed-steps a second, episodes and the mean raw return of the last
    100 episodes the student acted alone (all but those a guide began), averaged over the seeds."""
    import time

    sps = int(global_step * len(runs) / (time.time() - start_time))
    means = [run.episode_log.recent_mean() for run in runs]
    seeds = f" | seeds {len(runs)}" if len(runs) > 1 else ""
    return (f"step {global_step:>8}/{total} | SPS {sps:>5}{seeds} | episodes {sum(len(run.episode_log.returns) for run in runs):>5} "
            f"| mean raw return (last 100) {np.nanmean(means) if np.isfinite(means).any() else np.nan:8.1f}")


def result_line(runs: list) -> str:
    """A script's last line: what README ranks, the student alone's final return (deterministic, the mean of its last
    EVAL_WINDOW evaluations; sampled beside it), and the training return (the mean raw return of its last 100 training
    episodes it acted alone, as progress_line's); a pack's the mean over its seeds."""
    summaries = [run.evaluator.summary() for run in runs]
    recent = [run.episode_log.own_returns for run in runs]
    training = np.nanmean([np.mean(r[-100:]) for r in recent if len(r)]) if any(len(r) for r in recent) else np.nan
    over = f", the mean over {len(runs)} seeds" if len(runs) > 1 else ""
    if summaries[0]["eval_final_return"] is None:
        alone = "student alone not evaluated (--eval-interval 0)"
    else:
        final = [np.mean([s[f"eval_final_return{suffix}"] for s in summaries]) for suffix in ("", "_sampled")]
        alone = (f"final return, student alone {final[0]:.1f} (deterministic, the mean of its last "
                 f"{min(EVAL_WINDOW, runs[0].evaluator.count)} evaluations; sampled {final[1]:.1f})")
    return f"done{over}: {alone} | training return (last 100 episodes) {training:.1f}"


def evaluate_runs(runs: list, global_step: int, final=False, log_stds=None):
    """Each run's student evaluation, where due (final: one flag for all, or one a run), their episodes stepped together
    (evaluate_students): run.policy on what run.envs.normalize makes of an observation; log_stds: each run's, for a Gaussian."""
    evaluate_students([run.evaluator for run in runs], [run.policy for run in runs], global_step, final, log_stds,
                      [run.envs.normalize for run in runs])


def close_runs(runs: list):
    for run in runs:
        run.close()


def check_finite_seeds(what: str, values: torch.Tensor, runs: list, global_step: int, hint: str = ""):
    """RunError naming the first seed whose values (a leading seed axis) hold a NaN or an infinity: every seed of the
    process stops there, each keeping what it logged, and none writes a summary (a pack stops as a whole)."""
    finite = values.reshape(len(runs), -1).isfinite().all(1)
    if not finite.all():
        check_finite(what, values, global_step, hint, runs[int((~finite).nonzero()[0])].seed, len(runs))


class PackEnvs:
    """The seeds' env sets as one of seeds * num_envs envs, seed s's at s * num_envs ..., so that one call of a script's own
    collect_rollout steps every seed (with pack_policy and PackRNG): each seed's envs step as in its own run (their
    normalisation too), and split() hands each seed its rollout as its own collect_rollout makes it."""

    def __init__(self, seed_envs: list):
        self.seed_envs, self.per_seed = seed_envs, seed_envs[0].num_envs
        self.num_envs, self.single_action_space = len(seed_envs) * self.per_seed, seed_envs[0].single_action_space
        self.raw_obs = np.concatenate([envs.raw_obs for envs in seed_envs])
        self.out = set()  # the seeds that sit out (sit_out)

    @property
    def lengths(self) -> np.ndarray:
        """Each env's steps so far in its episode."""
        return np.concatenate([envs.lengths for envs in self.seed_envs])

    def sit_out(self, s: int):
        """Seed s's envs are stepped no more (its budget is spent): from now on zeros stand for its observations and rewards,
        and it ends no episode; its envs, and their observation statistics, stay as they were."""
        self.out.add(s)

    def _idle(self, envs):
        n, obs = envs.num_envs, np.zeros((envs.num_envs, envs.obs_dim), np.float32)
        return obs, np.zeros(n, np.float32), np.zeros(n, bool), np.zeros(n, bool), None, []

    def step(self, actions: np.ndarray):
        """SameStepEnvs.step of every seed's envs, joined; an episode's env index is its place in the pack. final_obs of a seed
        none of whose episodes ended is zeros, as its own collect_rollout leaves it."""
        n = self.per_seed
        steps = [self._idle(envs) if s in self.out else envs.step(actions[s * n:(s + 1) * n]) for s, envs in enumerate(self.seed_envs)]
        next_obs, rewards, terminated, truncated = (np.concatenate(field) for field in list(zip(*steps))[:4])
        self.raw_obs = np.concatenate([envs.raw_obs for envs in self.seed_envs])
        final_obs = self.raw_final_obs = None
        if any(step[4] is not None for step in steps):
            final_obs = np.concatenate([np.zeros_like(o) if f is None else f for o, _, _, _, f, _ in steps])
            self.raw_final_obs = np.concatenate([np.zeros_like(o) if f is None else envs.raw_final_obs
                                                 for (o, _, _, _, f, _), envs in zip(steps, self.seed_envs)])
        episodes = [(s * n + i, *rest) for s, step in enumerate(steps) for i, *rest in step[5]]
        return next_obs, rewards, terminated, truncated, final_obs, episodes

    def split(self, rollout: dict, next_obs: np.ndarray) -> list:
        """Each seed's (rollout, next_obs) from the pack's: its envs' columns (contiguous copies, as its own are) and episodes."""
        n, parts = self.per_seed, []
        for s in range(len(self.seed_envs)):
            own = {key: np.ascontiguousarray(value[:, s * n:(s + 1) * n]) for key, value in rollout.items() if key != "episodes"}
            own["episodes"] = [(step, i - s * n, *rest) for step, i, *rest in rollout["episodes"] if s * n <= i < (s + 1) * n]
            parts.append((own, next_obs[s * n:(s + 1) * n].copy()))
        return parts


class PackRNG:
    """The seeds' rollout generators as one, for collect_rollout's draw of shape (steps, seeds * num_envs, ...): each seed
    draws its own envs' block from its own generator, as its own collect_rollout does."""

    def __init__(self, rngs: list, per_seed: int):
        self.rngs, self.per_seed = rngs, per_seed

    def _draw(self, method: str, size) -> np.ndarray:
        return np.concatenate([getattr(rng, method)(size=(size[0], self.per_seed, *size[2:])) for rng in self.rngs], axis=1)

    def gumbel(self, size):
        return self._draw("gumbel", size)

    def standard_normal(self, size):
        return self._draw("standard_normal", size)


def pack_policy(actor: nn.Module, seeds: int):
    """The pack's stacked actor (a leading seed axis) in numpy, acting on PackEnvs' seeds * num_envs observations in one
    forward a step: seed s's rows by its weights, each seed's block one matmul of num_envs rows as its own policy's is
    (BLAS rounds a row by the row count, so this keeps its actions bit for bit). Views the live weights."""
    net = NumpyMLP(actor)
    return lambda obs: net(obs.reshape(seeds, -1, obs.shape[-1])).reshape(len(obs), -1)


class Budget:
    """Each seed's budget of env steps (total) in a pack whose method spends env steps beside its rollouts (evaluations it
    decides by, say: charge() adds them to run.charged). A seed stops at the first update where its rollouts and those reach
    the budget (run.stopped_at: its rollout steps then) and sits out while its pack goes on: its envs are stepped no more
    (PackEnvs.sit_out), and it has no batch (None), no update, no logging and no evaluation after the final one where it
    stopped. Each seed counts its own steps; an annealed learning rate follows the pack's iterations (one that stops
    sooner ends above 0)."""

    def __init__(self, runs: list, total: int, pack_envs: PackEnvs):
        self.runs, self.total, self.pack_envs = runs, total, pack_envs
        for run in runs:
            run.stopped_at, run.charged = None, 0

    def iterations(self, num_iterations: int):
        """1 .. num_iterations, while any seed has budget left."""
        for iteration in range(1, num_iterations + 1):
            if self.done():
                return
            yield iteration

    def active(self) -> list:
        """The seeds (their places in the pack) with budget left."""
        return [s for s, run in enumerate(self.runs) if run.stopped_at is None]

    def running(self) -> list:
        """(s, run) of each seed with budget left."""
        return [(s, self.runs[s]) for s in self.active()]

    def rollouts(self, parts: list, batches: list):
        """(run, its part) of each seed with budget left, of PackEnvs.split's parts; None goes to batches for each one sitting
        out, in its place (the loop appends the batch of each seed it gets)."""
        for run, part in zip(self.runs, parts):
            if run.stopped_at is None:
                yield run, part
            else:
                batches.append(None)

    def charge(self, run, env_steps: int) -> int:
        """env_steps more spent by run beside its rollouts; returns all it was charged."""
        run.charged += env_steps
        return run.charged

    def spend(self, s: int, global_step: int) -> int:
        """After seed s's update at global_step, its rollout steps: the env steps it has spent, rollouts and charges; it stops
        here if they reach its budget."""
        run = self.runs[s]
        if global_step + run.charged >= self.total:
            run.stopped_at = global_step
            self.pack_envs.sit_out(s)
        return global_step + run.charged

    def evaluate(self, global_step: int):
        """The student evaluations of the seeds updated at global_step (evaluate_runs), final for those that stopped there."""
        evaluating = [run for run in self.runs if run.stopped_at in (None, global_step)]
        evaluate_runs(evaluating, global_step, final=[run.stopped_at == global_step for run in evaluating])

    def done(self) -> bool:
        return all(run.stopped_at is not None for run in self.runs)

    def rollout_steps(self, global_step: int) -> int:
        """The rollout env steps of every seed so far, each its own (global_step, or where it stopped)."""
        return sum(run.stopped_at or global_step for run in self.runs)


class Step(NamedTuple):
    """One minibatch step of a pack: the network to run (stacked, or one seed's own), its batch (with a leading seed axis
    for the stacked one), the seeds it steps and their rows in its outputs (None: one seed's own, no seed axis)."""

    agent: nn.Module
    batch: tuple
    seeds: list
    rows: list


class SeedPack:
    """The seeds' copies of one network (same architecture, each initialised by its seed) as one network, `stacked`, whose
    parameters have a leading seed axis; each seed's own module stays usable (acting, values, teacher calls) and shares
    the same storage. flat: every seed's parameters, one row a seed (a row is the flat tensor a solo run's FlatAdam has)."""

    def __init__(self, modules: list):
        self.modules, self.size = modules, len(modules)
        params = [list(m.parameters()) for m in modules]
        self.flat = torch.stack([torch.cat([p.detach().reshape(-1) for p in ps]) for ps in params])
        self.grad = torch.zeros_like(self.flat)
        offsets = np.cumsum([0] + [p.numel() for p in params[0]])
        for s, ps in enumerate(params):  # each seed's parameters become views into its row
            for p, a, b in zip(ps, offsets[:-1], offsets[1:]):
                p.data, p.grad = self.flat[s, a:b].view_as(p), self.grad[s, a:b].view_as(p)
        self.stacked = modules[0] if self.size == 1 else self._stack(modules[0], offsets)

    def _stack(self, module: nn.Module, offsets) -> nn.Module:
        stacked = copy.deepcopy(module)
        leaves = {}
        for (name, p), a, b in zip(module.named_parameters(), offsets[:-1], offsets[1:]):
            leaf = nn.Parameter(torch.empty(0))
            leaf.data = self.flat[:, a:b].view(self.size, *p.shape)
            leaf.grad = self.grad[:, a:b].view(self.size, *p.shape)
            leaves[name] = leaf
        made = {id(leaf) for leaf in leaves.values()}
        for name, child in list(stacked.named_modules()):
            for attr, sub in list(child.named_children()):
                if isinstance(sub, nn.Linear):
                    prefix = f"{name}.{attr}" if name else attr
                    setattr(child, attr, StackedLinear(leaves.pop(f"{prefix}.weight"), leaves.pop(f"{prefix}.bias")))
        for name, leaf in leaves.items():  # parameters held directly (a log std, say): now with a seed axis
            owner, _, attr = name.rpartition(".")
            setattr(stacked.get_submodule(owner), attr, leaf)
        if not all(id(p) in made for p in stacked.parameters()):
            raise TypeError("SeedPack stacks Linear layers and plain parameters only")
        return stacked

    def minibatches(self, batches: list, size: int, active=None):
        """Minibatch j of every seed, in order, as Steps. batches: each seed's shuffled batch (fields of length n_s, the
        same tuple type for all; None for one not active); active: the seeds still updating (all by default). With equal
        lengths every step is one stacked call. Otherwise a seed without a full minibatch j (a shorter batch, or stopped)
        takes part with another seed's data and is not stepped, and a seed's last, shorter minibatch is a step of its own
        network. A step of one seed's own network has no seed axis: with one seed every step is exactly a solo run's."""
        active = list(range(self.size)) if active is None else list(active)
        lengths = [0 if b is None else len(b[0]) for b in batches]
        first = next(b for b in batches if b is not None)
        kind = type(first)

        def own(s, start, stop):  # seed s's minibatch, through its own network
            return Step(self.modules[s], kind(*(f[start:stop] for f in batches[s])), [s], [None])

        if len(set(lengths)) == 1 and len(active) == self.size and self.size > 1:
            stacked = kind(*(torch.stack(fields) for fields in zip(*batches)))
            for start in range(0, lengths[0], size):
                yield Step(self.stacked, kind(*(f[:, start:start + size] for f in stacked)), active, active)
            return
        for start in range(0, max((lengths[s] for s in active), default=0), size):
            full = [s for s in active if lengths[s] >= start + size]
            if len(full) > 1:
                stand_in = full[0]  # whose data a seed without a full minibatch j computes on, unstepped
                mb = kind(*(torch.stack([batches[s if s in full else stand_in][k][start:start + size] for s in range(self.size)])
                            for k in range(len(first))))
                yield Step(self.stacked, mb, full, full)
            elif full:
                yield own(full[0], start, start + size)
            for s in active:
                if start < lengths[s] < start + size:
                    yield own(s, start, lengths[s])


class UpdateRecord:
    """Each seed's loss terms and log-ratios over one update's steps, for its statistics (means, approx KL, clip fraction)."""

    def __init__(self):
        self.steps, self.epoch_start = [], 0

    def add(self, step: Step, terms: dict, logratio: torch.Tensor):
        self.names = list(terms)
        self.steps.append((step, torch.stack(list(terms.values()), -1).detach(), logratio.detach()))

    def new_epoch(self):
        self.epoch_start = len(self.steps)

    def _rows(self, s: int, steps: list) -> list:
        """Seed s's (terms, log-ratios) of each step it took; a row None: the step's outputs have no seed axis."""
        return [(values, logratio) if row is None else (values[row], logratio[row])
                for step, values, logratio in steps for seed, row in zip(step.seeds, step.rows) if seed == s]

    def epoch_logratio(self, s: int) -> torch.Tensor:
        """Seed s's log-ratios since the epoch began (--target-kl stops its epochs on their approximate KL)."""
        return torch.cat([logratio for _, logratio in self._rows(s, self.steps[self.epoch_start:])])

    def seed(self, s: int):
        """(mean of each loss term, all log-ratios) of seed s over the update; None if it had no step."""
        rows = self._rows(s, self.steps)
        if not rows:
            return None
        return dict(zip(self.names, torch.stack([v for v, _ in rows]).mean(0).tolist())), torch.cat([lr for _, lr in rows])
