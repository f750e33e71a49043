"""Memory does not grow over 10,000 episodes."""

import gc

import numpy as np

import fmsched
from fmsched import Line, Policy, Sim
from fmsched.env import GymEnv, aec_env

from conftest import with_horizon

EPISODES = 10_000
# A leak of one simulator, one observation array or one policy scratch per
# episode would grow by tens of megabytes over 10,000 episodes.
TOLERANCE = 8 << 20


def rss() -> int:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    import os

    return pages * os.sysconf("SC_PAGE_SIZE")


def test_no_growth_over_10000_aec_episodes():
    line = Line.from_yaml(with_horizon(0.05), "tiny")
    env = aec_env(line)
    policy = Policy.rule("fcfs-backlog")

    def episodes(n, seed):
        env.reset(seed=seed)
        steps = 0
        for e in range(n):
            if e:
                env.reset()
            policy.reset(env.sim.seed)
            for agent in env.agent_iter():
                obs, reward, term, trunc, info = env.last()
                if term or trunc:
                    env.step(None)
                    continue
                env.step(policy.decide(env.sim, env.robot_index(agent)))
                steps += 1
            env.sim.metrics(bound=False)
        return steps

    episodes(1000, 1)  # warm-up: allocator pools, caches
    gc.collect()
    before = rss()
    steps = episodes(EPISODES, 5000)
    gc.collect()
    grown = rss() - before
    assert steps > 5 * EPISODES  # real episodes, with decisions
    assert grown < TOLERANCE, f"RSS grew by {grown / 2**20:.1f} MiB over {EPISODES} episodes"


def test_no_growth_creating_and_dropping_objects(case_study, policy_path):
    tiny = with_horizon(0.05)

    def churn(n):
        for i in range(n):
            line = Line.from_yaml(tiny, "tiny")
            sim = Sim(line, i)
            sim.observe(0, out=None)
            sim.plant_state()
            p = Policy.load(policy_path) if i % 10 == 0 else Policy.rule("nearest")
            p.decide_epoch(sim)
            GymEnv(line).reset(seed=i)
            try:
                Line.from_yaml("horizon_h: [", "bad")
            except fmsched.LineError:
                pass
            try:
                sim.act(0, 10_000)
            except fmsched.ArgumentError:
                pass

    churn(500)
    gc.collect()
    before = rss()
    churn(EPISODES)
    gc.collect()
    grown = rss() - before
    assert grown < TOLERANCE, f"RSS grew by {grown / 2**20:.1f} MiB over {EPISODES} rounds"
