"""The studies as data: methods, tasks, seeds and each suite's cells, and the planning of their runs (no I/O).

A cell is one configuration (a method on a task, with its variant's flags, teacher and steps); a run is a cell with a
seed. Runs are named by task, cell and seed, so a cell two suites share is one set of runs in one runs folder.
"""

import os
from dataclasses import dataclass, field, replace

from common.cli import UserError
from common.metrics import EVAL_WINDOW  # noqa: F401  the student-alone final return's evaluations, read by the reports

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the repo: runs start there, locally and on Ray
PAPER_SEEDS = (42, 100, 250, 500, 1000)
SEEDS = PAPER_SEEDS + (1, 2, 3, 4, 5)  # the paper's five and five fixed others, chosen once


@dataclass(frozen=True)
class Method:
    label: str
    command: tuple  # script and its flags
    uses_teacher: bool
    paper_solve: str = ""  # the paper's "episodes to solve" (Tables 1 and 2)
    paper_final: str = ""  # the paper's "final average reward" (Table 1)
    teacher_acts: bool = False  # the teacher acts in some training episodes: their returns are not the student's


METHODS = {
    "ppo": Method("PPO (baseline)", ("ppo_baseline.py",), False, ">550", "140 ± 15"),
    "prm": Method("PPO + PRM (regret)", ("ppo_prm.py", "--score", "regret"), True, "~350", "300 ± 20"),
    "physics": Method("Physics heuristics only", ("ppo_prm.py", "--score", "physics"), False, "~400"),
    "prm+physics": Method("PRM (regret + physics)", ("ppo_prm.py", "--score", "regret+physics"), True, "~350"),
    "pbrs": Method("PBRS, Phi(s) = max_a Q(s,a)", ("ppo_prm.py", "--score", "pbrs"), True),
    "kickstart": Method("Kickstarting (distillation)", ("ppo_kickstart.py",), True),
    "jsrl": Method("JSRL (guide, curriculum)", ("ppo_jsrl.py",), True, teacher_acts=True),
    "jsrl-random": Method("JSRL (guide, random switching)", ("ppo_jsrl.py", "--jsrl-strategy", "random"), True, teacher_acts=True),
    "hurl": Method("HuRL, h(s) = max_a Q(s,a)", ("ppo_hurl.py",), True),
    "bc": Method("BC warm-start, then PPO", ("ppo_bc.py",), True),
    "bc-only": Method("BC alone (the clone, no PPO)", ("ppo_bc.py", "--bc-only"), True),
    "dqn": Method("DQN alone (JSRL's off-policy learner, no guide)", ("dqn_jsrl.py", "--guide-steps", "0"), False),
    "dqn-jsrl": Method("JSRL on DQN (the guide's steps in its replay buffer)", ("dqn_jsrl.py",), True, teacher_acts=True),
    "qdagger": Method("Kickstarting, QDagger's schedule", ("ppo_kickstart.py", "--kick-schedule", "qdagger"), True),
    "sb3-ppo": Method("SB3 PPO (peer, same config)", ("benchmarks/sb3_peers.py", "--algo", "ppo"), False),
}
DEFAULT_METHODS = ("ppo", "prm", "physics", "prm+physics", "pbrs", "kickstart", "jsrl", "hurl", "bc", "bc-only", "jsrl-random", "dqn",
                   "dqn-jsrl")
COLORS = {"ppo": "tab:blue", "prm": "tab:orange", "physics": "tab:green", "prm+physics": "tab:red", "pbrs": "tab:purple",
          "kickstart": "tab:brown", "jsrl": "tab:pink", "hurl": "tab:olive", "qdagger": "tab:cyan", "bc": "gold", "bc-only": "khaki",
          "dqn": "navy", "dqn-jsrl": "crimson", "jsrl-random": "hotpink",
          "sb3-ppo": "tab:gray"}
# the continuous-action fork of each script that has one; the methods the continuous suite runs (its --score choices)
CONTINUOUS_SCRIPTS = {"ppo_baseline.py": "ppo_continuous.py", "ppo_prm.py": "ppo_prm_continuous.py",
                      "ppo_hurl.py": "ppo_hurl_continuous.py", "ppo_bc.py": "ppo_bc_continuous.py",
                      "ppo_kickstart.py": "ppo_kickstart_continuous.py"}
CONTINUOUS_METHODS = ("ppo", "prm", "pbrs")
CONTINUOUS_RUNNABLE = CONTINUOUS_METHODS + ("hurl", "bc", "bc-only", "kickstart", "qdagger")  # all a continuous script runs (not "physics")
CONTINUOUS_LABELS = {"prm": "PPO + PRM (regret, max from Q(s, mu(s)))", "pbrs": "PBRS, Phi(s) = Q(s, mu(s))",
                     "hurl": "HuRL, h(s) = Q(s, mu(s))", "kickstart": "Kickstarting (distillation to N(mu(s), 0.1^2))"}


@dataclass(frozen=True)
class Task:
    """An env and the reward the learner sees; every score reported is the env's raw return."""

    env_id: str
    reward_mode: str = "dense"
    why: str = ""  # one line on what the task tests, for the report
    continuous: bool = False  # continuous actions: each method's continuous script (CONTINUOUS_SCRIPTS) and a TD3 critic teacher
    threshold: float | None = None  # the raw return counted as solved, for an env with no reward_threshold
    student_flags: tuple = ()  # every method's script on this task takes these (MuJoCo: CleanRL's continuous PPO settings)
    eval_interval: int | None = None  # env steps between the student's evaluations, if not EVAL_INTERVAL
    digits: int = 1  # decimals a return is reported with
    swing_to_teacher: bool = False  # a late swing is measured from random to the shipped teacher's test return, not to the threshold

    @property
    def name(self) -> str:
        return self.env_id + ("-delayed" if self.reward_mode == "delayed" else "")

    def flags(self) -> list:
        return ["--env-id", self.env_id] + (["--reward-mode", self.reward_mode] if self.reward_mode != "dense" else [])


LUNAR = Task("LunarLander-v3", why="dense: the paper's task, shaped every step by the env")
MOUNTAIN_CAR = Task("MountainCar-v0", why="sparse: -1 a step until the goal, so no reward tells a good step from a bad one")
ACROBOT = Task("Acrobot-v1", why="sparse, the control case: -1 a step until the swing-up, but PPO learns it alone")
LUNAR_DELAYED = Task("LunarLander-v3", "delayed", why="delayed: the episode's summed reward paid at its last step, 0 before; a "
                     "truncation ends the episode for the learner (nothing is owed after it, so no value is bootstrapped there)")
LUNAR_CONTINUOUS = Task("LunarLanderContinuous-v3", why="continuous actions, a TD3 critic teacher: the max over actions is taken as "
                        "Q(s, mu(s)), the teacher's own action", continuous=True)
PENDULUM = Task("Pendulum-v1", why="continuous and fast: swing up and hold, every step costs", continuous=True,
                threshold=-200.0)  # no reward_threshold: -200 is ours, about where TD3 and SAC end
# MiniGrid (pip install -e .[minigrid]), its sparse reward as it is (1 - 0.9 steps/max_steps at the goal, else 0): the agent's
# 7x7 view and its direction as one flat vector (common/env.py); DQN teachers by train_teacher.py's presets
# (returns in [0, 1], so two decimals; solved at any success, 0.05, so a late swing is measured against the teacher's return)
MINIGRID = tuple(Task(f"MiniGridFlat-{name}", why=why, digits=2, swing_to_teacher=True) for name, why in (
    ("DoorKey-5x5-v0", "sparse, small: pick up the key, open the door, reach the goal; paid only there"),
    ("KeyCorridorS3R1-v0", "sparse: find the key in a side room, unlock the door, pick up the ball behind it"),
    ("DoorKey-8x8-v0", "sparse and long: DoorKey in a room four times as large, 640 steps before truncation")))
# MuJoCo (pip install -e .[mujoco]): TD3 teachers by train_teacher_td3.py (rl-zoo's settings); every student at CleanRL's
# ppo_continuous_action settings (observation and reward normalised, ppo_continuous.py's defaults, and these), evaluated
# every 25k env steps as rl-zoo does
# (CleanRL halves the squared error its vf_coef 0.5 weighs; ours is SB3's plain one, hence 0.25)
CLEANRL_CONTINUOUS = ("--anneal-lr", "--clip-vloss", "--ent-coef", "0", "--vf-coef", "0.25")
MUJOCO = tuple(Task(env_id, why=why, continuous=True, student_flags=CLEANRL_CONTINUOUS, eval_interval=25_000)
               for env_id, why in (("Hopper-v5", "continuous, 3 joints: hop forward without falling (an early end stops the reward)"),
                                   ("HalfCheetah-v5", "continuous, 6 joints: run forward; never ends early, 1000 steps")))
SUITE_TASKS = {"paper": (LUNAR,), "sparse": (MOUNTAIN_CAR, ACROBOT, LUNAR_DELAYED), "teacher": (LUNAR,),
               "continuous": (LUNAR_CONTINUOUS, PENDULUM), "controls": (LUNAR, LUNAR_DELAYED, MOUNTAIN_CAR), "tuning": (LUNAR,),
               "minigrid": MINIGRID, "mujoco": MUJOCO}
SUITE_METHODS = {"paper": DEFAULT_METHODS,
                 "sparse": ("ppo", "prm", "pbrs", "kickstart", "jsrl", "hurl", "bc", "bc-only"),
                 "teacher": ("ppo", "prm", "pbrs", "kickstart"),
                 "continuous": CONTINUOUS_METHODS, "controls": ("ppo", "prm", "pbrs"),
                 "tuning": ("ppo", "prm", "pbrs", "kickstart", "qdagger", "jsrl", "hurl", "bc", "jsrl-random", "sb3-ppo"),
                 "minigrid": ("ppo", "prm", "pbrs", "kickstart", "hurl", "bc", "jsrl-random"),
                 "mujoco": ("ppo", "prm", "pbrs", "hurl", "kickstart", "bc")}
# a method the suite's question calls for that it does not run, and why (its report names it)
SUITE_LEFT_OUT = {"mujoco": {"jsrl-random": "ppo_jsrl.py and dqn_jsrl.py act on discrete actions; there is no continuous JSRL script"}}
# the solved rate on held-out seeds a suite asks of its strong teachers; its report names each teacher short of it
TEACHER_TARGET = {"minigrid": 0.9}
SUITE_STEPS = {"mujoco": 300_000}  # the student's env steps a run, if not 200k: chosen from results/speed_envs.md (see its report)
# a suite whose budget is below its field's: the field's, and the 2-core wall hours the suite is to fit in (its report says both)
FIELD_STEPS = {"mujoco": (1_000_000, 6)}
SUITE_HOURS = {"minigrid": 6}  # a suite at its default budget: the 2-core wall hours it is to fit in (its report gives its own cost)
SPEED_ENVS = "results/speed_envs.json"  # the measured per-step cost a budget is chosen from
SUITE_OUT = {"paper": "results/paper", "sparse": "results/sparse", "teacher": "results/teacher_study", "continuous": "results/continuous",
             "controls": "results/controls", "tuning": "results/tuning", "minigrid": "results/minigrid", "mujoco": "results/mujoco"}
# Studies a suite's command made with other --methods into a folder of their own (the command is in each report's header)
STUDY_OUT = {"sparse_peers": "results/sparse_peers"}

# The teacher study (LunarLander): rungs of teachers/ladder (one DQN run's snapshots, tested; bad, weak, near the paper's
# 75% solved rate) beside the shipped teacher, every teacher-using method with each; PRM's alpha swept with the shipped
# teacher and with the weak rung; PPO alone for --matched-budget-steps, read off at each teacher's cost + the student's steps.
LADDER_RUNGS = (10_000, 100_000, 300_000)
WEAK_RUNG = 100_000
ALPHAS = (0.1, 0.3, 1.0, 3.0, 10.0)
WEAK_ALPHAS = (0.3, 1.0, 3.0)
SPARSE_ALPHAS = (0.1,)  # PRM's alpha beside 1 on the sparse tasks: does a smaller weight rescue it?
# The new suites' second teacher a task: of the snapshots of the shipped teacher's own run (results/teacher_snapshots/), the
# one whose test return is nearest halfway from the random policy's to the shipped teacher's (tests/test_breadth.py checks)
MID_TEACHER_STEPS = {"MiniGridFlat-DoorKey-5x5-v0": 50_000, "MiniGridFlat-KeyCorridorS3R1-v0": 130_000,
                     "MiniGridFlat-DoorKey-8x8-v0": 300_000, "Hopper-v5": 150_000, "HalfCheetah-v5": 100_000}
MID_TEACHER_METHODS = ("prm", "kickstart")  # the methods run with the mid teacher too
MUJOCO_PRM = (0.01, ("--regret-normalize",))  # PRM beside alpha 1 on MuJoCo: the continuous sweep's best by mean
# The continuous regret: alpha swept with the regret as it was (charged on the action sent) and with each option; the sweep's
# cells on the first five seeds (the paper's), its base cells on every seed: the sweep at ten would double the suite's cost.
CONTINUOUS_ALPHAS = (0.01, 0.03, 0.1, 0.3, 1.0)
REGRET_OPTIONS = {"": (), "mean": ("--regret-action", "mean"), "norm": ("--regret-normalize",)}
# The controls (why PRM works where it does): -regret ~ r + gamma Phi(s') - Phi(s) for a Bellman-consistent teacher, so PRM
# at alpha is about (1 + alpha) r + alpha PBRS; these cells take the parts apart at alpha 1.
CONTROLS = {"ppo__reward-scale2": ("ppo", ("--reward-scale", "2"), 1.0, "PPO, reward x 2"),
            "pbrs__reward-scale2": ("pbrs", ("--reward-scale", "2"), 1.0, "PBRS, reward x 2 (PRM without delta)"),
            "prm__reward-scale0.5": ("prm", ("--reward-scale", "0.5"), 0.5, "PRM, reward / 2 ((r - regret) / 2)")}
# The tuner's search spaces (tune.py): method -> {flag of its script: (kind, low, high)}; kind "log" (log-uniform), "float" or
# "int" (uniform). The tuning suite runs each method's best trial, from results/tuning/{method}.json, at every seed beside its
# defaults; the trials ran on TUNING_SEEDS, apart from the seeds that score them.
TUNING_SPACES = {
    "ppo": {"learning-rate": ("log", 1e-5, 1e-3), "ent-coef": ("log", 1e-4, 0.1)},
    "prm": {"alpha": ("log", 0.01, 10.0)},
    "pbrs": {"alpha": ("log", 0.01, 10.0)},
    "kickstart": {"kick-coef": ("log", 0.1, 10.0), "kick-decay-fraction": ("float", 0.1, 1.0), "teacher-temperature": ("log", 0.005, 0.5)},
    "qdagger": {"kick-coef": ("log", 0.1, 10.0), "teacher-temperature": ("log", 0.005, 0.5)},
    "jsrl": {"jsrl-tolerance": ("float", 0.0, 0.3), "curriculum-stages": ("int", 2, 20), "guide-steps": ("int", 20, 400),
             "jsrl-eval-episodes": ("int", 2, 20)},  # h0 as jsrl-random's; the episodes of each evaluation of the combined policy
    "hurl": {"hurl-lambda0": ("float", 0.5, 1.0), "hurl-schedule-fraction": ("log", 0.1, 10.0)},  # HuRL's lambd and ls_rate
    "bc": {"bc-episodes": ("int", 5, 50), "bc-epochs": ("int", 10, 200), "bc-lr": ("log", 3e-4, 1e-2)},
    "jsrl-random": {"guide-steps": ("int", 20, 400)},  # h0; the teacher's mean test episode is 189 steps
}
TUNING_SEEDS = (11, 12, 13)
# The tuning suite scores every default and tuned cell again on these, fixed once: neither the scoring seeds nor the tuning ones
CONFIRMATION_SEEDS = tuple(range(21, 31))
# The student alone, evaluated during training by every PPO script (and SB3's PPO peer, by our evaluator)
EVAL_INTERVAL, EVAL_EPISODES = 10_240, 10
EVAL_FLAGS = ("--eval-interval", str(EVAL_INTERVAL), "--eval-episodes", str(EVAL_EPISODES))


def repo_relative(path: str) -> str:
    """A path inside the repo relative to its root (runs start there, locally and on Ray), else absolute."""
    relative = os.path.relpath(os.path.abspath(path), ROOT)
    return os.path.abspath(path) if relative.startswith("..") else relative


def shipped_teacher(task: Task) -> str:
    return os.path.join("teachers", f"{task.env_id}.pt")


def mid_teacher(task: Task) -> str:
    return os.path.join("teachers", f"{task.env_id}_step{MID_TEACHER_STEPS[task.env_id]}.pt")


def ladder_teacher(step: int) -> str:
    return os.path.join("teachers", "ladder", f"LunarLander-v3_step{step}.pt")


def study_teachers() -> list:
    """The teacher study's teachers, weakest first: the ladder's rungs, then the shipped teacher (repo-relative)."""
    return [ladder_teacher(step) for step in LADDER_RUNGS] + [shipped_teacher(LUNAR)]


def teacher_label(path: str) -> str:
    """A teacher's short name: its ladder rung (step10000) or 'shipped'."""
    stem = os.path.splitext(os.path.basename(path))[0]
    return stem.split("_")[-1] if "_step" in stem else "shipped"


@dataclass(frozen=True)
class Cell:
    """One configuration: a method on a task with its variant's own flags, its teacher (a teacher-using method's, the task's
    shipped one by default) and its steps; run once per seed."""

    method: str
    task: Task
    steps: int
    alpha: float = 1.0  # a ppo_prm*.py method's --alpha
    teacher: str | None = None
    flags: tuple = ()
    name: str = ""  # its label in tables, default the method's
    seeds: int = 0  # on the first this many of the suite's seeds (the paper's five by default), if not on all of them
    extra_seeds: tuple = ()  # and on these too (the tuning suite's confirmation seeds)

    @property
    def spec(self) -> Method:
        return METHODS[self.method]

    @property
    def teacher_file(self) -> str | None:
        return (self.teacher or shipped_teacher(self.task)) if self.spec.uses_teacher else None

    @property
    def key(self) -> str:
        """The cell's name in run folders: the method, then what differs from its defaults (teacher, alpha, flags, steps)."""
        parts = [self.method]
        if self.teacher_file and self.teacher_file != shipped_teacher(self.task):
            parts.append(teacher_label(self.teacher_file))
        if self.prm_script and self.alpha != 1.0:
            parts.append(f"alpha{self.alpha:g}")
        for token in self.flags:  # --reward-scale 2 -> reward-scale2, --regret-action mean -> regret-action-mean
            if token.startswith("--"):
                parts.append(token[2:])
            else:
                parts[-1] += token if token.replace(".", "", 1).isdigit() else f"-{token}"
        if self.steps != 200_000:
            parts.append(f"{self.steps // 1000}k")
        return "__".join(parts)

    @property
    def prm_script(self) -> bool:
        return self.spec.command[0] == "ppo_prm.py" and self.spec.uses_teacher

    @property
    def label(self) -> str:
        if self.name:
            return self.name
        return CONTINUOUS_LABELS.get(self.method, self.spec.label) if self.task.continuous else self.spec.label

    def command(self, seed: int) -> list:
        script = CONTINUOUS_SCRIPTS[self.spec.command[0]] if self.task.continuous else self.spec.command[0]
        command = [script, *self.spec.command[1:], "--seed", str(seed), "--total-timesteps", str(self.steps), "--threads", "1",
                   *self.task.flags(), *self.task.student_flags]
        if self.spec.uses_teacher:
            command += (["--alpha", repr(self.alpha)] if self.prm_script else []) + ["--teacher", self.teacher_file]
        command += list(self.flags)
        command += ([] if script == "benchmarks/sb3_peers.py" else ["--progress-interval", "30"])
        return command + ["--eval-interval", str(self.task.eval_interval or EVAL_INTERVAL), "--eval-episodes", str(EVAL_EPISODES)]

    def run(self, seed: int) -> "Run":
        return Run(self.method, seed, f"{self.task.name}__{self.key}__seed{seed}", self.command(seed), self)


@dataclass
class Run:
    method: str
    seed: int
    name: str
    command: list
    cell: Cell | None = field(default=None, compare=False)

    def folder(self, runs_dir):
        return os.path.join(runs_dir, self.name)


def env_threshold(env_id: str) -> float:
    import gymnasium as gym

    threshold = gym.spec(env_id).reward_threshold
    if threshold is None:
        raise UserError(f"{env_id} has no reward_threshold: give --threshold")
    return float(threshold)


def task_threshold(task: Task, args) -> float:
    if args.threshold is not None:
        return args.threshold
    return task.threshold if task.threshold is not None else env_threshold(task.env_id)


def resolve_suite(args):
    """Fill the flags left at None with the suite's defaults (in place; calling it twice changes nothing)."""
    if args.methods is None:
        args.methods = SUITE_METHODS[args.suite]
    if args.total_timesteps is None:
        args.total_timesteps = SUITE_STEPS.get(args.suite, 200_000)
    if args.runs_dir is None:
        args.runs_dir = "runs/reproduce"
    if args.out_dir is None:
        args.out_dir = SUITE_OUT[args.suite]
    if getattr(args, "confirmation_seeds", ()) is None:
        args.confirmation_seeds = CONFIRMATION_SEEDS if args.suite == "tuning" else ()
    return args


def suite_home(suite: str) -> str:
    """The suite's committed folder: its report, and the inputs it reads (tune.py's summaries, the measured residual)."""
    return os.path.join(ROOT, SUITE_OUT[suite])


def base_cells(args) -> list:
    """The suite's methods on each of its tasks, at its alpha, steps and teacher: what its rankings compare."""
    teacher = None if args.teacher is None else repo_relative(args.teacher)
    return [Cell(m, task, args.total_timesteps, args.alpha, teacher) for task in SUITE_TASKS[args.suite] for m in args.methods]


def plan_cells(args) -> list:
    """The suite's cells, in the order they run (the long ones first, so that they do not trail the grid)."""
    tasks, steps, methods = SUITE_TASKS[args.suite], args.total_timesteps, args.methods
    base = base_cells(args)
    if args.suite == "sparse" and "prm" in methods:
        base += [Cell("prm", task, steps, a) for task in tasks for a in SPARSE_ALPHAS if a != args.alpha]
    if args.suite == "teacher":
        base = ([Cell("ppo", LUNAR, args.matched_budget_steps)] if "ppo" in methods else []) + [c for c in base if c.method == "ppo"]
        users = [m for m in methods if METHODS[m].uses_teacher]
        key_teachers = (ladder_teacher(WEAK_RUNG), shipped_teacher(LUNAR))  # at every seed; the other rungs at the paper's five
        base += [Cell(m, LUNAR, steps, args.alpha, t, seeds=0 if t in key_teachers else len(PAPER_SEEDS))
                 for t in study_teachers() for m in users]
        if "prm" in methods:
            base += [Cell("prm", LUNAR, steps, a) for a in ALPHAS if a != args.alpha]
            base += [Cell("prm", LUNAR, steps, a, ladder_teacher(WEAK_RUNG)) for a in WEAK_ALPHAS if a != args.alpha]
    if args.suite == "continuous" and "prm" in methods:
        base += [Cell("prm", task, steps, a, None, options, f"PPO + PRM, alpha {a:g}" + (f" ({name})" if name else ""), len(PAPER_SEEDS))
                 for task in tasks for name, options in REGRET_OPTIONS.items() for a in CONTINUOUS_ALPHAS if (a, name) != (args.alpha, "")]
    if args.suite == "tuning":  # every default and tuned cell at the scoring and the confirmation seeds
        confirm = tuple(args.confirmation_seeds)
        base = [replace(cell, extra_seeds=confirm) for cell in base]
        base += [replace(tuned_cell(m, LUNAR, steps, args.tuned[m], f"{METHODS[m].label}, tuned"), extra_seeds=confirm)
                 for m in methods if m in args.tuned]
    if args.suite == "minigrid" and "prm" in methods:
        base += [Cell("prm", task, steps, a, name=f"PPO + PRM, alpha {a:g}") for task in tasks for a in SPARSE_ALPHAS if a != args.alpha]
    if args.suite == "mujoco" and "prm" in methods:
        alpha, flags = MUJOCO_PRM
        base += [Cell("prm", task, steps, alpha, None, flags, f"PPO + PRM, alpha {alpha:g} (norm)") for task in tasks]
    if args.suite in ("minigrid", "mujoco"):
        base += [Cell(m, task, steps, args.alpha, mid_teacher(task), name=f"{method_label(m, task)}, mid teacher")
                 for task in tasks for m in MID_TEACHER_METHODS if m in methods and task.env_id in MID_TEACHER_STEPS]
    if args.suite == "controls":
        base += [Cell(method, task, steps, alpha, None, flags, label)
                 for task in tasks for method, flags, alpha, label in CONTROLS.values()]
    seen, cells = set(), []
    for cell in base:  # once each
        if cell.key + cell.task.name not in seen:
            seen.add(cell.key + cell.task.name)
            cells.append(cell)
    return cells


def tuned_cell(method: str, task: Task, steps: int, params: dict, name: str = "") -> Cell:
    """A method with the tuner's values of its flags (PRM's alpha as the cell's alpha)."""
    flags = [token for flag, value in params.items() if flag != "alpha" for token in (f"--{flag}", str(value))]
    return Cell(method, task, steps, float(params.get("alpha", 1.0)), flags=tuple(flags), name=name)


def cell_seeds(cell: Cell, seeds) -> list:
    """The seeds a cell runs on: the suite's, or the first cell.seeds of them; then its extra seeds."""
    base = list(seeds)[:cell.seeds] if cell.seeds else list(seeds)
    return base + [seed for seed in cell.extra_seeds if seed not in base]


def plan_runs(args) -> list:
    return [cell.run(seed) for cell in plan_cells(args) for seed in cell_seeds(cell, args.seeds)]


def method_label(method: str, task: Task) -> str:
    """A method's name in a task's tables and figures: with a critic teacher, the max over actions is Q(s, mu(s))."""
    return CONTINUOUS_LABELS.get(method, METHODS[method].label) if task.continuous else METHODS[method].label
