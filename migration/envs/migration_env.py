"""A batch of N self-propelled agents migrating through a flow (paper Sec. II).

Kinematics: ``dx/dt = u_agent = u_fluid + u_propel`` over each decision interval ``dt``, with
``u_propel`` held: by default one explicit Euler step ``x <- x + dt * u_agent`` (the paper's),
or ``substeps`` steps of a Runge-Kutta scheme (``integrator``; :mod:`migration.envs.kinematics`).
Reward (paper eqs. 2-5): ``r = r_s + r_e + r_h`` with ``e_basic = e_max = 1/2 |u_propel|^2_max``.
The environment knows nothing of training: it only turns actions into motion, energy and reward.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from migration.envs.kinematics import integrate
from migration.flows.base import Flow

# Outcome codes of a finished episode, stored in the "outcome" entry (int64, shape [N, 1]).
RUNNING, ARRIVED, LEFT_DOMAIN, TIMED_OUT = 0, 1, 2, 3
# What an agent is, between steps: the entries a checkpoint keeps to resume a rollout.
STATE_KEYS = (
    "observation",
    "position",
    "time",
    "fluid_velocity",
    "propel_velocity",
    "E_propel",
    "E_total",
    "episode_return",
    "released_at_start",
    "flow_time_offset",
    "goal",
    "outcome",
)
OUTCOME_NAMES = {RUNNING: "running", ARRIVED: "arrived", LEFT_DOMAIN: "left", TIMED_OUT: "timeout"}


@dataclass
class TaskParams:
    """What the agent must do and how it is rewarded; every coefficient of eqs. 3-5."""

    start: tuple[float, float] = (2.0, 1.0)  # release point (paper: top-right corner)
    goal: tuple[float, float] = (0.25, 0.8)  # destination
    propel_max: float = 0.1  # bound on each component of u_propel
    dt: float = 0.1  # time step, flow time units
    t_max: float = 20.0  # episode time limit (eq. 5)
    time_bonus: float = 1.0  # epsilon of eq. 5: arrival reward = time_bonus * (t_max - t)
    arrival_radius: float = 0.05  # delta_0 of eq. 5
    out_of_domain_reward: float = -10.0  # r_s when the agent leaves the domain (eq. 3)
    timeout_reward: float = -5.0  # r_h when t >= t_max (eq. 5)
    random_start_fraction: float = 0.0  # share of resets released uniformly over the domain
    random_start_time: float = 0.0  # those releases start at t ~ U[0, this * t_max)
    observe_goal: bool = True  # append the normalised vector to the goal to the observation
    observe_phase: bool = False  # append (cos, sin) of the phase of a time-periodic flow
    observe_temperature: bool = False  # append the fluid temperature at the agent (x 2)
    # Each release reads the flow from a flow-time offset drawn from U[0, this): agents released
    # at different offsets meet different realisations of a non-periodic (recorded) flow, while
    # their own clock t, which t_max and the observation use, starts as usual.
    release_time_span: float = 0.0
    # Random origins and destinations: boxes [x0, y0, x1, y1]; each release draws its start
    # uniformly from start_box (in place of `start`) and its goal from goal_box (in place of
    # `goal`). None keeps the fixed points and draws nothing more (the same random stream).
    start_box: tuple[float, float, float, float] | None = None
    goal_box: tuple[float, float, float, float] | None = None
    # How the position follows dx/dt = u_fluid + u_propel over each decision interval dt (the
    # policy still acts every dt): `substeps` steps of dt / substeps of the scheme `integrator`
    # ("euler", "midpoint" or "rk4"; migration.envs.kinematics). The paper's explicit step is
    # "euler" with 1 sub-step.
    integrator: str = "euler"
    substeps: int = 1

    @property
    def e_max(self) -> float:
        """``e_basic = e_max = 1/2 |u_propel|^2_max`` with both components at the bound."""
        return 0.5 * 2 * self.propel_max**2


class MigrationEnv(EnvBase):
    """N agents in one flow, stepped as one tensor operation; ``batch_size = [N]``.

    Tensordict entries (all float32 unless noted, leading dim N):

    - ``observation`` ``[N, D]``: position scaled to [-1, 1], fluid velocity at the agent over
      the flow's maximum speed, time scaled to [-1, 1] over ``t_max``, and (``observe_goal``) the
      vector to the goal over the domain size, and (``observe_phase``, for a time-periodic flow)
      the cosine and sine of the flow's phase, and (``observe_temperature``) twice the fluid
      temperature at the agent (in [-1, 1] for temperatures in [-0.5, 0.5]); D = 5, plus 2 for
      each of the first two options and 1 for the third.
    - ``position`` ``[N, 2]``, ``time`` ``[N, 1]``: the state.
    - ``fluid_velocity``, ``propel_velocity`` ``[N, 2]``: at the agent, for the last step.
    - ``E_propel``, ``E_total`` ``[N, 1]``: integrals of ``1/2|u_propel|^2`` and ``1/2|u_agent|^2``.
    - ``episode_return`` ``[N, 1]``: the sum of rewards since the agent's release.
    - ``released_at_start`` bool ``[N, 1]``: the episode began at its start (``task.start``, or
      its draw from ``task.start_box``), not at a random release point.
    - ``goal`` ``[N, 2]``: each agent's destination (``task.goal``, or its draw from
      ``task.goal_box`` at its release).
    - ``flow_time_offset`` ``[N, 1]``: the flow is read at ``flow_time_offset + time``; drawn at
      each release from ``U[0, task.release_time_span)`` after the flow's clock (``Flow.clock``:
      0 but for a live flow, whose agents ride it as it goes on), or the fixed
      ``release_offsets``.
    - ``outcome`` int64 ``[N, 1]``: RUNNING, ARRIVED, LEFT_DOMAIN or TIMED_OUT.
    - ``action`` ``[N, 2]`` in [-1, 1]: ``u_propel = propel_max * action``.
    - ``reward`` ``[N, 1]``; ``terminated`` (arrived or left), ``truncated`` (t >= t_max), ``done``.
    """

    batch_locked = True

    def __init__(
        self,
        flow: Flow,
        task: TaskParams,
        num_agents: int,
        device: str | torch.device = "cpu",
        seed: int | None = None,
        release_offsets: torch.Tensor | None = None,
        release_pairs: tuple[torch.Tensor, torch.Tensor] | None = None,
    ):
        """``release_offsets`` ``[N]``: fixed flow-time offsets of the N agents' releases (for
        evaluation at chosen times of a recorded flow) instead of draws over the span.
        ``release_pairs``: fixed starts and goals ``[N, 2]`` of the N agents (for evaluation on
        held-out origin-destination pairs) instead of the task's points or boxes."""
        super().__init__(device=device, batch_size=torch.Size([num_agents]))
        self.flow = flow.to(self.device)
        self.task = task
        self.num_agents = num_agents
        self.domain = torch.tensor([flow.length, flow.height], device=self.device)  # [2]
        self.start = torch.tensor(task.start, device=self.device)  # [2]
        self.goal = torch.tensor(task.goal, device=self.device)  # [2]
        self.phase_period = flow.period if task.observe_phase else None
        self.observation_size = (
            5
            + 2 * task.observe_goal
            + 2 * (self.phase_period is not None)
            + task.observe_temperature
        )
        self.release_offsets = (
            None if release_offsets is None else release_offsets.reshape(-1, 1).to(self.device)
        )  # [N, 1]
        self.release_pairs = (
            None if release_pairs is None else tuple(p.to(self.device) for p in release_pairs)
        )  # ([N, 2], [N, 2])
        self._make_specs()
        self.generator = torch.Generator(device=self.device)
        self.set_seed(0 if seed is None else seed)
        self._state: TensorDictBase | None = None  # the state of all N agents after the last call
        # partial resets since the last step, (released agents, reset mask [N]) in order: merged
        # into _state only when running_state() asks, not on every step
        self._pending_releases: list[tuple[TensorDictBase, torch.Tensor]] = []
        self._restore: TensorDictBase | None = None  # returned by the next full reset, once

    # ----------------------------------------------------------------------------- specs
    def _make_specs(self) -> None:
        n = self.batch_size
        vec2 = Unbounded(shape=(*n, 2), device=self.device)
        scalar = Unbounded(shape=(*n, 1), device=self.device)
        self.observation_spec = Composite(
            observation=Unbounded(shape=(*n, self.observation_size), device=self.device),
            position=vec2.clone(),
            time=scalar.clone(),
            fluid_velocity=vec2.clone(),
            propel_velocity=vec2.clone(),
            E_propel=scalar.clone(),
            E_total=scalar.clone(),
            episode_return=scalar.clone(),
            released_at_start=Unbounded(shape=(*n, 1), dtype=torch.bool, device=self.device),
            flow_time_offset=scalar.clone(),
            goal=vec2.clone(),
            outcome=Unbounded(shape=(*n, 1), dtype=torch.int64, device=self.device),
            shape=n,
            device=self.device,
        )
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=(*n, 2), device=self.device)
        self.reward_spec = Unbounded(shape=(*n, 1), device=self.device)
        flag = Unbounded(shape=(*n, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=n
        )

    def _set_seed(self, seed: int | None) -> None:
        self.generator.manual_seed(0 if seed is None else int(seed))

    # ----------------------------------------------------------------------------- physics
    def _observe(
        self,
        pos: torch.Tensor,
        t: torch.Tensor,
        u_fluid: torch.Tensor,
        flow_t: torch.Tensor,
        goal: torch.Tensor,
    ) -> torch.Tensor:
        """Normalised observation ``[N, D]`` from position ``[N, 2]``, time ``[N, 1]``, u_fluid
        ``[N, 2]``, the flow's time ``[N, 1]`` (``flow_time_offset + time``) and the goal
        ``[N, 2]``."""
        parts = [
            2.0 * pos / self.domain - 1.0,
            u_fluid / self.flow.max_speed,
            2.0 * t / self.task.t_max - 1.0,
        ]
        if self.task.observe_goal:
            parts.append((goal - pos) / self.domain)
        if self.phase_period is not None:
            phase = (2 * math.pi / self.phase_period) * flow_t  # of the flow read, not the clock
            parts.extend([torch.cos(phase), torch.sin(phase)])
        if self.task.observe_temperature:
            parts.append(2.0 * self.flow.temperature(pos, flow_t.squeeze(-1)).unsqueeze(-1))
        return torch.cat(parts, dim=-1)

    def _release_points(self) -> tuple[torch.Tensor, ...]:
        """Release positions ``[N, 2]``, times ``[N, 1]``, whether each is the task's start
        (at t = 0) rather than a random point and time ``[N, 1]``, flow-time offsets ``[N, 1]``
        and goals ``[N, 2]``."""
        n = self.num_agents
        draw = torch.rand(n, 4, generator=self.generator, device=self.device)
        at_start = draw[:, :1] >= self.task.random_start_fraction
        start, goal = self._release_pairs()  # drawn after the draws above: their stream is kept
        pos = torch.where(at_start, start, draw[:, 1:3] * self.domain)
        latest = self.task.random_start_time * self.task.t_max
        t = torch.where(at_start, 0.0, draw[:, 3:] * latest)
        if self.release_offsets is not None:  # flow times from the flow's start
            offset = self.release_offsets
        elif self.task.release_time_span > 0:  # drawn only then: other flows' draws unchanged
            span = self.task.release_time_span
            offset = span * torch.rand(n, 1, generator=self.generator, device=self.device)
            offset = offset + self.flow.clock if self.flow.clock else offset
        else:
            offset = torch.full_like(t, self.flow.clock)  # a live flow: from where it is now
        return pos, t, at_start, offset, goal

    def _release_pairs(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Starts and goals ``[N, 2]`` of a release: the fixed ``release_pairs``, else draws
        from the task's boxes where it has them, else the task's start and goal."""
        if self.release_pairs is not None:
            return self.release_pairs
        return self._point_in(self.task.start_box, self.start), self._point_in(
            self.task.goal_box, self.goal
        )

    def _point_in(self, box: tuple[float, ...] | None, fixed: torch.Tensor) -> torch.Tensor:
        """N points ``[N, 2]`` uniform in ``box`` ``[x0, y0, x1, y1]``; ``fixed`` ``[2]`` for
        each where there is no box (then nothing is drawn)."""
        n = self.num_agents
        if box is None:
            return fixed.expand(n, 2)
        low, high = fixed.new_tensor(box[:2]), fixed.new_tensor(box[2:])  # [2], [2]
        u = torch.rand(n, 2, generator=self.generator, device=self.device)
        return low + u * (high - low)

    # ----------------------------------------------------------------------------- state
    def running_state(self) -> TensorDictBase:
        """State of all N agents after the last step or reset (resets merged), for checkpoints."""
        if self._state is None:
            raise RuntimeError("the environment has not been reset yet")
        for released, mask in self._pending_releases:
            self._state = released.where(mask, self._state)
        self._pending_releases.clear()
        return self._state.clone()

    def restore(self, state: TensorDictBase) -> None:
        """Make the next full reset return ``state`` (from :meth:`running_state`) instead."""
        state = state.to(self.device).clone()
        if "flow_time_offset" not in state.keys():  # noqa: SIM118 (a checkpoint from before)
            state["flow_time_offset"] = torch.zeros_like(state["time"])
        if "goal" not in state.keys():  # noqa: SIM118 (a checkpoint from before)
            state["goal"] = self.goal.expand(*state.batch_size, 2).clone()
        self._restore = state

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if self._restore is not None and (mask is None or mask.all()):
            fresh, self._restore = self._restore, None
            flag = torch.zeros_like(fresh["released_at_start"])
            fresh.update(done=flag, terminated=flag.clone(), truncated=flag.clone())
        else:
            fresh = self._fresh_agents()
        # EnvBase merges `fresh` in only where "_reset" is set, so a partial reset leaves the
        # other agents untouched; the running state is merged the same way.
        state = fresh.select(*STATE_KEYS)
        if mask is None or self._state is None:
            self._state = state
            self._pending_releases.clear()
        else:
            self._pending_releases.append((state, mask.reshape(self.batch_size).clone()))
        return fresh

    def _fresh_agents(self) -> TensorDictBase:
        """Newly released agents, all N of them."""
        return TensorDict(self.release_state(), batch_size=self.batch_size, device=self.device)

    def release_state(self) -> dict[str, torch.Tensor]:
        """Newly released agents, all N of them, as plain tensors: the entries of
        :data:`STATE_KEYS` and the ``done``, ``terminated``, ``truncated`` flags (all False)."""
        pos, t, at_start, offset, goal = self._release_points()
        u_fluid = self.flow.velocity(pos, (offset + t).squeeze(-1))
        zeros1 = torch.zeros_like(t)
        return dict(
            observation=self._observe(pos, t, u_fluid, offset + t, goal),
            position=pos,
            time=t,
            fluid_velocity=u_fluid,
            propel_velocity=torch.zeros_like(pos),
            E_propel=zeros1,
            E_total=zeros1.clone(),
            episode_return=zeros1.clone(),
            released_at_start=at_start,
            flow_time_offset=offset,
            goal=goal.clone(),
            outcome=torch.full_like(t, RUNNING, dtype=torch.int64),
            done=torch.zeros_like(at_start),
            terminated=torch.zeros_like(at_start),
            truncated=torch.zeros_like(at_start),
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = self._advance(tensordict)
        self._state = out.select(*STATE_KEYS)
        self._pending_releases.clear()
        return out

    def _advance(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Kinematics, energies and reward of one step of all N agents."""
        return TensorDict(
            self.advance_state(tensordict, tensordict["action"]),
            batch_size=self.batch_size,
            device=self.device,
        )

    def advance_state(
        self, state: Mapping[str, torch.Tensor], action: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """One step of all N agents in plain torch: kinematics, energies, reward, outcome.

        Args:
            state: the entries of :data:`STATE_KEYS` (a tensordict or a dict of tensors).
            action: ``[N, 2]`` in [-1, 1].

        Returns:
            the new state (:data:`STATE_KEYS`), ``reward`` ``[N, 1]`` and the ``done``,
            ``terminated``, ``truncated`` flags ``[N, 1]``.
        """
        task = self.task
        pos, t = state["position"], state["time"]  # [N, 2], [N, 1]
        offset = state["flow_time_offset"]  # [N, 1]
        goal = state["goal"]  # [N, 2]
        u_fluid = self.flow.velocity(pos, (offset + t).squeeze(-1))  # [N, 2]
        u_propel = task.propel_max * action.clamp(-1.0, 1.0)  # [N, 2]
        new_pos, e_total, crossed = integrate(  # dx/dt = u_fluid + u_propel over dt
            lambda x, flow_t: self.flow.velocity(x, flow_t.squeeze(-1)),
            self.flow.inside,
            pos,
            offset + t,
            u_propel,
            task.dt,
            task.integrator,
            task.substeps,
            u_fluid,
        )
        new_t = t + task.dt
        e = 0.5 * u_propel.square().sum(-1, keepdim=True)  # [N, 1]

        reward, outcome = self.reward(pos, new_pos, new_t, u_propel, u_fluid, goal, crossed)
        terminated = (outcome == ARRIVED) | (outcome == LEFT_DOMAIN)
        truncated = outcome == TIMED_OUT
        self.flow.advance(task.dt)  # a live flow's clock moves with the agents; others ignore it
        new_u_fluid = self.flow.velocity(new_pos, (offset + new_t).squeeze(-1))
        return dict(
            observation=self._observe(new_pos, new_t, new_u_fluid, offset + new_t, goal),
            position=new_pos,
            time=new_t,
            fluid_velocity=u_fluid,
            propel_velocity=u_propel,
            E_propel=state["E_propel"] + task.dt * e,
            E_total=state["E_total"] + e_total,
            episode_return=state["episode_return"] + reward,
            released_at_start=state["released_at_start"],
            flow_time_offset=offset,
            goal=goal,
            outcome=outcome,
            reward=reward,
            done=terminated | truncated,
            terminated=terminated,
            truncated=truncated,
        )

    def reward(
        self,
        pos: torch.Tensor,
        new_pos: torch.Tensor,
        new_t: torch.Tensor,
        u_propel: torch.Tensor,
        u_fluid: torch.Tensor,
        goal: torch.Tensor | None = None,
        crossed: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Reward ``r = r_s + r_e + r_h`` (eqs. 2-5) and outcome of one step, both ``[N, 1]``.

        Args:
            pos, new_pos: positions before and after the step, ``[N, 2]``.
            new_t: time after the step, ``[N, 1]``.
            u_propel, u_fluid: propulsion and fluid velocity during the step, ``[N, 2]``.
            goal: each agent's goal ``[N, 2]`` (default: the task's goal).
            crossed: bool ``[N]``, the agent left the domain within the step (at a sub-step's
                end, :func:`migration.envs.kinematics.integrate`), whatever ``new_pos`` is.
        """
        task = self.task
        e_basic = e_max = task.e_max
        e = 0.5 * u_propel.square().sum(-1, keepdim=True)  # [N, 1]
        goal = self.goal if goal is None else goal
        dist = (pos - goal).norm(dim=-1, keepdim=True)
        new_dist = (new_pos - goal).norm(dim=-1, keepdim=True)
        outside = ~self.flow.inside(new_pos)
        left = (outside if crossed is None else outside | crossed).unsqueeze(-1)
        arrived = ~left & (new_dist < task.arrival_radius)
        timed_out = ~left & ~arrived & (new_t >= task.t_max - 1e-3 * task.dt)

        zero = torch.zeros_like(e)
        # eq. 3: leaving the domain, or getting closer to the goal
        r_s = torch.where(
            left, task.out_of_domain_reward, torch.where(new_dist < dist, e_basic, zero)
        )
        # eq. 4: angle between u_propel and u_fluid at most 90 degrees <=> dot product >= 0
        aligned = (u_propel * u_fluid).sum(-1, keepdim=True) >= 0
        r_e = torch.where(aligned, e_basic + (e_max - e), -(e_basic + e))
        # eq. 5: timeout penalty, or a bonus that grows the earlier the agent arrives
        r_h = torch.where(
            timed_out,
            task.timeout_reward,
            torch.where(arrived, task.time_bonus * (task.t_max - new_t), zero),
        )
        outcome = torch.full_like(e, RUNNING, dtype=torch.int64)
        outcome = torch.where(arrived, ARRIVED, outcome)
        outcome = torch.where(left, LEFT_DOMAIN, outcome)
        outcome = torch.where(timed_out, TIMED_OUT, outcome)
        return r_s + r_e + r_h, outcome
