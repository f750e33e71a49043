"""Bad input raises a Python exception naming what is wrong; nothing crashes."""

import pathlib

import numpy as np
import pytest

import fmsched
from fmsched import Line, Policy, Sim
from fmsched.env import GymEnv, aec_env, parallel_env

from conftest import with_horizon


def test_bad_yaml_names_the_field():
    with pytest.raises(fmsched.LineError) as e:
        Line.from_yaml("name: x\nhorizon_h: [", "bad.yaml")
    assert "bad.yaml" in str(e.value)
    bad = with_horizon(8).replace("processing_s: 60", "processing_s: -60")
    with pytest.raises(fmsched.LineError) as e:
        Line.from_yaml(bad, "neg.yaml")
    assert "machines[0].processing_s" in str(e.value)
    assert any(path == "machines[0].processing_s" for path, _ in e.value.issues)
    assert isinstance(e.value, ValueError)
    with pytest.raises(fmsched.LineError, match="unknown|field"):
        Line.from_yaml(with_horizon(8) + "bogus_key: 1\n")


def test_missing_files(tmp_path):
    with pytest.raises(FileNotFoundError):
        Line.from_file(tmp_path / "nope.yaml")
    with pytest.raises(FileNotFoundError):
        Sim(str(tmp_path / "nope.yaml"))
    with pytest.raises(FileNotFoundError):
        Policy.load(tmp_path / "nope.safetensors")
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"\x00" * 100)
    with pytest.raises(fmsched.PolicyError):
        Policy.load(garbage)
    with pytest.raises(fmsched.ArgumentError):
        Sim(42)


def test_sim_arguments(case_study):
    sim = Sim(case_study, 1)
    with pytest.raises(IndexError):
        sim.observe(2)
    with pytest.raises(fmsched.ArgumentError, match="layout"):
        sim.observe(0, "nope")
    with pytest.raises(fmsched.ArgumentError, match="out"):
        sim.observe(0, out=np.zeros(3, dtype=np.float32))
    with pytest.raises(TypeError):
        sim.observe(0, out=np.zeros(case_study.obs_len(), dtype=np.float64))
    with pytest.raises(fmsched.ArgumentError, match="out"):
        sim.observe(0, out=np.zeros((70, 2), dtype=np.float32)[:, 0])
    with pytest.raises(OverflowError):
        Sim(case_study, -1)
    with pytest.raises(OverflowError):
        sim.act(-1, 0)
    with pytest.raises(fmsched.ArgumentError, match="action"):
        sim.act(0, 999)
    with pytest.raises(fmsched.ArgumentError, match="robot"):
        sim.act(7, 0)
    masked = [a for a, ok in enumerate(sim.action_mask(0)) if not ok]
    with pytest.raises(fmsched.InfeasibleActionError):
        sim.act(0, masked[0])
    with pytest.raises(IndexError):
        sim.machine_status(9)
    with pytest.raises(IndexError):
        case_study.decode_action(10_000)
    sim.run(Policy.rule("fcfs-backlog"))
    with pytest.raises(fmsched.InfeasibleActionError, match="ended"):
        sim.act(0, case_study.n_actions - 1)
    assert sim.advance()[2] is True


def test_policy_arguments(case_study, policy_path, tmp_path):
    with pytest.raises(fmsched.ArgumentError, match="known rules"):
        Policy.rule("nope")
    with pytest.raises(fmsched.ArgumentError, match="line"):
        Policy.rule("rollout")
    with pytest.raises(fmsched.ArgumentError):
        Policy.rule("rollout:nope", case_study)
    with pytest.raises(fmsched.ArgumentError, match="unknown policy"):
        Policy.from_spec("nope", case_study)
    # A trained policy on a line of another shape: refused, not a crash.
    three = (pathlib.Path(__file__).resolve().parents[3] / "examples" / "lines"
             / "five-machine-three-robot.yaml")
    other = Line.from_file(three)
    trained = Policy.load(policy_path)
    with pytest.raises(fmsched.PolicyError):
        trained.decide(Sim(other, 1), 0)
    with pytest.raises(fmsched.PolicyError):
        Sim(other, 1).run(trained)
    with pytest.raises(fmsched.PolicyError):
        fmsched.simulate(other, trained, episodes=1)
    with pytest.raises(fmsched.PolicyError):
        Policy.from_spec(str(policy_path), other)
    with pytest.raises(IndexError):
        trained.decide(Sim(case_study, 1), 5)
    with pytest.raises(fmsched.ArgumentError):
        fmsched.simulate(case_study, 3.5)
    with pytest.raises(fmsched.ArgumentError, match="episodes"):
        fmsched.simulate(case_study, "nearest", episodes=0)


def test_train_arguments(short_line, tmp_path):
    with pytest.raises(fmsched.ArgumentError, match="algo"):
        fmsched.train(short_line, tmp_path, algo="ppo", episodes=1)
    with pytest.raises(fmsched.ArgumentError, match="episodes"):
        fmsched.train(short_line, tmp_path, episodes=0)
    with pytest.raises(fmsched.ArgumentError, match="nope"):
        fmsched.train(short_line, tmp_path, episodes=1, hyper={"nope": 1})
    with pytest.raises(fmsched.ArgumentError, match="tau"):
        fmsched.train(short_line, tmp_path, episodes=1, hyper={"tau": "x"})
    with pytest.raises(fmsched.ArgumentError, match="layout"):
        fmsched.train(short_line, tmp_path, episodes=1, obs="nope")
    with pytest.raises(fmsched.ArgumentError, match="progress"):
        fmsched.train(short_line, tmp_path, episodes=1, progress=3)


def test_env_arguments(short_line):
    env = aec_env(short_line)
    env.reset(seed=1)
    agent = env.agent_selection
    mask = env.observe(agent)["action_mask"]
    bad = int(np.flatnonzero(mask == 0)[0])
    with pytest.raises(fmsched.InfeasibleActionError):
        env.step(bad)
    # Nothing changed: the same agent is still to act.
    assert env.agent_selection == agent
    with pytest.raises(TypeError):
        env.step(True)
    with pytest.raises(TypeError):
        env.step(1.5)
    with pytest.raises(ValueError):
        env.step(10_000)
    with pytest.raises(TypeError):
        env.step(None)
    with pytest.raises(ValueError, match="infeasible"):
        aec_env(short_line, infeasible="maybe")
    with pytest.raises(fmsched.ArgumentError):
        aec_env(short_line, layout="nope")
    with pytest.raises(ValueError):
        env.reset(seed=-3)
    par = parallel_env(short_line)
    par.reset(seed=1)
    with pytest.raises(KeyError):
        par.step({"R9": 0})
    gym = GymEnv(short_line)
    with pytest.raises(RuntimeError):
        gym.step(0)
