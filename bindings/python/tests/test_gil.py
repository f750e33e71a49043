"""The GIL is released while the simulator runs and while training runs: a
second Python thread makes progress during the calls."""

import _thread
import threading
import time

import pytest

import fmsched
from fmsched import Line, Policy, Sim

from conftest import with_horizon

TRAIN_YAML = with_horizon(
    0.1,
    "training: {hidden: [16], demand_hidden: 8, batch: 16, warmup: 32, replay: 1000, "
    "select_every: 0, demo_episodes: 0}\n",
)


class Counter:
    """A Python thread counting as fast as it can while it holds the GIL."""

    def __init__(self):
        self.n = 0
        self.stop = False
        self.t = threading.Thread(target=self.run, daemon=True)

    def run(self):
        while not self.stop:
            self.n += 1

    def __enter__(self):
        self.t.start()
        time.sleep(0.05)
        return self

    def __exit__(self, *exc):
        self.stop = True
        self.t.join()


def progress_during(call):
    """How far the counter got while `call` ran (and how long it ran)."""
    with Counter() as c:
        before = c.n
        t0 = time.perf_counter()
        out = call()
        dt = time.perf_counter() - t0
        during = c.n - before
    return during, dt, out


def test_sim_run_releases_the_gil():
    # A long shift so that one call takes a while.
    line = Line.from_yaml(with_horizon(400), "long")
    sim = Sim(line, 1)
    during, dt, _ = progress_during(lambda: sim.run(Policy.rule("fcfs-backlog")))
    assert sim.done
    # Holding the GIL, the counter would not move at all during the call
    # (CPython switches threads only between bytecodes).
    assert dt > 0.05, "the call was too short to tell"
    assert during > 10_000, f"the other thread counted {during} in {dt:.2f}s"


def test_simulate_releases_the_gil(case_study):
    during, dt, res = progress_during(
        lambda: fmsched.simulate(case_study, "fcfs-backlog", episodes=60, threads=1)
    )
    assert res["episodes"] == 60
    assert dt > 0.05, "the call was too short to tell"
    assert during > 10_000, f"the other thread counted {during} in {dt:.2f}s"


def test_train_releases_the_gil_and_reports(tmp_path):
    line = Line.from_yaml(TRAIN_YAML, "train-line")
    reports = []
    during, dt, summary = progress_during(
        lambda: fmsched.train(line, tmp_path / "run", episodes=3, seed=4,
                              progress=reports.append)
    )
    assert [r["episode"] for r in reports] == [1, 2, 3]
    assert all(r["episodes"] == 3 and 0 <= r["satisfaction"] <= 1 for r in reports)
    assert summary["episodes_done"] == 3
    assert (tmp_path / "run" / "policy.safetensors").is_file()
    p = Policy.load(summary["policy"])
    assert p.kind == "trained"
    assert during > 10_000, f"the other thread counted {during} in {dt:.2f}s"


def test_ctrl_c_saves_then_raises_keyboardinterrupt(tmp_path):
    line = Line.from_yaml(TRAIN_YAML, "train-line")
    seen = []

    def progress(r):
        seen.append(r["episode"])
        if r["episode"] == 1:
            _thread.interrupt_main()  # what Ctrl-C does: SIGINT's flag

    with pytest.raises(KeyboardInterrupt):
        fmsched.train(line, tmp_path / "run", episodes=50, progress=progress)
    assert len(seen) < 50
    assert (tmp_path / "run" / "policy.safetensors").is_file()
    assert (tmp_path / "run" / "checkpoint.safetensors").is_file()
    # The run resumes from what was saved.
    s = fmsched.train(line, tmp_path / "run", episodes=len(seen) + 1, resume=True)
    assert s["episodes_done"] == len(seen) + 1


def test_callback_false_cancels_after_saving(tmp_path):
    line = Line.from_yaml(TRAIN_YAML, "train-line")
    with pytest.raises(fmsched.TrainingCancelled):
        fmsched.train(line, tmp_path / "run", episodes=50, progress=lambda r: False)
    assert (tmp_path / "run" / "policy.safetensors").is_file()

    def boom(r):
        raise RuntimeError("from the callback")

    with pytest.raises(RuntimeError, match="from the callback"):
        fmsched.train(line, tmp_path / "run2", episodes=50, progress=boom)


def test_policy_shared_by_two_threads_does_not_deadlock():
    """One thread runs a long episode under a policy with the GIL released
    (holding the policy); another uses the same policy meanwhile. The second
    waits for the policy without holding the GIL, so both finish."""
    line = Line.from_yaml(with_horizon(400), "long")
    policy = Policy.rule("fcfs-backlog")
    sim = Sim(line, 1)
    t = threading.Thread(target=lambda: sim.run(policy), daemon=True)
    t.start()
    other = Sim(line, 2)
    decided = 0
    while t.is_alive() and decided < 200:
        policy.decide(other, 0)
        decided += 1
    t.join(timeout=60)
    assert not t.is_alive(), "deadlock: the episode's thread never finished"
    assert sim.done and decided > 0
