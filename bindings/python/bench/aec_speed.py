"""Decisions per second through the PettingZoo AEC API against the same loop
in Rust (fmsched.agent_loop_rust), on the paper's case study under
fcfs-backlog. Build the wheel in release first (`pip install ./bindings/python`).

    python bindings/python/bench/aec_speed.py [EPISODES]

Each loop, per decision: the robot's observation (team layout) and mask, the
rule's decision, the assignment; per epoch: advance. Prints decisions/s for
the AEC environment, for the same loop on fmsched.Sim directly, and in Rust.
"""

import pathlib
import sys
import time

import fmsched
from fmsched.env import aec_env

LINE = pathlib.Path(__file__).resolve().parents[3] / "examples" / "lines" / "paper-case-study.yaml"


def aec(line, policy, episodes, seed):
    env = aec_env(line)
    n = 0
    t0 = time.perf_counter()
    for e in range(episodes):
        env.reset(seed=seed + e)
        policy.reset(seed + e)
        sim = env.unwrapped.sim
        for agent in env.agent_iter():
            obs, reward, term, trunc, info = env.last()
            if term or trunc:
                env.step(None)
                continue
            env.step(policy.decide(sim, env.unwrapped.robot_index(agent)))
            n += 1
    return n, time.perf_counter() - t0


def sim_loop(line, policy, episodes, seed):
    sim = fmsched.Sim(line, seed)
    n = 0
    t0 = time.perf_counter()
    for e in range(episodes):
        sim.reset(seed + e)
        policy.reset(seed + e)
        while not sim.done:
            for r in sim.pending:
                sim.observe(r, "team")
                sim.action_mask(r)
                sim.act(r, policy.decide(sim, r))
                n += 1
            sim.advance()
    return n, time.perf_counter() - t0


def main():
    episodes = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    line = fmsched.Line.from_file(LINE)
    policy = fmsched.Policy.rule("fcfs-backlog")
    rows = []
    for name, f in [
        ("PettingZoo AEC (fmsched.env.aec_env)", aec),
        ("Python loop on fmsched.Sim", sim_loop),
        ("Rust (fmsched.agent_loop_rust)", lambda l, p, e, s: fmsched.agent_loop_rust(l, p, e, s)),
    ]:
        f(line, policy, 1, 1)  # warm-up
        n, dt = f(line, policy, episodes, 1)
        rows.append((name, n, dt))
    rust = rows[-1][1] / rows[-1][2]
    print(f"{episodes} shifts of {line.name} under fcfs-backlog")
    for name, n, dt in rows:
        rate = n / dt
        print(f"{name:<40} {n:>8} decisions {dt:7.3f} s {rate:>12,.0f} decisions/s"
              f"  ({rust / rate:5.1f}x the Rust loop's time)")


if __name__ == "__main__":
    main()
