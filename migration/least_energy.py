"""The least propulsion energy from a start to the goal by a time T: collocation, then a polish
by direct shooting.

The problem, in the agent's own discrete kinematics (:class:`MigrationEnv`,
:func:`migration.envs.kinematics.integrate`: by default one explicit Euler step a decision):

    minimise   E = sum_k dt 1/2 |u_propel,k|^2          (k = 0 .. K - 1, K = T / dt)
    subject to x_{k+1} = x_k + dt (u_fluid(x_k, t_k) + u_propel,k)    (u_propel,k held over dt)
               |u_propel,k,i| <= propel_max            (each component, the agent's bound)
               x_k inside the domain                    (k = 1 .. K)
               |x_K - goal| < delta_0                  (arrival by step K)

The actions are unknowns, ``a_k = u_propel,k / propel_max = sin(z_k)``: the bound holds by
construction. The flow is a differentiable torch module (the double gyre analytically, a
recording through its space-time interpolation), so autograd gives every gradient. The goal and
the walls are inequality constraints of an augmented Lagrangian (:func:`augmented`), minimised
by a limited-memory BFGS of its own for every agent of the batch (:class:`Minimiser`,
:class:`Memory`, :func:`line_search`).

Collocation (:func:`collocate`): the positions are unknowns too, as the increments
``w_k = (x_{k+1} - x_k) / (propel_max dt)`` of the steps (``x_k = x_0 + propel_max dt
sum_{j<k} w_j``: a pull on a late position moves all earlier increments together, and an
increment is on the scale of an action), and the agent's step is an equality constraint of the
augmented Lagrangian at every step, the defect ``(x_{k+1} - step(x_k, t_k, u_propel,k)) /
(propel_max dt) = 0``, with the environment's own step (:func:`integrate`, its scheme and
sub-steps) applied to all K steps of all agents as one batch. One evaluation of the cost and
its gradient is so a handful of tensor operations whatever K, where a rollout is K sequential
steps; and the error of a step is not carried through the chaotic flow into all later ones,
so that restarts from different guesses reach the same optimum far more often. The increments
start as the rollout of the initial actions (no defect); the multipliers are updated and the
penalty stiffened every ``inner`` iterations.

Polish by direct shooting (:func:`shoot`): the actions alone, each evaluation a rollout step by
step, ``polish`` iterations, with the goal's and the walls' multipliers where the collocation
left them.

What is reported is never the penalised cost: controls are judged by their rollout with the
environment's rule (the first step that ends within delta_0 of the goal, no step outside the
domain before it, so an earlier arrival counts there): the initial guesses, the collocation's
actions at every update of the multipliers and at its end, every rollout of the polish. The
least energy of a rollout so judged feasible is kept, per restart (:class:`Best`).

Many problems (test episodes, arrival times) and many initial guesses per problem are one batch
of ``restarts x problems`` agents: one evaluation and one backward pass per line-search trial
serve them all, and every agent keeps its own curvature pairs and step lengths, so the
restarts do not interact.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import torch

from migration.agents.naive import episodes_of, naive_trajectories, trajectory_energies
from migration.envs import MigrationEnv, TaskParams
from migration.envs.kinematics import integrate
from migration.metrics import Trajectory


@dataclass(frozen=True)
class ShootingSettings:
    """How the least energy is searched for (module docstring)."""

    restarts: int = 16  # initial guesses per problem, the given ones included
    # L-BFGS steps of the collocation, one batched evaluation of all K steps a trial each
    iterations: int = 300
    polish: int = 10  # L-BFGS steps of direct shooting after it, one rollout a trial each
    memory: int = 30  # curvature pairs L-BFGS keeps
    # the augmented Lagrangian: the penalty's weight (a miss of one delta_0, or a defect of one
    # step's full propulsion, against the energy of the actions, sum 1/2 |a_k|^2), multiplied by
    # penalty_growth after every `inner` collocation iterations (None: 50, at most half of
    # them), at most penalty_end; the multipliers updated then too
    penalty_start: float = 10.0
    penalty_growth: float = 2.0
    penalty_end: float = 100.0
    inner: int | None = None
    margin: float = 1e-3  # the penalties aim this fraction of delta_0 inside every constraint
    modes: int = 4  # Fourier modes of a random initial guess
    agreement: float = 0.02  # restarts within this fraction of the best energy agree with it
    seed: int = 0

    def check(self) -> None:
        """Refuse a setting out of range, by name (before any work)."""
        from migration.checks import require

        require(1 <= self.restarts <= 4096, "restarts", self.restarts, "an integer in 1..4096")
        require(1 <= self.iterations <= 100_000, "iterations", self.iterations, "1..100000")
        require(0 <= self.polish <= 100_000, "polish", self.polish, "0..100000")
        require(1 <= self.memory <= 100, "memory", self.memory, "an integer in 1..100")
        require(
            self.inner is None or 1 <= self.inner <= 100_000,
            "inner",
            self.inner,
            "None or an integer in 1..100000",
        )
        require(1 <= self.penalty_growth <= 100, "penalty_growth", self.penalty_growth, "1..100")
        require(
            0 < self.penalty_start <= self.penalty_end <= 1e12,
            "penalty_start",
            self.penalty_start,
            "0 < penalty_start <= penalty_end <= 1e12",
        )
        require(0 <= self.margin < 0.5, "margin", self.margin, "0 <= margin < 0.5")
        require(0 <= self.modes <= 64, "modes", self.modes, "an integer in 0..64")
        require(0 < self.agreement < 1, "agreement", self.agreement, "0 < agreement < 1")


@dataclass
class ShootingResult:
    """The least energy found for each of M problems over R restarts.

    ``energy[m]`` is the least E_propel of a feasible rollout of problem m (NaN: none found),
    reached at step ``steps[m]`` by the actions ``actions[m, :steps[m]]`` in [-1, 1];
    ``restart_energy[m, r]`` is restart r's own best (NaN: never feasible), ``agreement[m]``
    the share of restarts within ``settings.agreement`` of the best.
    """

    energy: torch.Tensor  # [M] float64
    steps: torch.Tensor  # [M] int64, the arrival step of the best rollout (0: none)
    actions: torch.Tensor  # [M, K, 2]
    restart_energy: torch.Tensor  # [M, R] float64
    agreement: torch.Tensor  # [M] float64
    history: list[dict[str, float]]  # per iteration: penalty weight, feasible share

    @property
    def feasible(self) -> torch.Tensor:
        return torch.isfinite(self.energy)


def naive_guess(env: MigrationEnv, steps: torch.Tensor) -> torch.Tensor:
    """The naive agent's actions ``[M, K, 2]`` for each of the M agents of ``env`` arriving at
    its own step ``steps[m]`` (:func:`migration.agents.naive.naive_trajectories`), clipped to
    the bound; its steps past ``steps[m]`` repeat the last."""
    state = env.release_state()
    times = [int(k) * env.task.dt for k in steps.tolist()]
    offsets = state["flow_time_offset"][:, 0].tolist()
    starts, goals = state["position"], state["goal"]
    naive = naive_trajectories(env.flow, starts, goals, times, env.task.dt, offsets)
    return padded_actions([ep["propel_velocity"] / env.task.propel_max for ep in naive], steps)


def padded_actions(sequences: list[torch.Tensor], steps: torch.Tensor) -> torch.Tensor:
    """Action sequences ``[K_m, 2]`` as one ``[M, max K, 2]`` in [-1, 1], each cut or padded
    (its last action repeated) to ``steps[m]`` and beyond."""
    longest = int(steps.max())
    out = torch.zeros(len(sequences), longest, 2)
    for m, sequence in enumerate(sequences):
        k = min(len(sequence), longest)
        out[m, :k] = sequence[:k].float()
        out[m, k:] = sequence[k - 1].float() if k else 0.0
    return out.clamp(-1.0, 1.0)


def random_guesses(count: int, steps: int, modes: int, generator: torch.Generator) -> torch.Tensor:
    """``count`` smooth random action sequences ``[count, steps, 2]`` in (-1, 1): the sine of a
    constant uniform in [-pi/2, pi/2] plus ``modes`` Fourier modes of amplitude ~ N(0, 0.5 /
    mode) (few actions at the bound, where the sine is flat)."""
    constant = math.pi * (torch.rand(count, 1, 2, generator=generator) - 0.5)  # [count, 1, 2]
    phase = torch.arange(steps) / max(steps, 1)  # [K] in [0, 1)
    m = torch.arange(1, modes + 1)  # [modes]
    angle = 2 * math.pi * m[:, None] * phase[None]  # [modes, K]
    cos_amp, sin_amp = (
        torch.randn(2, count, modes, 2, generator=generator) * 0.5 / m[None, :, None]
    )  # [count, modes, 2] each
    wave = torch.einsum("cmi,mk->cki", cos_amp, angle.cos()) + torch.einsum(
        "cmi,mk->cki", sin_amp, angle.sin()
    )
    return torch.sin(constant + wave)


def least_energy(
    env: MigrationEnv,
    steps: torch.Tensor,
    settings: ShootingSettings,
    guesses: list[torch.Tensor] = (),
    progress: Callable[[int, dict[str, float]], None] | None = None,
) -> ShootingResult:
    """The least propulsion energy of each of the M agents of ``env`` (each at its own start,
    goal and flow time, as the environment releases them) arriving by its own step
    ``steps[m]`` (arrival time ``steps[m] * dt``), over ``settings.restarts`` initial guesses
    per agent: the ``guesses`` given (each ``[M, K', 2]`` in [-1, 1], e.g. :func:`naive_guess`
    or a policy's actions) first, then :func:`random_guesses`. ``progress(i, record)`` is called
    after every iteration, of the collocation (``i < settings.iterations``), then of the
    polish."""
    settings.check()
    restarts = settings.restarts
    if len(guesses) > restarts:
        raise ValueError(f"restarts={restarts} is not allowed: at least the {len(guesses)} guesses")
    problems = env.num_agents
    steps = steps.to(torch.int64).cpu()  # [M]
    if len(steps) != problems or int(steps.min()) < 1:
        raise ValueError(f"steps={steps.tolist()} is not allowed: one step >= 1 per agent")
    longest = int(steps.max())
    batch_env = replicated(env, restarts)  # agent r * M + m: restart r of problem m
    device = batch_env.device

    generator = torch.Generator().manual_seed(settings.seed)
    initial = [padded_actions(list(g), steps) for g in guesses]  # each [M, K, 2]
    count = restarts - len(initial)
    random = random_guesses(count * problems, longest, settings.modes, generator)
    actions = torch.cat([*(g[None] for g in initial), random.view(count, problems, longest, 2)])
    batch = restarts * problems
    # the unknowns z [B, 2K], actions a = sin(z): the bound holds by construction
    z = torch.asin(actions.reshape(batch, -1).clamp(-0.99, 0.99)).to(device)
    horizon = steps.repeat(restarts).to(device)  # [B]: each agent's arrival step
    best = Best(batch, longest, device)
    multipliers = Multipliers.zero(batch, longest, device)
    weight = settings.penalty_start
    inner = settings.inner or max(1, min(50, settings.iterations // 2))
    energy_unit = batch_env.task.e_max * batch_env.task.dt  # E / energy_unit = sum 1/2 |a_k|^2

    def judge(z: torch.Tensor) -> Rollout:
        """The rollout of the actions ``sin(z)`` by the environment's rule, the best kept."""
        with torch.no_grad():
            rollout = shoot(batch_env, torch.sin(z).view(batch, longest, 2), horizon, 0.0)
        best.update(rollout, horizon)
        return rollout

    # collocation: the unknowns [B, 4K], z then the increments w of the initial rollout
    release = batch_env.release_state()
    start = release["position"][:, None]  # [B, 1, 2]
    path = judge(z).path  # [B, K, 2]
    increments = torch.diff(torch.cat([start, path], 1), dim=1) / step_length(batch_env.task)

    def collocation_terms(unknowns: torch.Tensor) -> Collocation:
        """The collocation's terms at the unknowns ``[B, 4K]``: z, then w."""
        z, w = unknowns.view(batch, 2, longest, 2).unbind(1)  # [B, K, 2] each
        return collocate(batch_env, release, torch.sin(z), w, horizon, settings.margin)

    def collocation_cost(unknowns: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The augmented Lagrangian of each agent ``[B]`` at the collocation's unknowns and its
        gradient ``[B, 4K]``."""
        unknowns = unknowns.detach().requires_grad_(True)
        terms = collocation_terms(unknowns)
        cost = terms.cost_energy / energy_unit + multipliers.penalty(terms, weight)
        (gradient,) = torch.autograd.grad(cost.sum(), unknowns)
        return cost.detach(), gradient

    def shooting_cost(z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The augmented Lagrangian of each agent ``[B]`` at ``z`` through the rollout and its
        gradient ``[B, 2K]``; the rollout is judged by the environment's rule, the best kept."""
        z = z.detach().requires_grad_(True)
        rollout = shoot(batch_env, torch.sin(z).view(batch, longest, 2), horizon, settings.margin)
        cost = rollout.cost_energy / energy_unit + multipliers.penalty(rollout, weight)
        (gradient,) = torch.autograd.grad(cost.sum(), z)
        best.update(rollout, horizon)
        return cost.detach(), gradient

    history = []

    def record(i: int) -> None:
        entry = {
            "iteration": i,
            "penalty": weight,
            "feasible_share": float(torch.isfinite(best.energy).double().mean()),
        }
        history.append(entry)
        if progress is not None:
            progress(i, entry)

    unknowns = torch.cat([z, increments.reshape(batch, -1)], 1)
    collocation = Minimiser(collocation_cost, unknowns, settings.memory)
    for i in range(settings.iterations):
        collocation.step()
        if (i + 1) % inner == 0 or i + 1 == settings.iterations:
            judge(collocation.x[:, : 2 * longest])
        if (i + 1) % inner == 0:  # the multipliers' update, then a stiffer penalty
            with torch.no_grad():
                multipliers = multipliers.updated(collocation_terms(collocation.x), weight)
            weight = min(weight * settings.penalty_growth, settings.penalty_end)
            collocation.restart()
        record(i)
    if settings.polish:  # the goal's and the walls' multipliers as the collocation left them
        polish = Minimiser(shooting_cost, collocation.x[:, : 2 * longest], settings.memory)
        for i in range(settings.polish):
            polish.step()
            record(settings.iterations + i)
    return summarise(best.energy, best.steps, best.actions, restarts, problems, settings, history)


@dataclass
class Multipliers:
    """The augmented Lagrangian's multipliers of B agents: of the goal's constraint ``[B]``,
    the walls' ``[B, K, 4]`` (both >= 0) and the collocation's defects ``[B, K, 2]``."""

    goal: torch.Tensor
    walls: torch.Tensor
    defects: torch.Tensor

    @classmethod
    def zero(cls, batch: int, steps: int, device: torch.device) -> Multipliers:
        return cls(
            goal=torch.zeros(batch, device=device),
            walls=torch.zeros(batch, steps, 4, device=device),
            defects=torch.zeros(batch, steps, 2, device=device),
        )

    def penalty(self, terms: Rollout | Collocation, weight: float) -> torch.Tensor:
        """The augmented-Lagrangian terms of each agent ``[B]`` (a rollout has no defects)."""
        total = augmented(terms.goal_gap, self.goal, weight)
        total = total + augmented(terms.wall_gap, self.walls, weight).sum((1, 2))
        if isinstance(terms, Collocation):
            defects = terms.defect
            total = total + (self.defects * defects + weight / 2 * defects.square()).sum((1, 2))
        return total

    def updated(self, terms: Collocation, weight: float) -> Multipliers:
        """The multipliers' update at the collocation's terms ``terms``."""
        return Multipliers(
            goal=(self.goal + weight * terms.goal_gap.detach()).clamp(min=0),
            walls=(self.walls + weight * terms.wall_gap.detach()).clamp(min=0),
            defects=self.defects + weight * terms.defect.detach(),
        )


class Best:
    """The least-energy feasible rollout of each of B agents so far."""

    def __init__(self, batch: int, steps: int, device: torch.device):
        self.energy = torch.full((batch,), math.inf, dtype=torch.float64, device=device)  # [B]
        self.steps = torch.zeros(batch, dtype=torch.int64, device=device)  # [B]
        self.actions = torch.zeros(batch, steps, 2, device=device)  # [B, K, 2]

    @torch.no_grad()
    def update(self, rollout: Rollout, horizon: torch.Tensor) -> None:
        energy, arrival = rollout.first_arrival(horizon)
        better = energy < self.energy
        self.energy = torch.where(better, energy, self.energy)
        self.steps = torch.where(better, arrival, self.steps)
        self.actions[better] = rollout.actions[better]


class Minimiser:
    """L-BFGS of B independent problems, the rows of ``evaluate`` (the cost ``[B]`` and its
    gradient ``[B, D]`` at ``x`` ``[B, D]``), a step per :meth:`step`. A row that found no
    decrease along its steepest descent rests: from the same point the same search would fail
    the same way, until :meth:`restart` (the cost has changed)."""

    def __init__(
        self,
        evaluate: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]],
        x: torch.Tensor,
        memory: int,
    ):
        self.evaluate = evaluate
        self.x = x  # [B, D]
        self.size = memory
        self.restart()

    def restart(self) -> None:
        """The cost has changed: its value and gradient anew, no curvature pairs (stale), every
        row searching again."""
        self.cost, self.gradient = self.evaluate(self.x)  # [B], [B, D]
        self.memory = Memory(self.size)
        self.active = torch.ones(len(self.x), dtype=torch.bool, device=self.x.device)  # [B]

    def step(self) -> None:
        """One iteration of every row still searching."""
        if not self.active.any():
            return
        direction = self.memory.direction(self.gradient)  # [B, D]
        self.x, self.cost, self.gradient, moved = line_search(
            self.evaluate, self.x, self.cost, self.gradient, direction, self.active
        )
        self.memory.add(moved, self.gradient)
        stuck = ~moved.any(1)  # [B]
        self.active &= ~(stuck & self.memory.steepest)
        self.memory.forget(stuck)  # no decrease along its direction: steepest descent next


class Memory:
    """Limited-memory BFGS of B independent problems at once: each row its own curvature
    pairs (s = step, y = change of gradient) and its own scalars; a pair of non-positive
    curvature is kept with weight 0 (no effect on its row)."""

    def __init__(self, size: int):
        self.size = size
        self.pairs: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []  # s, y, rho
        self.gradient: torch.Tensor | None = None
        self.steepest: torch.Tensor | None = None  # [B] bool: the last direction was steepest

    def direction(self, gradient: torch.Tensor) -> torch.Tensor:
        """``-H g`` per row ``[B, D]`` (two-loop recursion; H0 = gamma I, gamma = s.y / y.y of
        the latest pair, else 1: the energy's Hessian in the actions is about one)."""
        self.gradient = gradient
        q = gradient.clone()
        alphas = []
        for s, y, rho in reversed(self.pairs):
            alpha = rho * (s * q).sum(1)  # [B]
            q -= alpha[:, None] * y
            alphas.append(alpha)
        gamma = torch.ones(len(q), device=q.device)
        if self.pairs:
            s, y, rho = self.pairs[-1]
            gamma = torch.where(rho > 0, (s * y).sum(1) / (y * y).sum(1).clamp(min=1e-30), 1.0)
        r = gamma[:, None] * q
        for (s, y, rho), alpha in zip(self.pairs, reversed(alphas), strict=True):
            beta = rho * (y * r).sum(1)
            r += s * (alpha - beta)[:, None]
        direction = -r
        # rows with no curvature yet, or not a descent direction: steepest descent, its
        # largest move FIRST_STEP
        fresh = (direction * gradient).sum(1) >= 0  # [B]
        if self.pairs:
            fresh |= torch.stack([rho for _, _, rho in self.pairs]).eq(0).all(0)
        else:
            fresh |= True
        self.steepest = fresh
        steepest = -FIRST_STEP * gradient / gradient.abs().amax(1, keepdim=True).clamp(min=1e-30)
        return torch.where(fresh[:, None], steepest, direction)

    def forget(self, rows: torch.Tensor) -> None:
        """Drop the curvature pairs of the ``rows`` ``[B]`` (bool)."""
        self.pairs = [(s, y, torch.where(rows, 0.0, rho)) for s, y, rho in self.pairs]

    def add(self, step: torch.Tensor, gradient: torch.Tensor) -> None:
        y = gradient - self.gradient
        curvature = (step * y).sum(1)  # [B]
        good = curvature > 1e-10 * step.norm(dim=1) * y.norm(dim=1)
        rho = torch.where(good, 1.0 / curvature.clamp(min=1e-30), 0.0)
        self.pairs = [*self.pairs, (step, y, rho)][-self.size :]


# moves of one unknown: radians of z, or steps of full propulsion of an increment w
FIRST_STEP = 0.1  # the largest move along the steepest descent
MAX_STEP = 1.0  # the longest move in one line-search trial
TRIALS = 12  # halvings of a line search before an agent stays where it is


def line_search(
    evaluate: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]],
    z: torch.Tensor,
    cost: torch.Tensor,
    gradient: torch.Tensor,
    direction: torch.Tensor,
    rows: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """A backtracking (Armijo) line search of each of the ``rows`` ``[B]`` (bool) along its
    ``direction``: the step starts at 1 (at most :data:`MAX_STEP` per unknown) and halves, row
    by row, until the cost falls by 1e-4 of the predicted decrease. Returns the new z, cost,
    gradient and the step taken ``[B, D]`` (zero for a row that found no decrease, or not
    searched)."""
    longest = direction.abs().amax(1).clamp(min=1e-30)  # [B]
    step = torch.clamp(MAX_STEP / longest, max=1.0)  # [B]
    slope = (gradient * direction).sum(1)  # [B], < 0
    pending = rows.clone()
    new_z, new_cost, new_gradient = z.clone(), cost.clone(), gradient.clone()
    for _ in range(TRIALS):
        trial = z + step[:, None] * direction
        trial_cost, trial_gradient = evaluate(torch.where(pending[:, None], trial, new_z))
        accept = pending & (trial_cost <= cost + 1e-4 * step * slope)
        new_z = torch.where(accept[:, None], trial, new_z)
        new_cost = torch.where(accept, trial_cost, new_cost)
        new_gradient = torch.where(accept[:, None], trial_gradient, new_gradient)
        pending &= ~accept
        if not pending.any():
            break
        step = torch.where(pending, step / 2, step)
    return new_z, new_cost, new_gradient, new_z - z


def augmented(gap: torch.Tensor, multiplier: torch.Tensor, weight: float) -> torch.Tensor:
    """The augmented-Lagrangian term of inequality constraints ``gap <= 0`` (elementwise):
    ``((multiplier + weight gap)_+^2 - multiplier^2) / (2 weight)``."""
    return ((multiplier + weight * gap).clamp(min=0).square() - multiplier.square()) / (2 * weight)


def summarise(
    best_energy: torch.Tensor,
    best_steps: torch.Tensor,
    best_actions: torch.Tensor,
    restarts: int,
    problems: int,
    settings: ShootingSettings,
    history: list[dict[str, float]],
) -> ShootingResult:
    """The best restart of each problem, and how many restarts agree with it."""
    per_restart = best_energy.view(restarts, problems).T.cpu()  # [M, R]
    best = per_restart.min(dim=1)  # values [M], indices [M]
    rows = best.indices * problems + torch.arange(problems)  # the agent of each best restart
    energy = torch.where(torch.isfinite(best.values), best.values, torch.nan)
    close = per_restart <= (1 + settings.agreement) * best.values[:, None]
    agreement = torch.where(torch.isfinite(best.values), close.double().mean(1), torch.nan)
    return ShootingResult(
        energy=energy,
        steps=best_steps.cpu()[rows],
        actions=best_actions.cpu()[rows],
        restart_energy=torch.where(torch.isfinite(per_restart), per_restart, torch.nan),
        agreement=agreement,
        history=history,
    )


def replicated(env: MigrationEnv, copies: int) -> MigrationEnv:
    """An environment of ``copies`` times the agents of ``env``, agent ``c * N + n`` released
    as agent n (same start, goal and flow-time offset), with no exploring starts."""
    return released(env, torch.arange(env.num_agents).repeat(copies))


def released(env: MigrationEnv, agents: torch.Tensor) -> MigrationEnv:
    """An environment of the agents ``agents`` ``[N']`` (indices, repeats allowed) of ``env``,
    each released as there (start, goal, flow-time offset), with no exploring starts."""
    state = env.release_state()
    agents = agents.to(state["position"].device)
    task = dataclasses.replace(env.task, random_start_fraction=0.0, release_time_span=0.0)
    return MigrationEnv(
        env.flow,
        task,
        len(agents),
        device=env.device,
        release_offsets=state["flow_time_offset"][agents, 0],
        release_pairs=(state["position"][agents], state["goal"][agents]),
    )


@dataclass
class Rollout:
    """B agents stepped through K actions: energies, the penalised cost's parts, outcomes."""

    actions: torch.Tensor  # [B, K, 2] the actions rolled out
    path: torch.Tensor  # [B, K, 2] the positions after step k + 1
    energy: torch.Tensor  # [B, K] E_propel after step k + 1
    cost_energy: torch.Tensor  # [B] E_propel at each agent's horizon (differentiable)
    goal_gap: torch.Tensor  # [B] (|x_K - goal| - (1 - margin) delta_0) / delta_0, <= 0 to meet
    wall_gap: torch.Tensor  # [B, K, 4] distance past each shrunk wall / delta_0, <= 0 inside
    distance: torch.Tensor  # [B, K] |x - goal| after step k + 1
    left: torch.Tensor  # [B, K] bool: outside the closed domain after step k + 1
    radius: float  # delta_0

    def first_arrival(self, horizon: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """By the environment's rule (an arrival is a step that ends inside the domain nearer
        than delta_0 to the goal; a step outside ends the episode): E_propel ``[B]`` at each
        agent's first arrival, if it is within ``horizon`` ``[B]`` and no step before it left
        the domain (else inf), and that step ``[B]`` (1-based; 0 for none)."""
        k = self.distance.shape[1]
        arrived = ~self.left & (self.distance < self.radius)  # [B, K]
        ended = arrived | self.left
        first = torch.where(ended.any(1), ended.long().argmax(1), k - 1)  # [B], 0-based
        rows = torch.arange(len(first), device=first.device)
        ok = arrived[rows, first] & (first + 1 <= horizon)
        energy = self.energy[rows, first].double()
        return torch.where(ok, energy, math.inf), torch.where(ok, first + 1, 0)


def shoot(
    env: MigrationEnv, actions: torch.Tensor, horizon: torch.Tensor, margin: float
) -> Rollout:
    """Roll the B agents of ``env`` through ``actions`` ``[B, K, 2]``, differentiably in the
    actions, with the environment's own kinematics (:func:`integrate`, its scheme and
    sub-steps; ``tests/test_least_energy.py`` holds the positions equal to the bit), and the
    constraints of arriving at step ``horizon[b]`` (:func:`goal_and_walls`)."""
    task = env.task
    state = env.release_state()
    pos, goal = state["position"], state["goal"]  # [B, 2]
    offset, t = state["flow_time_offset"], state["time"]  # [B, 1]: flow time offset + t
    u_propel = task.propel_max * actions.clamp(-1.0, 1.0)  # [B, K, 2]
    energy_k = propulsion_energy(task, u_propel)  # [B, K]
    positions, crossings = [], []
    for k in range(actions.shape[1]):
        pos, _, crossed = integrate(  # dx/dt = u_fluid + u_propel over dt, as the agent moves
            lambda x, flow_t: env.flow.velocity(x, flow_t.squeeze(-1)),
            env.flow.inside,
            pos,
            offset + t,
            u_propel[:, k],
            task.dt,
            task.integrator,
            task.substeps,
        )
        t = t + task.dt
        positions.append(pos)
        crossings.append(crossed)
    path = torch.stack(positions, 1)  # [B, K, 2]
    goal_gap, wall_gap = goal_and_walls(env, path, goal, horizon, margin)
    detached = path.detach()
    distance = (detached - goal[:, None]).norm(dim=-1)  # [B, K]
    left = ~env.flow.inside(detached.reshape(-1, 2)).view(detached.shape[:2])
    left |= torch.stack(crossings, 1)  # a wall crossed within a step, as the environment judges
    return Rollout(
        actions=actions.detach(),
        path=detached,
        energy=energy_k.detach(),
        cost_energy=energy_k.gather(1, (horizon - 1)[:, None])[:, 0],
        goal_gap=goal_gap,
        wall_gap=wall_gap,
        distance=distance,
        left=left,
        radius=task.arrival_radius,
    )


@dataclass
class Collocation:
    """The cost's parts of B agents at the collocation's unknowns (all differentiable)."""

    cost_energy: torch.Tensor  # [B] E_propel at each agent's horizon
    goal_gap: torch.Tensor  # [B] as Rollout.goal_gap, of the unknown position x_horizon
    wall_gap: torch.Tensor  # [B, K, 4] as Rollout.wall_gap, of the unknown positions
    defect: torch.Tensor  # [B, K, 2] x_{k+1} - step(x_k) / (propel_max dt); 0 past the horizon


def collocate(
    env: MigrationEnv,
    release: Mapping[str, torch.Tensor],
    actions: torch.Tensor,
    increments: torch.Tensor,
    horizon: torch.Tensor,
    margin: float,
) -> Collocation:
    """The collocation's terms of the B agents of ``env``, released as ``release``
    (:meth:`MigrationEnv.release_state`), at the actions ``[B, K, 2]`` in [-1, 1] and the
    increments ``[B, K, 2]`` of the positions in units of :func:`step_length`: the energy, the
    constraints of arriving at step ``horizon[b]`` (:func:`goal_and_walls`) and the defects of
    the environment's own step (:func:`integrate`), all K steps as one batch of B K agents."""
    task = env.task
    batch, steps, _ = actions.shape
    start, goal = release["position"], release["goal"]  # [B, 2]
    path = start[:, None] + step_length(task) * increments.cumsum(1)  # [B, K, 2]: x_1 .. x_K
    before = torch.cat([start[:, None], path[:, :-1]], 1)  # [B, K, 2]: x_0 .. x_{K-1}
    # the flow time of each step's start [B, K]: release offset + the agent's clock
    k = torch.arange(steps, device=actions.device)
    flow_time = release["flow_time_offset"] + (release["time"] + task.dt * k)
    u_propel = task.propel_max * actions  # [B, K, 2]
    after, _, _ = integrate(  # every step at once: B K agents, each through its own interval
        lambda x, flow_t: env.flow.velocity(x, flow_t.squeeze(-1)),
        env.flow.inside,
        before.reshape(-1, 2),
        flow_time.reshape(-1, 1),
        u_propel.reshape(-1, 2),
        task.dt,
        task.integrator,
        task.substeps,
    )
    defect = (path - after.view(batch, steps, 2)) / step_length(task)  # [B, K, 2]
    counted = k[None] < horizon[:, None]  # [B, K]: the steps up to each agent's horizon
    goal_gap, wall_gap = goal_and_walls(env, path, goal, horizon, margin)
    energy_k = propulsion_energy(task, u_propel)  # [B, K]
    return Collocation(
        cost_energy=energy_k.gather(1, (horizon - 1)[:, None])[:, 0],
        goal_gap=goal_gap,
        wall_gap=wall_gap,
        defect=torch.where(counted[..., None], defect, 0.0),
    )


def step_length(task: TaskParams) -> float:
    """The collocation's unit of length: one step of full propulsion, ``propel_max dt``."""
    return task.propel_max * task.dt


def propulsion_energy(task: TaskParams, u_propel: torch.Tensor) -> torch.Tensor:
    """E_propel ``[B, K]`` after each step of ``u_propel`` ``[B, K, 2]`` held over dt."""
    return (task.dt * (0.5 * u_propel.square().sum(-1))).cumsum(1)


def goal_and_walls(
    env: MigrationEnv, path: torch.Tensor, goal: torch.Tensor, horizon: torch.Tensor, margin: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """The constraints of the positions ``path`` ``[B, K, 2]`` after steps 1..K arriving at
    the ``goal`` ``[B, 2]`` at step ``horizon[b]``, in units of delta_0: the miss of the goal
    ``[B]``, ``|x_horizon - goal| / delta_0 - (1 - margin)``, and the distances past the walls
    of the domain shrunk by ``margin delta_0`` ``[B, K, 4]`` at steps 1..horizon (-1 after it),
    each <= 0 to hold."""
    radius = env.task.arrival_radius
    inset = margin * radius
    walls = torch.cat([inset - path, path - (env.domain - inset)], -1) / radius  # [B, K, 4]
    counted = torch.arange(1, path.shape[1] + 1, device=path.device)[None] <= horizon[:, None]
    at_horizon = path.gather(1, (horizon - 1)[:, None, None].expand(-1, 1, 2))[:, 0]  # [B, 2]
    goal_gap = ((at_horizon - goal).norm(dim=-1) - (1 - margin) * radius) / radius
    return goal_gap, torch.where(counted[..., None], walls, -1.0)


def trajectories(env: MigrationEnv, result: ShootingResult) -> list[Trajectory | None]:
    """The best rollout of each problem as a trajectory (the keys of
    :func:`migration.agents.naive.trajectory_energies`, up to its arrival step, with its
    ``release_time``, ``start`` and ``goal``); None where none was feasible."""
    state = env.release_state()
    start, goal = state["position"], state["goal"]
    offsets = state["flow_time_offset"][:, 0]
    time = state["time"][:, :1] + env.task.dt * torch.arange(result.actions.shape[1] + 1)[None]
    positions, fluid, propel = [start], [], []
    with torch.no_grad():
        for k in range(result.actions.shape[1]):
            state = env.advance_state(state, result.actions[:, k].to(env.device))
            positions.append(state["position"])
            fluid.append(state["fluid_velocity"])
            propel.append(state["propel_velocity"])
    batch = trajectory_energies(
        time, torch.stack(positions, 1), torch.stack(fluid, 1), torch.stack(propel, 1), env.task.dt
    )
    steps = [max(int(k), 1) for k in result.steps.tolist()]
    episodes = episodes_of({key: value.cpu() for key, value in batch.items()}, steps)
    out: list[Trajectory | None] = []
    for m, episode in enumerate(episodes):
        if not bool(result.feasible[m]):
            out.append(None)
            continue
        episode.update(release_time=float(offsets[m]), start=start[m].cpu(), goal=goal[m].cpu())
        out.append(episode)
    return out
