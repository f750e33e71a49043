"""The classes' behaviour: observations, masks, acting, metrics, policies."""

import numpy as np
import pytest

import fmsched
from fmsched import Line, Policy, Sim


def test_line_info_and_check(case_study):
    info = case_study.info
    assert info["machines"] == ["S1", "S2", "S3", "S4"]
    assert info["robots"] == ["R1", "R2"]
    assert case_study.n_actions == 4 * (3 + 1) + 1
    assert info["obs_len"]["team"] == case_study.obs_len("team")
    check = case_study.check()
    assert check["bottleneck"] == "S1"
    assert [m["name"] for m in check["machines"]] == info["machines"]
    assert 0 < check["upper_bound"] <= check["expected_demand"] + 1e-9
    assert case_study.decode_action(case_study.n_actions - 1) is None
    assert case_study.decode_action(0) == (0, 0)
    assert case_study.decode_action(3) == (0, None)
    assert case_study.action_name(1) == "serve S1, load P2"


def test_observe_writes_into_out_without_copy(case_study):
    sim = Sim(case_study, 3)
    out = np.full(case_study.obs_len("team"), -7.0, dtype=np.float32)
    got = sim.observe(0, "team", out=out)
    assert got is out
    assert np.array_equal(out, sim.observe(0))
    assert not np.all(out == -7.0)
    m = np.zeros(case_study.n_actions, dtype=bool)
    assert sim.action_mask(1, out=m) is m
    masks = sim.action_masks()
    assert masks.shape == (2, case_study.n_actions)
    assert np.array_equal(masks[1], m)
    assert sim.global_state().shape == (case_study.state_len,)
    assert sim.demand_input().shape == (case_study.demand_len,)


def test_act_advance_and_state(case_study):
    sim = Sim(case_study, 5)
    assert sim.pending == [0, 1]
    mask = sim.action_mask(0)
    a = int(np.flatnonzero(mask[:-1])[0])
    sim.act(0, a)
    assert not sim.awaits(0)
    # Acted: only the wait is left.
    assert sim.action_mask(0).tolist() == [False] * (case_study.n_actions - 1) + [True]
    assert sim.epoch_actions[0] == a
    ps = sim.plant_state()
    assert ps["assigned"].sum() == 1
    assert ps["buffer_parts"].shape == (3, 3)
    t, r, done = sim.advance()
    assert t > 0 and isinstance(r, float) and not done
    assert sim.total_reward == pytest.approx(r)
    assert sim.machine_status(0) in {"busy", "down", "starved", "blocked", "waiting"}


def test_same_seed_same_episode_and_copy_is_independent(case_study):
    p = Policy.rule("nearest")
    a, b = Sim(case_study, 11), Sim(case_study, 11)
    c = a.copy()
    a.run(p)
    b.run(p)
    assert a.metrics() == b.metrics()
    assert c.time_s == 0.0 and not c.done
    c.run(p)
    assert c.metrics(bound=False) == a.metrics(bound=False)
    assert a.metrics()["seed"] == 11 and a.done


def test_metrics_dict(case_study):
    sim = Sim(case_study, 2)
    total = sim.run(Policy.rule("fcfs-backlog"))
    m = sim.metrics()
    for key in ("satisfaction", "attainment", "bound", "produced", "demand", "ppl",
                "reward", "machines", "robots", "decisions", "events"):
        assert key in m
    assert m["reward"] == pytest.approx(total)
    assert len(m["machines"]) == 4 and set(m["machines"][0]) >= {"busy", "down"}


def test_policies_by_name_and_file(case_study, policy_path):
    assert "fcfs-backlog" in Policy.rules()
    rule = Policy.rule("fcfs-backlog", case_study)
    assert rule.kind == "rule" and rule.name
    planner = Policy.rule("rollout", case_study)
    assert planner.kind == "planner"
    trained = Policy.load(policy_path)
    assert trained.kind == "trained"
    assert trained.info["line_name"] == "paper-case-study"
    assert trained.info["n_robots"] == 2
    spec = Policy.from_spec(str(policy_path), case_study)
    assert spec.kind == "trained"


def test_decide_and_decide_epoch(case_study, policy_path):
    for p in (Policy.rule("shortest-task"), Policy.load(policy_path),
              Policy.rule("rollout:fcfs-backlog:300:2", case_study)):
        sim = Sim(case_study, 4)
        p.reset(4)
        before = sim.plant_state()
        acts = p.decide_epoch(sim)
        assert len(acts) == 2
        # apply=False leaves the simulator as it was.
        assert sim.pending == [0, 1] and all(sim.awaits(r) for r in (0, 1))
        after = sim.plant_state()
        assert all(np.array_equal(before[k], after[k]) for k in before)
        a0 = p.decide(sim, 0)
        assert sim.action_mask(0)[a0]
        p.reset(4)
        applied = p.decide_epoch(sim, apply=True)
        assert applied == acts
        assert sim.epoch_actions == acts
        # A robot the policy assigned has acted; one it left waits.
        wait = case_study.n_actions - 1
        assert all(not sim.awaits(r) for r in (0, 1) if acts[r] != wait)


def test_simulate_matches_episode_by_episode(case_study):
    res = fmsched.simulate(case_study, "nearest", episodes=4, seed=7, threads=2,
                           per_episode=True)
    assert res["episodes"] == 4 and res["seed"] == 7
    for i, m in enumerate(res["per_episode"]):
        sim = Sim(case_study, 7 + i)
        sim.run(Policy.rule("nearest"))
        assert sim.metrics()["satisfaction"] == m["satisfaction"]
    one = fmsched.simulate(case_study, Policy.rule("nearest"), episodes=4, seed=7, threads=1)
    assert one["satisfaction"] == res["satisfaction"]


def test_version():
    assert fmsched.__version__
