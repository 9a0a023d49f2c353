"""Several seeds in one process (--seeds): each seed an independent run, bit for bit a solo run with one seed, and a pack
that stops, fails and resumes as the issue of packs asks."""

import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from common.metrics import read_episodes
from common.networks import FlatAdam, mlp
from common.seeds import SeedPack
from experiments import launch, suites
from tests.helpers import ROOT, continuous_scripts, ppo_scripts, run_script

# The last commit before --seeds existed: one seed must still be its run, bit for bit.
BEFORE_PACKS = "ffeec41"
# The last commit whose packs evaluated seed after seed: a pack's eval.csv must still be what that wrote, byte for byte.
BEFORE_PACK_EVALUATION = "a30aec4"
SHORT = ["--total-timesteps", "1024", "--num-steps", "512", "--update-epochs", "2", "--eval-interval", "512", "--eval-episodes", "2",
         "--progress-interval", "1e9"]
# What today's flags must say for a run to be the one the code before packs made (later changes of defaults, undone)
AS_BEFORE = {script: ["--no-norm-obs", "--no-norm-reward"] for script in continuous_scripts()}


def old_tree(tmp_path_factory, commit=BEFORE_PACKS):
    """The repo at commit, extracted with git archive; None where git or that commit is not at hand."""
    target = tmp_path_factory.mktemp(f"at_{commit}")
    try:
        archive = subprocess.run(["git", "archive", commit], cwd=ROOT, capture_output=True, timeout=60, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(target)], input=archive, check=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return None
    return target


@pytest.fixture(scope="module")
def before(tmp_path_factory):
    return old_tree(tmp_path_factory)


@pytest.mark.slow
@pytest.mark.parametrize("script", ppo_scripts() + continuous_scripts())
def test_one_seed_is_bit_for_bit_the_run_the_code_before_packs_made(script, before, tmp_path):
    if before is None:
        pytest.skip(f"needs git and commit {BEFORE_PACKS} (a clone with its history)")
    if not (before / script).exists():
        pytest.skip(f"{script} did not exist before packs")
    old = subprocess.run([sys.executable, script, "--seed", "3", *SHORT, "--runs-dir", str(tmp_path), "--run-name", "before"],
                         cwd=before, capture_output=True, text=True, timeout=300)
    assert old.returncode == 0, old.stderr
    new = run_script(script, "--seed", "3", *SHORT, *AS_BEFORE.get(script, []), "--runs-dir", str(tmp_path), "--run-name", "now")
    assert new.returncode == 0, new.stderr
    assert (tmp_path / "now" / "episodes.csv").read_bytes() == (tmp_path / "before" / "episodes.csv").read_bytes()


@pytest.mark.slow
@pytest.mark.parametrize("script", ["ppo_baseline.py", "ppo_prm.py", "ppo_jsrl.py", "ppo_continuous.py"])
def test_a_packed_seed_starts_as_its_solo_run(script, tmp_path):
    """Same initial weights and RNG streams: the first rollout of seed 4 in a pack is its solo run's (after the first update a
    pack may round otherwise: its batched matrix products are other kernels)."""
    extra = ["--guide-steps", "40"] if script == "ppo_jsrl.py" else []
    pack = run_script(script, "--seeds", "3", "4", *SHORT, *extra, "--runs-dir", str(tmp_path), "--run-name", "pack{seed}")
    solo = run_script(script, "--seed", "4", *SHORT, *extra, "--runs-dir", str(tmp_path), "--run-name", "solo4")
    assert pack.returncode == 0 and solo.returncode == 0, pack.stderr + solo.stderr
    packed, alone = read_episodes(tmp_path / "pack4"), read_episodes(tmp_path / "solo4")
    first = alone["global_step"] <= 512
    assert first.sum() > 0 and np.array_equal(packed["return"][: first.sum()], alone["return"][first])
    assert (tmp_path / "pack3" / "summary.json").exists() and (tmp_path / "pack4" / "summary.json").exists()


@pytest.mark.slow
@pytest.mark.parametrize("script", ["ppo_baseline.py", "ppo_continuous.py", "ppo_jsrl.py"])
def test_a_packs_evaluations_step_together_and_write_what_seed_after_seed_wrote(script, tmp_path_factory, tmp_path):
    """Evaluation has envs and an RNG of its own, so a pack trains alike either way: its eval.csv files, every evaluation of
    every seed (JSRL's seeds stop at budgets of their own), are byte for byte the code's before they stepped together."""
    old = old_tree(tmp_path_factory, BEFORE_PACK_EVALUATION)
    if old is None:
        pytest.skip(f"needs git and commit {BEFORE_PACK_EVALUATION} (a clone with its history)")
    # the combined policy's evaluations spend each seed's budget apart: seed 3 stops a rollout before 4 and 5
    jsrl = ["--guide-steps", "40", "--total-timesteps", "2450", "--jsrl-eval-interval", "512", "--jsrl-eval-episodes", "2"]
    flags = ["--seeds", "3", "4", "5", *SHORT, "--eval-episodes", "3", *(jsrl if script == "ppo_jsrl.py" else [])]
    before = subprocess.run([sys.executable, script, *flags, "--runs-dir", str(tmp_path), "--run-name", "before{seed}"], cwd=old,
                            capture_output=True, text=True, timeout=300)
    now = run_script(script, *flags, "--runs-dir", str(tmp_path), "--run-name", "now{seed}")
    assert before.returncode == 0 and now.returncode == 0, before.stderr + now.stderr
    last_steps = set()
    for seed in (3, 4, 5):
        rows, old_rows = ((tmp_path / f"{name}{seed}" / "eval.csv").read_text().splitlines() for name in ("now", "before"))
        last_steps.add(rows[-1].split(",")[0])
        if script == "ppo_jsrl.py":  # its curriculum now evaluates each seed on start states of its own, not on the ones all seeds
            # shared before: they cost otherwise, so a seed may stop elsewhere; the evaluations both made are alike
            both = {row.split(",")[0] for row in rows} & {row.split(",")[0] for row in old_rows}
            rows, old_rows = ([row for row in r if row.split(",")[0] in both] for r in (rows, old_rows))
        assert len(rows) > 1 + 2 * 3 and rows == old_rows
    assert len(last_steps) == (2 if script == "ppo_jsrl.py" else 1)


@pytest.mark.slow
def test_a_pack_and_solo_runs_agree_in_distribution_on_a_short_task(tmp_path):
    """CartPole learns within 16k steps: six seeds as one pack and as six processes end at returns no test tells apart."""
    from scipy import stats

    flags = ["--env-id", "CartPole-v1", "--total-timesteps", "16384", "--num-steps", "512", "--eval-interval", "0",
             "--progress-interval", "1e9"]
    seeds = [str(s) for s in range(1, 7)]
    assert run_script("ppo_baseline.py", "--seeds", *seeds, *flags, "--runs-dir", str(tmp_path), "--run-name", "pack{seed}").returncode == 0
    for seed in seeds:
        solo = run_script("ppo_baseline.py", "--seed", seed, *flags, "--runs-dir", str(tmp_path), "--run-name", f"solo{seed}")
        assert solo.returncode == 0
    final = {kind: np.array([read_episodes(tmp_path / f"{kind}{s}")["return"][-20:].mean() for s in seeds]) for kind in ("pack", "solo")}
    assert final["solo"].mean() > 60  # it learned: the comparison means something
    assert stats.mannwhitneyu(final["pack"], final["solo"]).pvalue > 0.05
    assert abs(final["pack"].mean() - final["solo"].mean()) < 0.25 * final["solo"].mean()


@pytest.mark.parametrize("env_id", ["LunarLander-v3", "LunarLanderContinuous-v3"])
def test_students_evaluated_together_write_what_each_writes_alone(env_id, tmp_path):
    """evaluate_students over three students (each its own policy, log std and normalisation) writes each one's eval.csv as
    its evaluation alone does, and leaves its RNG where alone; a student not due is left out."""
    from common.evaluate import StudentEvaluator, evaluate_students
    from common.networks import NumpyMLP

    class Quiet:
        def add_scalar(self, *_):
            pass

    continuous = env_id.endswith("Continuous-v3")
    torch.manual_seed(0)
    policies = [NumpyMLP(mlp(8, [16], 2 if continuous else 4, out_gain=1.0)) for _ in range(3)]
    log_stds = [np.full(2, -1.0 + 0.5 * k, np.float32) for k in range(3)] if continuous else None
    normalizes = [lambda obs, k=k: (obs * (1 + k)).astype(np.float32) for k in range(3)]
    made = {}
    for kind in ("pack", "alone"):
        made[kind] = [StudentEvaluator(env_id, str(tmp_path / f"{kind}{k}"), Quiet(), 512, 3, seed=k)
                      for k in range(3) if not os.makedirs(tmp_path / f"{kind}{k}")]
    for step, final in ((512, False), (700, [False, True, False]), (1024, True)):  # at 700 only student 1 (its end)
        evaluate_students(made["pack"], policies, step, final, log_stds, normalizes)
        for k, evaluator in enumerate(made["alone"]):
            evaluate_students([evaluator], [policies[k]], step, final if isinstance(final, bool) else final[k],
                              log_stds and [log_stds[k]], [normalizes[k]])
    for pack, alone in zip(made["pack"], made["alone"]):
        pack.close()
        alone.close()
        assert pack.rng.random() == alone.rng.random()
    for k in range(3):
        rows = (tmp_path / f"pack{k}" / "eval.csv").read_text()
        assert rows == (tmp_path / f"alone{k}" / "eval.csv").read_text() and rows.count("\n") == 1 + 6 * (3 if k == 1 else 2)


@pytest.mark.parametrize("script", ["ppo_baseline", "ppo_continuous"])
def test_one_collect_rollout_over_a_pack_is_each_seeds_own(script):
    """PackEnvs, PackRNG and pack_policy: every field of each seed's rollout, and its episodes, as its own collect_rollout
    makes them (its envs, normalisation, RNG stream and actor), bit for bit."""
    import importlib

    from common.env import NormalizeObservation, SameStepEnvs
    from common.networks import NumpyMLP
    from common.seeds import PackEnvs, PackRNG, pack_policy

    module = importlib.import_module(script)
    continuous = script == "ppo_continuous"
    env_id = "LunarLanderContinuous-v3" if continuous else "LunarLander-v3"
    torch.manual_seed(0)
    actors = [mlp(8, [64, 64], 2 if continuous else 4, out_gain=1.0) for _ in range(3)]
    pack = SeedPack(actors)
    stds = [np.full(2, 0.3 * (k + 1), np.float32) for k in range(3)]
    rollouts, next_obs = {}, {}
    for kind in ("pack", "own"):
        envs = [NormalizeObservation(SameStepEnvs(env_id, 2, continuous=continuous)) for _ in range(3)]
        obs = [e.reset(seed=10 * k) for k, e in enumerate(envs)]
        rngs = [np.random.default_rng(k) for k in range(3)]
        if kind == "pack":
            pack_envs, policy = PackEnvs(envs), pack_policy(pack.stacked, 3)
            std = (np.concatenate([np.broadcast_to(x, (2, 2)) for x in stds]),) if continuous else ()
            made = module.collect_rollout(pack_envs, policy, *std, PackRNG(rngs, 2), np.concatenate(obs), 300)
            rollouts[kind], next_obs[kind] = zip(*pack_envs.split(*made))
        else:
            made = [module.collect_rollout(e, NumpyMLP(a), *((stds[k],) if continuous else ()), rngs[k], obs[k], 300)
                    for k, (e, a) in enumerate(zip(envs, actors))]
            rollouts[kind], next_obs[kind] = zip(*made)
    for pack_rollout, own, pack_next, own_next in zip(rollouts["pack"], rollouts["own"], next_obs["pack"], next_obs["own"]):
        assert own["episodes"] and pack_rollout["episodes"] == own["episodes"] and np.array_equal(pack_next, own_next)
        for key, value in own.items():
            if key != "episodes":
                assert pack_rollout[key].flags.c_contiguous and np.array_equal(pack_rollout[key], value), key
    assert len({len(own["episodes"]) for own in rollouts["own"]}) > 1  # the seeds' episodes end apart


def test_stacked_network_computes_each_seeds_own_function_and_gradient():
    torch.manual_seed(0)
    nets = [mlp(3, [5, 5], 2, out_gain=1.0) for _ in range(3)]
    copies = [mlp(3, [5, 5], 2, out_gain=1.0) for _ in range(3)]
    for net, copy in zip(nets, copies):
        copy.load_state_dict(net.state_dict())
    pack = SeedPack(nets)
    x = torch.randn(3, 7, 3)
    out = pack.stacked(x)
    out.square().mean((1, 2)).sum().backward()
    for s, copy in enumerate(copies):
        torch.testing.assert_close(out[s], copy(x[s]))
        copy(x[s]).square().mean().backward()
        grad = torch.cat([p.grad.reshape(-1) for p in copy.parameters()])
        torch.testing.assert_close(pack.grad[s], grad)
        torch.testing.assert_close(pack.flat[s], torch.cat([p.detach().reshape(-1) for p in nets[s].parameters()]))


def test_each_seed_has_its_own_adam_and_its_own_clipping():
    torch.manual_seed(0)
    nets = [mlp(3, [4], 2, out_gain=1.0) for _ in range(2)]
    refs = [mlp(3, [4], 2, out_gain=1.0) for _ in range(2)]
    for net, ref in zip(nets, refs):
        ref.load_state_dict(net.state_dict())
    pack = SeedPack(nets)
    optimizer = FlatAdam(pack, lr=1e-2, eps=1e-5)
    torch_adams = [torch.optim.Adam(ref.parameters(), lr=1e-2, eps=1e-5) for ref in refs]
    x = torch.randn(2, 6, 3)
    for step in range(3):
        optimizer.zero_grad()
        (pack.stacked(x) * torch.tensor([1.0, 100.0])[:, None, None]).sum((1, 2)).sum().backward()  # seed 1's gradient is long
        norms = optimizer.clip_grad_norm(0.5)
        seeds = None if step < 2 else [0]  # the last step moves seed 0 only: seed 1's weights and Adam stay as they were
        optimizer.step(seeds)
        for s, (ref, adam) in enumerate(zip(refs, torch_adams)):
            if seeds is not None and s not in seeds:
                continue
            adam.zero_grad()
            (ref(x[s]) * [1.0, 100.0][s]).sum().backward()
            assert torch.nn.utils.clip_grad_norm_(ref.parameters(), 0.5).item() == pytest.approx(norms[s], rel=1e-5)
            adam.step()
    for s, ref in enumerate(refs):
        torch.testing.assert_close(pack.flat[s], torch.cat([p.detach().reshape(-1) for p in ref.parameters()]))
    assert [c.item() for c in optimizer.steps] == [3, 2]


def test_unequal_batches_give_every_seed_each_of_its_minibatches_once_in_order():
    """JSRL leaves the guide's steps out, so its seeds' batches differ in length: each seed's minibatches are still its own
    slices, in order, each stepped once; a seed stopped early (--target-kl) is not stepped at all."""
    from collections import namedtuple

    Mini = namedtuple("Mini", "x")
    pack = SeedPack([mlp(1, [2], 1, out_gain=1.0) for _ in range(3)])
    lengths = [130, 64, 10]
    batches = [Mini(torch.arange(n, dtype=torch.float32)[:, None] + 1000 * s) for s, n in enumerate(lengths)]
    seen = {0: [], 1: [], 2: []}
    for step in pack.minibatches(batches, 64):
        for seed, row in zip(step.seeds, step.rows):
            x = step.batch.x if row is None else step.batch.x[row]
            seen[seed].append(x[:, 0].tolist())
    for s, n in enumerate(lengths):
        expected = (torch.arange(n, dtype=torch.float32) + 1000 * s).split(64)
        assert seen[s] == [chunk.tolist() for chunk in expected]
    stopped = [step.seeds for step in pack.minibatches(batches, 64, active=[0, 2])]
    assert all(1 not in seeds for seeds in stopped) and stopped


@pytest.mark.slow
def test_seeds_are_refused_in_one_line_when_empty_duplicated_or_not_numbers(tmp_path):
    for flags, message in ((["--seeds"], "--seeds needs at least one seed"), (["--seeds", "1", "1"], "--seeds must be distinct"),
                           (["--seeds", "1", "x"], "--seeds"), (["--seeds", "1", "2", "--run-name", "mine"], "must hold {seed}")):
        result = run_script("ppo_baseline.py", *flags, "--runs-dir", str(tmp_path / "runs"))
        assert result.returncode == 2 and result.stderr.startswith("error:") and result.stderr.count("\n") == 1, result.stderr
        assert message in result.stderr
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_a_non_finite_seed_stops_the_pack_named_in_one_line(tmp_path):
    from tests.helpers import tiny_teacher

    tiny_teacher(tmp_path / "teacher.pt")
    result = run_script("ppo_prm.py", "--seeds", "1", "2", "--alpha", "1e308", "--teacher", str(tmp_path / "teacher.pt"), *SHORT,
                        "--runs-dir", str(tmp_path), "--run-name", "pack{seed}")
    assert result.returncode == 1 and result.stderr.count("\n") == 1, result.stderr
    assert "non-finite shaped reward at step 0 (seed 1); every seed of this process is stopped" in result.stderr
    for seed in (1, 2):
        assert (tmp_path / f"pack{seed}" / "episodes.csv").exists() and not (tmp_path / f"pack{seed}" / "summary.json").exists()


@pytest.mark.slow
@pytest.mark.parametrize("stop", ["SIGINT", "SIGTERM"])
def test_one_signal_stops_every_seed_and_each_keeps_its_files(tmp_path, stop):
    proc = subprocess.Popen([sys.executable, "ppo_baseline.py", "--seeds", "1", "2", "--total-timesteps", "10000000", "--num-steps", "256",
                             "--progress-interval", "1e9", "--runs-dir", str(tmp_path), "--run-name", "pack{seed}"], cwd=ROOT,
                            stderr=subprocess.PIPE, text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not all((tmp_path / f"pack{s}" / "updates.csv").exists()
                                                 and (tmp_path / f"pack{s}" / "updates.csv").stat().st_size > 200 for s in (1, 2)):
            time.sleep(0.2)
        proc.send_signal(getattr(signal, stop))
        _, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130 and "stopped" in stderr and "Traceback" not in stderr, stderr
    for seed in (1, 2):
        assert len(read_episodes(tmp_path / f"pack{seed}")["return"]) > 0 and not (tmp_path / f"pack{seed}" / "summary.json").exists()


def test_the_grid_packs_the_seeds_of_one_command_and_nothing_else():
    args = type("A", (), {})()
    runs = [suites.Run("ppo", seed, f"ppo__seed{seed}", ["ppo_baseline.py", "--seed", str(seed), "--x", "1"]) for seed in (1, 2, 3)]
    runs += [suites.Run("prm", 1, "prm__seed1", ["ppo_prm.py", "--seed", "1"]),
             suites.Run("sb3-ppo", 1, "sb3-ppo__seed1", ["benchmarks/sb3_peers.py", "--seed", "1"])]
    jobs = launch.plan_jobs(runs, 2)
    assert [[r.name for r in job.runs] for job in jobs] == [["ppo__seed1", "ppo__seed2"], ["ppo__seed3"], ["prm__seed1"],
                                                            ["sb3-ppo__seed1"]]
    assert jobs[0].command() == ["ppo_baseline.py", "--seeds", "1", "2", "--x", "1"] and jobs[0].run_name() == "ppo__seed{seed}"
    assert jobs[1].command() == runs[2].command and jobs[1].run_name() == "ppo__seed3"
    del args


@pytest.mark.slow
def test_a_packed_grid_resumes_per_seed(tmp_path):
    flags = ["--methods", "ppo", "--seeds", "1", "2", "3", "--total-timesteps", "1024", "--workers", "2", "--seeds-per-process", "3",
             "--bootstrap-resamples", "100", "--runs-dir", str(tmp_path / "runs"), "--out-dir", str(tmp_path / "out")]
    first = run_script("reproduce.py", *flags)
    assert first.returncode == 0, first.stderr
    summary = read_summary = (tmp_path / "runs" / "LunarLander-v3__ppo__1k__seed1" / "summary.json").read_text()
    assert '"seeds_in_process": 3' in read_summary
    shutil.rmtree(tmp_path / "runs" / "LunarLander-v3__ppo__1k__seed2")
    second = run_script("reproduce.py", *flags)
    assert second.returncode == 0 and "2 of 3 runs already finished; running 1" in second.stdout, second.stderr
    assert (tmp_path / "runs" / "LunarLander-v3__ppo__1k__seed1" / "summary.json").read_text() == summary  # not rerun
    assert '"seeds_in_process": 1' in (tmp_path / "runs" / "LunarLander-v3__ppo__1k__seed2" / "summary.json").read_text()
    assert os.path.exists(tmp_path / "runs" / "LunarLander-v3__ppo__1k__seed3" / "log.txt")
