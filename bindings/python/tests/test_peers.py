"""The peers' own test suites: PettingZoo's API tests and Gymnasium's check_env."""

import warnings

import numpy as np
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import api_test, parallel_api_test

from fmsched import Policy
from fmsched.env import GymEnv, aec_env, parallel_env


def test_pettingzoo_aec_api(short_line, case_study):
    # The short line ends within the test's cycles (termination is tested);
    # the case study runs 1000 cycles of a real shift.
    api_test(aec_env(short_line), num_cycles=1000)
    api_test(aec_env(case_study, layout="extended"), num_cycles=300)


def test_pettingzoo_parallel_api(short_line):
    parallel_api_test(parallel_env(short_line), num_cycles=1000)


def test_gymnasium_check_env(short_line):
    with warnings.catch_warnings():
        # check_env notes that an unbounded Box has no finite bounds; the
        # observation layouts are scaled to about [-1, 1] but not clipped.
        warnings.simplefilter("ignore")
        check_env(GymEnv(short_line))
    check_env(GymEnv(short_line, layout="paper"), skip_render_check=False)


def test_seeds_follow_the_cli(short_line):
    env = aec_env(short_line)
    env.reset(seed=10)
    assert env.sim.seed == 10
    env.reset()
    assert env.sim.seed == 11
    fresh = aec_env(short_line)
    fresh.reset()
    assert fresh.sim.seed == 1
    gym = GymEnv(short_line)
    gym.reset(seed=5)
    gym.reset()
    assert gym.sim.seed == 6


def test_aec_rewards_are_eq6_and_shared(short_line):
    env = aec_env(short_line)
    env.reset(seed=3)
    p = Policy.rule("fcfs-backlog")
    p.reset(3)
    got = {a: 0.0 for a in env.possible_agents}
    for agent in env.agent_iter():
        obs, reward, term, trunc, info = env.last()
        got[agent] += reward
        if term or trunc:
            env.step(None)
            continue
        env.step(p.decide(env.sim, env.robot_index(agent)))
    total = env.sim.metrics(bound=False)["reward"]
    for a in env.possible_agents:
        assert abs(got[a] - total) <= 1e-9 * max(1.0, abs(total))


def test_parallel_episode_ends_and_rewards(short_line):
    env = parallel_env(short_line)
    obs, infos = env.reset(seed=2)
    total = 0.0
    steps = 0
    while env.agents:
        actions = {a: int(np.flatnonzero(obs[a]["action_mask"])[0]) for a in env.agents}
        obs, rew, term, trunc, infos = env.step(actions)
        total += rew["R1"]
        assert rew["R1"] == rew["R2"]
        steps += 1
    assert all(term.values())
    assert abs(total - env.sim.metrics(bound=False)["reward"]) < 1e-9 * max(1, abs(total))
    assert steps == env.sim.epoch or steps <= env.sim.epoch
