"""The line as a PettingZoo and a Gymnasium environment.

* :func:`aec_env` -- PettingZoo AEC: one agent per robot (``R1``, ``R2``, ...).
  At a decision epoch the pending robots act one after another in robot order,
  each observing the plant with the assignments of the robots before it
  applied (exactly the simulator's epoch, and what ``fmsched simulate`` does
  for the vehicle-initiated rules and the trained policies). When the last
  pending robot has acted the line runs to the next epoch. Robots that are not
  pending have no turn.
* :func:`parallel_env` -- PettingZoo Parallel: every live agent gives an action
  at each epoch; the pending robots' actions are applied in robot order, and
  one that an earlier robot's assignment made infeasible becomes a wait (the
  training rule). Agents that are not pending may only wait.
* :class:`GymEnv` -- Gymnasium: one agent deciding for whichever robot is
  pending; the observation is the robot's one-hot index followed by its
  observation.

Observations are ``{"observation": float32 array, "action_mask": int8 array}``
(PettingZoo) and the reward is Eq. 6's, shared by the team: after the line
runs from one epoch to the next, every agent receives that interval's reward.
The shift's end terminates every agent (``terminations``; the horizon is part
of the task, nothing is truncated).

Seeds as in the CLI: ``reset(seed=S)`` runs episode ``S``; each later
``reset()`` without a seed runs the next one (``S+1``, ``S+2``, ...), so ``n``
resets from ``reset(seed=S)`` meet the failures and orders of ``fmsched
simulate --seed S -n n``. Without any seed the first episode is seed 1 (the
CLI's default).
"""

from __future__ import annotations

import functools
from typing import Any, Optional, Union

import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
    from pettingzoo import AECEnv, ParallelEnv
except ImportError as e:  # pragma: no cover - depends on the installation
    raise ImportError(
        "fmsched.env needs pettingzoo and gymnasium: pip install 'pettingzoo>=1.24' "
        "'gymnasium>=0.29' (or the package's [env] extra)"
    ) from e

from ._fmsched import Line, Sim

LineLike = Union[Line, str, "os.PathLike[str]"]

_INFEASIBLE = ("error", "wait")


def _line(line: LineLike) -> Line:
    if isinstance(line, Line):
        return line
    return Line.from_file(line)


def _check_infeasible(infeasible: str) -> str:
    if infeasible not in _INFEASIBLE:
        raise ValueError(
            f"invalid argument infeasible: {infeasible!r} is not 'error' or 'wait'"
        )
    return infeasible


def _action_int(action: Any, n_actions: int) -> int:
    """An action as a Python int, refusing what is not an integer index."""
    if type(action) is int:
        a = action
    elif isinstance(action, np.integer) or (
        isinstance(action, np.ndarray) and action.shape == () and action.dtype.kind in "iu"
    ):
        a = int(action)
    else:
        raise TypeError(f"an action must be an integer below {n_actions}, got {action!r}")
    if not 0 <= a < n_actions:
        raise ValueError(f"action {a} is not an action index below {n_actions}")
    return a


class _Episodes:
    """The seeds of successive episodes: ``reset(seed=S)`` then S+1, S+2, ..."""

    def __init__(self) -> None:
        self.next_seed = 1

    def take(self, seed: Optional[int]) -> int:
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
                raise TypeError(f"seed must be an integer, got {seed!r}")
            if not 0 <= int(seed) < 2**64:
                raise ValueError(f"seed {seed} is not in [0, 2**64)")
            s = int(seed)
        else:
            s = self.next_seed
        self.next_seed = (s + 1) % 2**64
        return s


class _Core:
    """What the three environments share: the simulator and its epochs."""

    def __init__(self, line: LineLike, layout: str) -> None:
        self.line = _line(line)
        self.layout = layout
        self.obs_len = self.line.obs_len(layout)  # raises on a bad layout
        self.n = self.line.n_robots
        self.n_actions = self.line.n_actions
        self.wait = self.n_actions - 1
        self.names = self.line.robots
        self.index = {a: r for r, a in enumerate(self.names)}
        self.episodes = _Episodes()
        self.sim: Optional[Sim] = None

    def start(self, seed: Optional[int]) -> float:
        """Reset to the episode's first epoch with a robot to decide; returns
        the reward accrued on the way (0 unless no robot was pending)."""
        s = self.episodes.take(seed)
        if self.sim is None:
            self.sim = Sim(self.line, s)
        else:
            self.sim.reset(s)
        return self.skip_idle()

    def skip_idle(self) -> float:
        """Advance while nobody awaits a decision; the reward on the way."""
        sim = self.sim
        total = 0.0
        while not sim.done and sim.next_robot is None:
            total += sim.advance()[1]
        return total

    def next_awaiting(self) -> Optional[int]:
        return self.sim.next_robot

    def close_epoch(self) -> float:
        """Run to the next epoch with a robot to decide (or the end)."""
        reward = self.sim.advance()[1]
        return reward + self.skip_idle()

    def obs(self, r: int) -> dict:
        return {
            "observation": self.sim.observe(r, self.layout),
            "action_mask": self.sim.action_mask(r).astype(np.int8),
        }

    def pz_obs_space(self) -> spaces.Dict:
        return spaces.Dict(
            {
                "observation": spaces.Box(
                    -np.inf, np.inf, shape=(self.obs_len,), dtype=np.float32
                ),
                "action_mask": spaces.Box(0, 1, shape=(self.n_actions,), dtype=np.int8),
            }
        )

    def text(self) -> str:
        sim = self.sim
        if sim is None:
            return "(not reset)"
        ps = sim.plant_state()
        machines = ", ".join(
            f"{name}:{sim.machine_status(j)}" for j, name in enumerate(self.line.machines)
        )
        return (
            f"t={sim.time_s:.1f}s epoch {sim.epoch} pending "
            f"{[self.names[r] for r in sim.pending]} | {machines} | produced "
            f"{list(ps['produced'])} demand {list(ps['demand'])}"
        )


class FmschedAEC(AECEnv):
    """The line as a PettingZoo AEC environment (see :mod:`fmsched.env`).

    ``infeasible="error"`` (default): an action the agent's mask forbids
    raises :class:`fmsched.InfeasibleActionError` and changes nothing;
    ``"wait"``: it becomes a wait (the training rule).
    """

    metadata = {"render_modes": ["human", "ansi"], "name": "fmsched_aec_v0", "is_parallelizable": True}

    def __init__(
        self,
        line: LineLike,
        layout: str = "team",
        infeasible: str = "error",
        render_mode: Optional[str] = None,
    ) -> None:
        super().__init__()
        self._core = _Core(line, layout)
        self._infeasible = _check_infeasible(infeasible)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.possible_agents = list(self._core.names)
        self.agents: list = []
        self._obs_space = {a: self._core.pz_obs_space() for a in self.possible_agents}
        self._act_space = {a: spaces.Discrete(self._core.n_actions) for a in self.possible_agents}
        self.state_space = spaces.Box(
            -np.inf, np.inf, shape=(self._core.line.state_len,), dtype=np.float32
        )

    @property
    def sim(self) -> Sim:
        """The simulator of the current episode (read it, do not act on it)."""
        if self._core.sim is None:
            raise RuntimeError("call reset() first")
        return self._core.sim

    @property
    def line(self) -> Line:
        return self._core.line

    def robot_index(self, agent: str) -> int:
        """The robot index of agent ``agent`` (``R1`` is 0)."""
        return self._core.index[agent]

    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_space[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self._act_space[agent]

    def reset(self, seed: Optional[int] = None, options: Optional[dict] = None) -> None:
        core = self._core
        reward = core.start(seed)
        self.agents = list(self.possible_agents)
        self.rewards = {a: reward for a in self.agents}
        self._cumulative_rewards = {a: reward for a in self.agents}
        done = core.sim.done
        self.terminations = {a: done for a in self.agents}
        self.truncations = {a: False for a in self.agents}
        self.infos = {a: {} for a in self.agents}
        self._select()

    def _select(self) -> None:
        core = self._core
        if core.sim.done:
            self.agent_selection = self.agents[0] if self.agents else None
            return
        r = core.next_awaiting()
        self.agent_selection = core.names[r]

    def observe(self, agent: str) -> dict:
        return self._core.obs(self._core.index[agent])

    def state(self) -> np.ndarray:
        return self.sim.global_state()

    def step(self, action: Any) -> None:
        agent = self.agent_selection
        if self.terminations[agent] or self.truncations[agent]:
            self._was_dead_step(action)
            return
        core = self._core
        r = core.index[agent]
        a = _action_int(action, core.n_actions)
        if self._infeasible == "error":
            core.sim.act(r, a)  # raises before anything changes
        else:
            core.sim.act_or_wait(r, a)
        self._cumulative_rewards[agent] = 0.0
        self._clear_rewards()
        if core.next_awaiting() is None:
            reward = core.close_epoch()
            for b in self.agents:
                self.rewards[b] = reward
            if core.sim.done:
                for b in self.agents:
                    self.terminations[b] = True
        self._select()
        self._accumulate_rewards()
        if self.render_mode == "human":
            self.render()

    def render(self) -> Optional[str]:
        text = self._core.text()
        if self.render_mode == "human":
            print(text)
            return None
        return text

    def close(self) -> None:
        pass


class FmschedParallel(ParallelEnv):
    """The line as a PettingZoo Parallel environment (see :mod:`fmsched.env`).

    ``infeasible="wait"`` (default): a pending robot's action that is
    infeasible once the robots before it were assigned becomes a wait;
    ``"error"`` raises :class:`fmsched.InfeasibleActionError` instead (the
    robots before it keep their assignments and the epoch is not closed).
    An agent that is not pending may only wait (or be left out of
    ``actions``).
    """

    metadata = {"render_modes": ["human", "ansi"], "name": "fmsched_parallel_v0"}

    def __init__(
        self,
        line: LineLike,
        layout: str = "team",
        infeasible: str = "wait",
        render_mode: Optional[str] = None,
    ) -> None:
        self._core = _Core(line, layout)
        self._infeasible = _check_infeasible(infeasible)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.possible_agents = list(self._core.names)
        self.agents: list = []
        self._obs_space = {a: self._core.pz_obs_space() for a in self.possible_agents}
        self._act_space = {a: spaces.Discrete(self._core.n_actions) for a in self.possible_agents}
        self.state_space = spaces.Box(
            -np.inf, np.inf, shape=(self._core.line.state_len,), dtype=np.float32
        )

    @property
    def sim(self) -> Sim:
        if self._core.sim is None:
            raise RuntimeError("call reset() first")
        return self._core.sim

    @property
    def line(self) -> Line:
        return self._core.line

    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_space[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self._act_space[agent]

    def state(self) -> np.ndarray:
        return self.sim.global_state()

    def reset(self, seed: Optional[int] = None, options: Optional[dict] = None):
        core = self._core
        core.start(seed)
        self.agents = list(self.possible_agents)
        obs = {a: core.obs(r) for r, a in enumerate(core.names)}
        return obs, {a: {} for a in self.agents}

    def step(self, actions: dict):
        core = self._core
        if not self.agents:
            raise RuntimeError("the episode has ended: call reset()")
        for agent in actions:
            if agent not in core.index:
                raise KeyError(f"{agent!r} is not an agent of this line ({core.names})")
        # Check every action before applying any.
        acts = {agent: _action_int(a, core.n_actions) for agent, a in actions.items()}
        sim = core.sim
        for agent, a in acts.items():
            r = core.index[agent]
            if a != core.wait and not sim.awaits(r) and self._infeasible == "error":
                sim.act(r, a)  # raises: the robot is not pending
        for r in list(sim.pending):
            a = acts.get(core.names[r], core.wait)
            if not sim.awaits(r):
                continue
            if self._infeasible == "error":
                sim.act(r, a)
            else:
                sim.act_or_wait(r, a)
        reward = core.close_epoch()
        done = sim.done
        live = list(self.agents)
        obs = {a: core.obs(core.index[a]) for a in live}
        rewards = {a: reward for a in live}
        terminations = {a: done for a in live}
        truncations = {a: False for a in live}
        infos = {a: {} for a in live}
        if done:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    def render(self) -> Optional[str]:
        text = self._core.text()
        if self.render_mode == "human":
            print(text)
            return None
        return text

    def close(self) -> None:
        pass


class GymEnv(gymnasium.Env):
    """The line as a Gymnasium environment: one agent deciding for whichever
    robot is pending (robots in robot order at each epoch).

    The observation is ``concat(one_hot(robot, n_robots), observe(robot))``
    (float32); the action is an index below ``line.n_actions``; ``info``
    holds ``robot`` and ``action_mask`` (int8), and ``action_masks()``
    returns the current mask (bool), the convention of maskable PPO.
    ``infeasible="wait"`` (default, the training rule): an action the mask
    forbids becomes a wait; ``"error"`` raises
    :class:`fmsched.InfeasibleActionError`. The reward of a step is Eq. 6's
    for the interval the line ran after it (0 while the epoch is open).
    """

    metadata = {"render_modes": ["human", "ansi"]}

    def __init__(
        self,
        line: LineLike,
        layout: str = "team",
        infeasible: str = "wait",
        render_mode: Optional[str] = None,
    ) -> None:
        super().__init__()
        self._core = _Core(line, layout)
        self._infeasible = _check_infeasible(infeasible)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        n, k = self._core.n, self._core.obs_len
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n + k,), dtype=np.float32)
        self.action_space = spaces.Discrete(self._core.n_actions)
        self._robot: Optional[int] = None
        self._done = True

    @property
    def sim(self) -> Sim:
        if self._core.sim is None:
            raise RuntimeError("call reset() first")
        return self._core.sim

    @property
    def line(self) -> Line:
        return self._core.line

    @property
    def robot(self) -> Optional[int]:
        """The robot the next action is for (None once the shift has ended)."""
        return self._robot

    def _obs(self) -> np.ndarray:
        core = self._core
        out = np.zeros(core.n + core.obs_len, dtype=np.float32)
        r = self._robot if self._robot is not None else 0
        if self._robot is not None:
            out[r] = 1.0
        core.sim.observe(r, core.layout, out=out[core.n:])
        return out

    def action_masks(self) -> np.ndarray:
        if self._robot is None:
            m = np.zeros(self._core.n_actions, dtype=bool)
            m[self._core.wait] = True
            return m
        return self._core.sim.action_mask(self._robot)

    def _info(self) -> dict:
        return {"robot": self._robot, "action_mask": self.action_masks().astype(np.int8)}

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        core = self._core
        core.start(seed)
        self._done = core.sim.done
        self._robot = None if self._done else core.next_awaiting()
        return self._obs(), self._info()

    def step(self, action: Any):
        if self._done:
            raise RuntimeError("the episode has ended: call reset()")
        core = self._core
        a = _action_int(action, core.n_actions)
        r = self._robot
        if self._infeasible == "error":
            core.sim.act(r, a)
        else:
            core.sim.act_or_wait(r, a)
        reward = 0.0
        if core.next_awaiting() is None:
            reward = core.close_epoch()
        self._done = core.sim.done
        self._robot = None if self._done else core.next_awaiting()
        if self.render_mode == "human":
            self.render()
        return self._obs(), float(reward), self._done, False, self._info()

    def render(self) -> Optional[str]:
        text = self._core.text()
        if self.render_mode == "human":
            print(text)
            return None
        return text


def aec_env(line: LineLike, **kwargs: Any) -> FmschedAEC:
    """A PettingZoo AEC environment of ``line`` (a :class:`fmsched.Line` or a
    path). Keywords: ``layout`` (paper, extended, team; default team),
    ``infeasible`` ("error" or "wait"), ``render_mode``."""
    return FmschedAEC(line, **kwargs)


def parallel_env(line: LineLike, **kwargs: Any) -> FmschedParallel:
    """A PettingZoo Parallel environment of ``line``; keywords as :func:`aec_env`
    (``infeasible`` defaults to "wait")."""
    return FmschedParallel(line, **kwargs)


__all__ = ["FmschedAEC", "FmschedParallel", "GymEnv", "aec_env", "parallel_env"]
