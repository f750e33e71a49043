"""Results through the Python APIs equal the CLI's, seed for seed."""

import csv
import json
import os
import subprocess

import pytest

import fmsched
from fmsched import Policy
from fmsched.env import GymEnv, aec_env

from conftest import CASE_STUDY, cli_binary

EPISODES = 6
SEED = 1


def aec_satisfactions(line, policy, episodes, seed):
    """Satisfaction per episode, running `policy` per agent through the AEC API."""
    env = aec_env(line)
    out = []
    for e in range(episodes):
        if e == 0:
            env.reset(seed=seed)
        else:
            env.reset()  # the next seed, as the CLI's episode e
        policy.reset(env.sim.seed)
        for agent in env.agent_iter():
            obs, reward, term, trunc, info = env.last()
            if term or trunc:
                env.step(None)
                continue
            env.step(policy.decide(env.sim, env.robot_index(agent)))
        out.append(env.sim.metrics(bound=False)["satisfaction"])
    return out


def gym_satisfactions(line, policy, episodes, seed):
    env = GymEnv(line, infeasible="error")
    out = []
    for e in range(episodes):
        env.reset(seed=seed + e)
        policy.reset(seed + e)
        done = False
        while not done:
            a = policy.decide(env.sim, env.robot)
            _, _, done, _, _ = env.step(a)
        out.append(env.sim.metrics(bound=False)["satisfaction"])
    return out


def cli_run(spec, episodes, seed, tmp_path):
    exe = cli_binary()
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("no fmsched binary (set FMSCHED_BIN or run cargo test first)")
        pytest.skip("no fmsched binary; build it with cargo build or set FMSCHED_BIN")
    csv_path = tmp_path / f"{os.path.basename(spec)}.csv"
    res = subprocess.run(
        [str(exe), "simulate", str(CASE_STUDY), "--policy", spec, "-n", str(episodes),
         "--seed", str(seed), "--json", "--no-progress", "--episodes-csv", str(csv_path)],
        capture_output=True, text=True, check=True,
    )
    summary = json.loads(res.stdout)
    with open(csv_path) as f:
        rows = list(csv.DictReader(f))
    return summary, [float(r["satisfaction"]) for r in rows], [int(r["seed"]) for r in rows]


@pytest.mark.parametrize("which", ["fcfs-backlog", "nearest", "trained"])
def test_aec_and_gym_equal_cli(case_study, policy_path, tmp_path, which):
    spec = str(policy_path) if which == "trained" else which
    policy = Policy.load(policy_path) if which == "trained" else Policy.rule(which)
    summary, per_episode, seeds = cli_run(spec, EPISODES, SEED, tmp_path)
    assert seeds == list(range(SEED, SEED + EPISODES))
    # Per episode, bit for bit (the CSV prints shortest round-trip floats).
    assert aec_satisfactions(case_study, policy, EPISODES, SEED) == per_episode
    assert gym_satisfactions(case_study, policy, EPISODES, SEED) == per_episode
    # The library's batch runner (what the CLI calls) gives the CLI's summary.
    lib = fmsched.simulate(case_study, policy, episodes=EPISODES, seed=SEED)
    assert lib["satisfaction"] == summary["satisfaction"]
    assert lib["produced"] == summary["produced"]
    assert lib["reward"] == summary["reward"]


def test_example_prints_the_cli_satisfaction(tmp_path):
    """examples/python/pettingzoo_policies.py prints what `fmsched simulate` does."""
    import re
    import sys

    from conftest import POLICY, REPO

    episodes = 3
    res = subprocess.run(
        [sys.executable, str(REPO / "examples" / "python" / "pettingzoo_policies.py"),
         str(episodes), "1"],
        capture_output=True, text=True, check=True,
    )
    printed = [float(x) for x in re.findall(r"satisfaction (\d\.\d+)", res.stdout)]
    assert len(printed) == 2
    for spec, got in zip(["fcfs-backlog", str(POLICY)], printed):
        summary, _, _ = cli_run(spec, episodes, 1, tmp_path)
        assert got == round(summary["satisfaction"], 4)
