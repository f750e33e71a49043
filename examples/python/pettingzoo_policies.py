"""Run a dispatching rule and the shipped trained policy through the PettingZoo
AEC API and print their satisfaction, which equals `fmsched simulate`'s:

    pip install ./bindings/python pettingzoo gymnasium
    python examples/python/pettingzoo_policies.py [EPISODES] [SEED]
    fmsched simulate examples/lines/paper-case-study.yaml -p fcfs-backlog -n 20 --seed 1
    fmsched simulate examples/lines/paper-case-study.yaml \
        -p examples/policies/paper-case-study.safetensors -n 20 --seed 1

Episode e of the run has seed SEED + e, as in the CLI (`reset(seed=SEED)`, then
`reset()` for each next episode).
"""

import pathlib
import statistics
import sys

import fmsched
from fmsched.env import aec_env

ROOT = pathlib.Path(__file__).resolve().parents[2]
LINE = ROOT / "examples" / "lines" / "paper-case-study.yaml"
POLICY = ROOT / "examples" / "policies" / "paper-case-study.safetensors"


def run(env, policy, episodes, seed):
    """Mean satisfaction of `policy` over `episodes` AEC episodes from `seed`."""
    satisfaction = []
    for e in range(episodes):
        env.reset(seed=seed) if e == 0 else env.reset()
        policy.reset(env.unwrapped.sim.seed)
        for agent in env.agent_iter():
            observation, reward, terminated, truncated, info = env.last()
            if terminated or truncated:
                env.step(None)
                continue
            # The policy reads the simulator behind the environment (a rule
            # needs more than the observation); the agent's mask allows it.
            robot = env.unwrapped.robot_index(agent)
            action = policy.decide(env.unwrapped.sim, robot)
            assert observation["action_mask"][action] == 1
            env.step(action)
        satisfaction.append(env.unwrapped.sim.metrics(bound=False)["satisfaction"])
    return statistics.fmean(satisfaction)


def main():
    episodes = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    seed = int(sys.argv[2]) if len(sys.argv) > 2 else 1
    line = fmsched.Line.from_file(LINE)
    env = aec_env(line)
    for name, policy in [
        ("fcfs-backlog", fmsched.Policy.rule("fcfs-backlog")),
        (POLICY.name, fmsched.Policy.load(POLICY)),
    ]:
        mean = run(env, policy, episodes, seed)
        print(f"{name:<32} satisfaction {mean:.4f} over {episodes} episodes from seed {seed}")


if __name__ == "__main__":
    main()
