"""Speed benchmark: our scripts against their SB3 peers, measured one after the other in the same run.

These machines are shared and noisy, so a speed figure is only a ratio against a peer measured in the
same run on the same config. Each run is a fresh process with one torch thread; SPS is environment steps
over the learning loop's time (as SB3 counts its fps), peak memory is the process's maximum RSS.

    python benchmarks/speed.py --suite ppo     # SB3 PPO vs ppo_baseline.py vs ppo_prm.py (paper config)
    python benchmarks/speed.py --suite continuous   # SB3 PPO vs ppo_continuous.py on LunarLanderContinuous-v3
    python benchmarks/speed.py --suite dqn     # SB3 DQN (with and without validation) vs train_teacher.py (teacher config)
    python benchmarks/speed.py --suite td3 --total-timesteps 40000   # SB3 TD3 vs train_teacher_td3.py (rl-zoo's settings)
    python benchmarks/speed.py --suite td3_floor   # the matrix products of one TD3 gradient step, fp32 and bf16, each timed alone
    python benchmarks/speed.py --suite seeds   # seed-steps per CPU-second with 1, 5 and 10 seeds a process (--seeds)
    python benchmarks/speed.py --suite envs    # MiniGrid and MuJoCo: the env alone, PPO against SB3's, the teacher (.[minigrid,mujoco])
"""

import functools
import json
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass, replace
from typing import Literal

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from common.cli import RunError, UserError, check_flags, parse_args, run_command  # noqa: E402
from common.outputs import claim, command_line, regenerates, write_file, write_json  # noqa: E402
NO_EVAL = ["--eval-interval", "0"]  # training speed alone: no evaluation of the student, in SB3's PPO runs too
SUITES = {
    # name: [(label, command)]; the first entry is the peer every ratio is against
    "ppo": [("SB3 PPO", ["benchmarks/sb3_peers.py", "--algo", "ppo", *NO_EVAL]),
            ("ppo_baseline.py", ["ppo_baseline.py", *NO_EVAL]),
            # alpha 0: the baseline's very trajectory with all of PRM's computation, so the SPS gap is PRM's cost alone
            ("ppo_prm.py (regret, alpha 0)", ["ppo_prm.py", "--score", "regret", "--alpha", "0", *NO_EVAL]),
            ("ppo_prm.py (regret, alpha 1)", ["ppo_prm.py", "--score", "regret", *NO_EVAL])],
    # every way of using the teacher, against the baseline they all fork
    "methods": [("ppo_baseline.py", ["ppo_baseline.py", *NO_EVAL]),
                ("ppo_prm.py (regret, alpha 1)", ["ppo_prm.py", "--score", "regret", *NO_EVAL]),
                ("ppo_kickstart.py", ["ppo_kickstart.py", *NO_EVAL]),
                ("ppo_jsrl.py", ["ppo_jsrl.py", *NO_EVAL])],
    # continuous actions: SB3's PPO on a Box env is a diagonal Gaussian with a state-independent log std, as ours
    "continuous": [("SB3 PPO (continuous)", ["benchmarks/sb3_peers.py", "--algo", "ppo", "--env-id", "LunarLanderContinuous-v3", *NO_EVAL]),
                   ("ppo_continuous.py", ["ppo_continuous.py", *NO_EVAL])],
    # TD3 on LunarLanderContinuous, both validating as train_teacher_td3.py does
    "td3": [("SB3 TD3 + validation", ["benchmarks/sb3_peers.py", "--algo", "td3", "--env-id", "LunarLanderContinuous-v3", "--validation"]),
            ("train_teacher_td3.py", ["train_teacher_td3.py", "--test-episodes", "10"]),
            # the matmuls on the CPU's bf16 units where it has them (AVX512-BF16, AMX); elsewhere emulated, and slower
            ("train_teacher_td3.py --precision bf16", ["train_teacher_td3.py", "--test-episodes", "10", "--precision", "bf16"])],
    # train_teacher.py validates as it trains (10 greedy episodes every 10k steps, to keep the best network); the peer
    # does the same with SB3's EvalCallback, and plain SB3 DQN (no validation) is measured beside them
    "dqn": [("SB3 DQN + validation", ["benchmarks/sb3_peers.py", "--algo", "dqn", "--validation"]),
            ("SB3 DQN", ["benchmarks/sb3_peers.py", "--algo", "dqn"]),
            ("train_teacher.py", ["train_teacher.py", "--test-episodes", "10"]),
            # the same work as plain SB3 DQN but for 10 episodes: one validation, at the end (it always validates at the end)
            ("train_teacher.py, validating once", ["train_teacher.py", "--test-episodes", "10", "--eval-interval", "1000000000"]),
            # several teachers a process (--seeds): each seed a run of its own, one batched gradient step for all; its rate is
            # the seeds' steps a second, against one SB3 run's
            ("train_teacher.py, 5 teachers a process", ["train_teacher.py", "--test-episodes", "10"], 5)],
}


@dataclass
class Args:
    suite: Literal["ppo", "methods", "continuous", "dqn", "td3", "td3_floor", "seeds", "envs"] = "ppo"
    """which comparison: ppo (SB3 PPO, ppo_baseline, ppo_prm), methods (ppo_baseline against prm, kickstart, jsrl), continuous
    (SB3 PPO, ppo_continuous on LunarLanderContinuous), dqn (SB3 DQN with and without validation, train_teacher), td3 (SB3
    TD3, train_teacher_td3), td3_floor (the matrix products of one TD3 gradient step alone, fp32 and bf16), seeds (ppo_baseline,
    ppo_prm and ppo_continuous with 1, 5 and 10 seeds a process) or envs (the MiniGrid and MuJoCo tasks: the env alone, our
    PPO against SB3's, the task's teacher script; --total-timesteps is PPO's)"""
    total_timesteps: int = 200_000
    """environment steps of every run"""
    seed: int = 42
    """seed of every run"""
    repeats: int = 3
    """runs of each script, interleaved (peer, ours, peer, ours, ...); a ratio is taken within each repeat, the headline is their median"""
    out: str | None = None
    """also write the table to this markdown file (its headline to a JSON beside it); an existing one only if this same command
    made it, or with --overwrite"""
    overwrite: bool = False
    """replace an existing --out (and its JSON) that another command made"""
    pack_sizes: tuple[int, ...] = (1, 5, 10)
    """seeds suite: seeds a process (--seeds); every ratio is against the first"""
    teacher_steps: int | None = None
    """envs suite: a teacher's training steps after its 1,000 random ones; default each task's (ENV_TASKS)"""
    floor_steps: int = 20_000
    """envs suite: random-action steps of each env alone (its floor)"""
    tasks: tuple[str, ...] = ()
    """envs suite: only these of its tasks (ENV_TASKS' env ids); default all"""


def measure(command: list, args: Args, scratch: str, name: str, seeds=None) -> dict:
    """Run one command as a fresh process; its SPS (from its summary.json), CPU seconds and peak RSS in MB. seeds: a pack of
    that many seeds (--seeds), whose first run's summary is read."""
    seed_flags = ["--seed", str(args.seed)] if seeds is None else ["--seeds", *(str(args.seed + k) for k in range(seeds))]
    full = [sys.executable, *command, *seed_flags, "--total-timesteps", str(args.total_timesteps),
            "--threads", "1", "--runs-dir", scratch, "--run-name", name + ("" if seeds is None else "_{seed}")]
    proc = subprocess.Popen(full, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env={**os.environ, "OMP_NUM_THREADS": "1"})
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        last = proc.stderr.read().decode().strip().splitlines()[-1:]
        raise RunError(f"{' '.join(command)} failed: {last[0] if last else f'exit {proc.returncode}'}")
    with open(os.path.join(scratch, name + ("" if seeds is None else f"_{args.seed}"), "summary.json")) as f:
        summary = json.load(f)
    # the share of its time a ppo_prm.py run spent on the score, timed inside the run
    prm_share = summary["prm_seconds"] / summary["seconds"] if "prm_seconds" in summary else None
    # and on the student's evaluations (a pack's step together: each seed's summary has the pack's time)
    eval_share = summary["eval_seconds"] / summary["seconds"] if "eval_seconds" in summary else None
    return {"sps": summary["sps"], "peak_mb": usage.ru_maxrss / 1024, "prm_share": prm_share, "eval_share": eval_share,
            "cpu": usage.ru_utime + usage.ru_stime,
            "steps": summary.get("global_step", args.total_timesteps) * (seeds or 1),
            "eval_steps": summary.get("eval_env_steps", 0) * (seeds or 1),
            "seconds": summary.get("seconds")}


SEED_SCRIPTS = [("ppo_baseline.py", ["ppo_baseline.py"], "LunarLander-v3"),
                ("ppo_prm.py (regret, alpha 1)", ["ppo_prm.py"], "LunarLander-v3"),
                ("ppo_continuous.py", ["ppo_continuous.py"], "LunarLanderContinuous-v3")]


def env_floor(env_id: str, steps: int = 20_000, minigrid_own_view: bool = False) -> float:
    """Seconds per env step of the env alone (random actions, resets included): the cost no batching of the learner removes.
    minigrid_own_view: a MiniGridFlat env with MiniGrid's own gen_obs in place of common.env.minigrid_view, its peer."""
    import time

    import gymnasium as gym

    env = gym.make(env_id)
    if minigrid_own_view:
        from minigrid.minigrid_env import MiniGridEnv

        env.unwrapped.gen_obs = functools.partial(MiniGridEnv.gen_obs, env.unwrapped)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(steps)]
    start = time.process_time()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return (time.process_time() - start) / steps


def seeds_suite(args: Args, scratch: str) -> list:
    """Seed-steps per CPU-second of each script with pack_sizes seeds a process, interleaved, ratios within each repeat."""
    import statistics

    results = {(label, size): [] for label, _, _ in SEED_SCRIPTS for size in args.pack_sizes}
    for repeat in range(args.repeats):
        for label, command, _ in SEED_SCRIPTS:
            for size in args.pack_sizes:
                result = measure(command, args, scratch, f"{len(results)}_{repeat}_{size}_{command[0][:-3]}", seeds=size)
                result["rate"] = result["steps"] / result["cpu"]
                results[(label, size)].append(result)
                print(f"{label:<28} {size:>2} seeds, run {repeat + 1}: {result['rate']:>6.0f} seed-steps per CPU-second, "
                      f"loop {result['sps']:>6} SPS, peak {result['peak_mb']:.0f} MB", flush=True)
    first, headline = args.pack_sizes[0], {}
    lines = [f"Suite seeds: {args.total_timesteps:,} steps a seed, seeds {args.seed}.., evaluation on (the scripts' defaults), "
             f"{args.repeats} "
             "repeats, one thread a process, interleaved (each script at every pack size, then the next script, then the next repeat).",
             "", "Rate: the seeds' env steps over the process's CPU seconds (user + system, start-up included). Each ratio is against "
             f"the same script with {first} seed(s) in the same repeat; the headline is the median of those ratios.", "",
             "Evaluation: the share of the learning loop's time spent in the student's evaluations (timed inside the run).", "",
             "| script | seeds a process | seed-steps per CPU-second, per repeat | ratio, median | ratio per repeat | loop SPS (median) "
             "| evaluation (median) | peak memory MB (max) |", "|---|---|---|---|---|---|---|---|"]
    for label, _, _ in SEED_SCRIPTS:
        for size in args.pack_sizes:
            rs = results[(label, size)]
            ratios = [r["rate"] / b["rate"] for r, b in zip(rs, results[(label, first)])]
            headline[f"{label} x{size}"] = dict(ratio=statistics.median(ratios), peak_mb=max(r["peak_mb"] for r in rs),
                                                eval_share=statistics.median(r["eval_share"] for r in rs))
            lines.append(f"| {label} | {size} | {', '.join(str(round(r['rate'])) for r in rs)} | {statistics.median(ratios):.2f}x "
                         f"| {', '.join(f'{x:.2f}' for x in ratios)} | {statistics.median(r['sps'] for r in rs):.0f} "
                         f"| {statistics.median(r['eval_share'] for r in rs):.0%} | {max(r['peak_mb'] for r in rs):.0f} |")
    lines += ["", "The floor: the env's own stepping, measured alone (random actions), for the training and the evaluation steps of "
              "the runs above; no batching of the learner removes it.", "",
              "| script | env | CPU us an env step, env alone | eval steps per training step | floor: seed-steps per CPU-second |",
              "|---|---|---|---|---|"]
    for label, _, env_id in SEED_SCRIPTS:
        per_step = env_floor(env_id)
        rs = [r for size in args.pack_sizes for r in results[(label, size)]]
        eval_share = sum(r["eval_steps"] for r in rs) / sum(r["steps"] for r in rs)
        lines.append(f"| {label} | {env_id} | {per_step * 1e6:.0f} | {eval_share:.2f} | {1 / (per_step * (1 + eval_share)):.0f} |")
        headline[f"{label} floor"] = dict(env_us=per_step * 1e6, eval_share=eval_share)
    return lines, headline


# The td3_floor suite: the matrix products of one TD3 gradient step, each timed alone on its own shapes (torch.mm, one thread,
# contiguous operands, warm caches), summed. A layer of in -> out on a batch of B is a forward (B, in) @ (in, out), a weight
# gradient (out, B) @ (B, in) and, where something upstream needs it, an input gradient (B, out) @ (out, in). Each step: the target
# actor and both target critics forward, both critics forward and backward (no gradient of their data inputs); every
# policy_frequency-th step the actor forward, one critic forward and its input gradients down to the action (of the first layer,
# the action's columns only), the actor's backward. Bias, activations, Adam, the acting forward and the env are left out. It is
# the time these products take as separate calls of this library on this CPU, not a bound on every kernel: fused or hand-written
# ones (the twin critics' first layers as one product, say) may beat it.
def td3_step_products(obs_dim: int, act_dim: int, hidden: tuple, batch: int, policy_frequency: int) -> list:
    """[(m, k, n, times a step)] of the products above: an (m, k) @ (k, n) product, counted per step (a fraction for the actor's)."""
    actor = list(zip((obs_dim, *hidden), (*hidden, act_dim)))
    critic = list(zip((obs_dim + act_dim, *hidden), (*hidden, 1)))

    def forward(layers, times):
        return [(batch, i, o, times) for i, o in layers]

    def input_grads(layers, times, first_width=None):
        return [(batch, o, i if k else first_width, times) for k, (i, o) in enumerate(layers) if k or first_width]

    def weight_grads(layers, times):
        return [(o, batch, i, times) for i, o in layers]

    delay = 1 / policy_frequency
    return (forward(actor, 1) + forward(critic, 2) + forward(critic, 2) + input_grads(critic, 2) + weight_grads(critic, 2)
            + forward(actor, delay) + forward(critic, delay) + input_grads(critic, delay, act_dim) + input_grads(actor, delay)
            + weight_grads(actor, delay))


def time_product(m: int, k: int, n: int, dtype, repeats: int) -> float:
    """Median seconds of one (m, k) @ (k, n) in dtype, over repeats blocks of 50."""
    import statistics
    import time

    import torch

    a, b = torch.randn(m, k).to(dtype), torch.randn(k, n).to(dtype)
    for _ in range(20):
        torch.mm(a, b)
    blocks = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(50):
            torch.mm(a, b)
        blocks.append((time.perf_counter() - start) / 50)
    return statistics.median(blocks)


def td3_floor_suite(args: Args) -> tuple:
    """The matrix products of one TD3 gradient step alone, at train_teacher_td3.py's defaults, in fp32 and bf16: their seconds,
    FLOP rate, the gradient steps a second they allow, and what that allows the td3 suite's run (its first learning_starts steps
    random, no gradient step)."""
    import gymnasium as gym
    import torch

    from train_teacher_td3 import Args as TD3Args

    torch.set_num_threads(1)
    td3 = TD3Args()
    with gym.make(td3.env_id) as env:
        spec = dict(obs_dim=env.observation_space.shape[0], act_dim=env.action_space.shape[0], hidden=tuple(td3.hidden_sizes),
                    batch=td3.batch_size, policy_frequency=td3.policy_frequency)
    products = td3_step_products(**spec)
    flops = sum(2 * m * k * n * times for m, k, n, times in products)
    run_steps, random_steps = 40_000, td3.learning_starts  # the td3 suite's command
    lines = [f"Suite td3_floor: the matrix products of one train_teacher_td3.py gradient step at its defaults ({td3.env_id}: "
             f"observation {spec['obs_dim']}, action {spec['act_dim']}, hidden {'-'.join(map(str, spec['hidden']))}, batch "
             f"{spec['batch']}, the actor's update every {spec['policy_frequency']} steps), each timed alone (torch.mm, one thread, "
             f"median of {args.repeats} blocks of 50), summed: {sum(times for *_, times in products):g} products a step "
             f"({len(products)} shapes), {flops / 1e6:.0f} MFLOP. Bias, activations, Adam, acting and the env are left out; fused "
             "or hand-written kernels may beat these separate calls.", "",
             f"The td3 suite's SPS column counts a run of {run_steps:,} steps whose first {random_steps:,} make no gradient step; "
             "the last column is the products' floor in those terms.", "",
             "| precision | products' ms a step | GFLOP/s | gradient steps a second | floor of the td3 suite's SPS |",
             "|---|---|---|---|---|"]
    if not torch.ops.mkldnn._is_mkldnn_bf16_supported():
        lines[0] += " This CPU has no bf16 matmul units: its bf16 row is emulated."
    headline = {}
    for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        seconds = sum(time_product(m, k, n, dtype, args.repeats) * times for m, k, n, times in products)
        suite_sps = run_steps / ((run_steps - random_steps) * seconds)
        headline[name] = dict(ms_a_step=seconds * 1e3, gflops=flops / seconds / 1e9, gradient_steps_a_second=1 / seconds,
                              suite_sps_floor=suite_sps)
        lines.append(f"| {name} | {seconds * 1e3:.2f} | {flops / seconds / 1e9:.0f} | {1 / seconds:.0f} | {suite_sps:.0f} |")
    return lines, headline


# The envs suite: each task's training script (MuJoCo at CleanRL's ppo_continuous_action settings) and teacher script. A
# teacher's cost a training step is the difference of two runs, of 1,000 random steps and of that plus the listed steps (start-up,
# the random steps, its validation and test episodes cancel out).
CLEANRL_CONTINUOUS = ("--anneal-lr", "--clip-vloss", "--ent-coef", "0")
ENV_TASKS = [("MiniGridFlat-DoorKey-5x5-v0", ("ppo_baseline.py",), ("train_teacher.py",), 6_000),
             ("Hopper-v5", ("ppo_continuous.py", *CLEANRL_CONTINUOUS), ("train_teacher_td3.py",), 3_000),
             ("HalfCheetah-v5", ("ppo_continuous.py", *CLEANRL_CONTINUOUS), ("train_teacher_td3.py",), 3_000)]
ENV_ALONE = ("LunarLander-v3", "MiniGridFlat-DoorKey-5x5-v0", "MiniGridFlat-DoorKey-8x8-v0", "MiniGridFlat-KeyCorridorS3R1-v0",
             "MiniGridFlat-MultiRoom-N2-S4-v0", "Hopper-v5", "HalfCheetah-v5", "Walker2d-v5")


def envs_suite(args: Args, scratch: str) -> tuple:
    """CPU seconds per 1,000 env steps of each task's env alone, PPO (ours, SB3's) and teacher, interleaved, within-repeat ratios."""
    import statistics

    import importlib.util

    for module, extra in (("minigrid", "minigrid"), ("mujoco", "mujoco")):
        if importlib.util.find_spec(module) is None:
            raise UserError(f"--suite envs needs {module}: pip install -e .[{extra}] (nothing was run)")
    quick_teacher = ["--learning-starts", "1000", "--eval-episodes", "1", "--test-episodes", "1", "--eval-interval", "1000000000"]
    tasks = [task for task in ENV_TASKS if not args.tasks or task[0] in args.tasks]
    if not tasks:
        raise UserError(f"--tasks: none of {' '.join(args.tasks)} is a task of the envs suite ({', '.join(t[0] for t in ENV_TASKS)})")
    results = {}
    for repeat in range(args.repeats):
        for env_id, ppo, teacher, teacher_steps in tasks:
            runs = {"ours": ([*ppo, "--env-id", env_id, *NO_EVAL], args.total_timesteps),
                    "sb3": (["benchmarks/sb3_peers.py", "--algo", "ppo", "--env-id", env_id, *NO_EVAL], args.total_timesteps),
                    "random": ([*teacher, "--env-id", env_id, *quick_teacher], 1000),
                    "teacher": ([*teacher, "--env-id", env_id, *quick_teacher], 1000 + (args.teacher_steps or teacher_steps))}
            for kind, (command, steps) in runs.items():
                result = measure(command, replace(args, total_timesteps=steps), scratch, f"{env_id}_{kind}_{repeat}")
                if kind == "random":
                    random_cpu = result["cpu"]
                    continue
                trained = result["cpu"] - random_cpu if kind == "teacher" else result["cpu"]
                results.setdefault((env_id, kind), []).append(1000 * trained / (steps - 1000 if kind == "teacher" else steps))
                print(f"{env_id:<30} {kind:<8} run {repeat + 1}: {results[(env_id, kind)][-1]:.2f} CPU-s per 1k steps", flush=True)
    lines = [f"Suite envs: PPO {args.total_timesteps:,} steps (no evaluation), the teacher as listed, seed {args.seed}, {args.repeats} "
             "repeats, one thread a process, interleaved. CPU seconds per 1,000 env steps (user + system, start-up included); each "
             "ratio is SB3's over ours in the same repeat, the headline their median. MuJoCo's PPO runs at CleanRL's "
             f"ppo_continuous_action settings ({' '.join(CLEANRL_CONTINUOUS)}, observation and reward normalisation; SB3's at "
             "ppo_baseline.py's config, without normalisation). A teacher's CPU a training step: a run of 1,000 random steps "
             "then the listed training steps, less a run of the 1,000 random steps alone, in the same repeat.", "",
             "| task | env alone, CPU us a step | PPO (ours), CPU-s per 1k | SB3 PPO, CPU-s per 1k | SB3 / ours, median (per repeat) "
             "| teacher script | teacher, CPU-s per 1k (steps) |", "|---|---|---|---|---|---|---|"]
    headline, floors = {}, {env_id: env_floor(env_id, args.floor_steps) for env_id in ENV_ALONE}
    own_views = {env_id: [] for env_id in ENV_ALONE if env_id.startswith("MiniGridFlat-")}  # (ours, MiniGrid's gen_obs) a repeat
    for _ in range(args.repeats):
        for env_id, pairs in own_views.items():
            pairs.append((env_floor(env_id, args.floor_steps), env_floor(env_id, args.floor_steps, minigrid_own_view=True)))
    for env_id, ppo, teacher, teacher_steps in tasks:
        ours, sb3, taught = (results[(env_id, kind)] for kind in ("ours", "sb3", "teacher"))
        ratios = [b / a for a, b in zip(ours, sb3)]
        floor = floors[env_id] * 1e6
        headline[env_id] = dict(env_us=floor, ppo_cpu_per_1k=statistics.median(ours), sb3_ratio=statistics.median(ratios),
                                teacher_cpu_per_1k=statistics.median(taught))
        lines.append(f"| {env_id} | {floor:.0f} | {statistics.median(ours):.2f} | {statistics.median(sb3):.2f} | "
                     f"{statistics.median(ratios):.2f}x ({', '.join(f'{x:.2f}' for x in ratios)}) | {teacher[0]} | "
                     f"{statistics.median(taught):.2f} ({args.teacher_steps or teacher_steps:,}) |")
    lines += ["", "The env alone (random actions, resets included), every task of the new suites beside LunarLander. A MiniGridFlat "
              "env computes MiniGrid's view by common.env.minigrid_view (the same observation); beside it, the same env with "
              f"MiniGrid's own gen_obs, the two back to back in each of {args.repeats} repeats, and their ratio a repeat:", "",
              "| env | CPU us a step | env steps per CPU-second | with MiniGrid's own gen_obs, CPU us a step | its time over ours, "
              "median (per repeat) |", "|---|---|---|---|---|"]
    for env_id in ENV_ALONE:
        floor, pairs = floors[env_id], own_views.get(env_id)
        headline.setdefault(env_id, {})["env_us"] = floor * 1e6
        own = "– | –"
        if pairs:
            ratios = [theirs / ours for ours, theirs in pairs]
            headline[env_id]["minigrid_own_view_ratio"] = statistics.median(ratios)
            own = (f"{statistics.median(theirs for _, theirs in pairs) * 1e6:.0f} | {statistics.median(ratios):.2f}x "
                   f"({', '.join(f'{x:.2f}' for x in ratios)})")
        lines.append(f"| {env_id} | {floor * 1e6:.0f} | {1 / floor:,.0f} | {own} |")
    return lines, headline


def within_repeat_ratios(results: dict, label: str, peer_label: str) -> list:
    """SPS of label over SPS of the peer, one ratio per repeat: the two ran back to back, under the same load."""
    return [ours["sps"] / peer["sps"] for ours, peer in zip(results[label], results[peer_label])]


def main(args: Args):
    import statistics

    if args.suite == "td3_floor":
        lines, headline = td3_floor_suite(args)
        return write(lines, args, headline)
    if args.suite in ("seeds", "envs"):
        with tempfile.TemporaryDirectory() as scratch:
            lines, headline = (seeds_suite if args.suite == "seeds" else envs_suite)(args, scratch)
        return write(lines, args, headline)
    entries = SUITES[args.suite]
    results = {label: [] for label, *_ in entries}
    with tempfile.TemporaryDirectory() as scratch:
        for repeat in range(args.repeats):
            for i, (label, command, *seeds) in enumerate(entries):
                result = measure(command, args, scratch, f"{i}_{repeat}", *seeds)
                if seeds:  # a pack's summary has each seed's steps a second
                    result["sps"] *= seeds[0]
                results[label].append(result)
                print(f"{label:<22} run {repeat + 1}: {result['sps']:>6} SPS, peak {result['peak_mb']:.0f} MB", flush=True)
    peer_label = entries[0][0]
    packs = [f"{label}: seeds {args.seed}..{args.seed + seeds[0] - 1}, each {args.total_timesteps:,} steps, its SPS theirs summed"
             for label, _, *seeds in entries if seeds]
    lines = [f"Suite {args.suite}: {args.total_timesteps:,} steps, seed {args.seed}, {args.repeats} run(s) each, one thread a process",
             *(["", *packs] if packs else []),
             "", "Each ratio is taken within one repeat (the scripts ran back to back); the headline is the median of those ratios.", "",
             f"| script | SPS per repeat | ratio to {peer_label}, median of repeats | ratio per repeat | peak memory MB (max) |",
             "|---|---|---|---|---|"]
    headline = {}
    for label, *_ in entries:
        ratios = within_repeat_ratios(results, label, peer_label)
        peak = max(r["peak_mb"] for r in results[label])
        headline[label] = dict(ratio=statistics.median(ratios), against=peer_label, peak_mb=peak)
        lines.append(f"| {label} | {', '.join(str(r['sps']) for r in results[label])} | {statistics.median(ratios):.2f}x "
                     f"| {', '.join(f'{x:.2f}' for x in ratios)} | {peak:.0f} |")
    if args.suite == "ppo":
        prm = statistics.median(within_repeat_ratios(results, "ppo_prm.py (regret, alpha 0)", "ppo_baseline.py"))
        shares = [r["prm_share"] for label in results if label.startswith("ppo_prm.py") for r in results[label]]
        lines += ["", f"PRM's cost: with alpha 0 (same trajectory as the baseline) ppo_prm.py runs at {prm:.1%} of "
                  "ppo_baseline.py's SPS. With alpha 1 the policy, hence the episodes the env simulates, differ too. "
                  f"Timed inside the runs, computing the score took {min(shares):.1%} to {max(shares):.1%} of a ppo_prm.py run's time."]
    if args.suite == "dqn":
        for ours, what in (("train_teacher.py", "with its validation"), ("train_teacher.py, validating once", "validating once")):
            ratios = within_repeat_ratios(results, ours, "SB3 DQN")
            lines += ["", f"train_teacher.py {what}, against SB3 DQN without validation: {statistics.median(ratios):.2f}x "
                      f"(per repeat {', '.join(f'{x:.2f}' for x in ratios)})."]
    write(lines, args, headline)


def write(lines: list, args: Args, headline: dict | None = None):
    """The table to stdout and, with --out, to that markdown file; the headline ratios also to a JSON beside it (README's
    speed block is generated from those)."""
    from common.checkpoint import provenance

    text = "\n".join(lines)
    print("\n" + text)
    if args.out:
        made = provenance()
        write_file(args.out, f"Command: `{args.command}` at `{made['code_version']}` on {made['cpu']}\n\n{text}\n", args.replace)
        write_json(json_path(args), dict(command=args.command, code_version=made["code_version"], cpu=made["cpu"], headline=headline or {}),
                   args.replace, indent=1)


def json_path(args: Args) -> str:
    return os.path.splitext(args.out)[0] + ".json"


def check_args(args: Args):
    check_flags(args, positive=("total_timesteps", "repeats", "teacher_steps", "floor_steps"))
    args.command = command_line("python benchmarks/speed.py", sys.argv[1:])
    if args.out:  # its own table, rewritten by the same command; any other file only with --overwrite, refused before it runs
        args.replace = args.overwrite or regenerates(json_path(args), args.command)
        claim([args.out, json_path(args)], args.replace)


if __name__ == "__main__":
    run_command(main, parse_args(Args), check_args)
