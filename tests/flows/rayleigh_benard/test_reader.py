"""RecordedFlow: exact at nodes and snapshots, linear between, walls, units, time range."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from migration.envs import MigrationEnv, TaskParams
from migration.flows.rayleigh_benard import RecordedFlow
from migration.flows.rayleigh_benard.reader import downsample

S, NY, NX, INTERVAL = 3, 4, 8, 0.5  # snapshots, nodes across H and L, free-fall times
H = 1.0 / NY  # node spacing


@pytest.fixture(scope="module")
def fields() -> tuple[torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(0)
    velocity = torch.randn(S, 2, NY, NX, generator=generator)
    temperature = torch.rand(S, NY, NX, generator=generator) - 0.5
    return velocity, temperature


@pytest.fixture(scope="module")
def flow(fields) -> RecordedFlow:
    return RecordedFlow(*fields, INTERVAL * torch.arange(S))


def node(i: float, j: float) -> list[float]:
    """Position of (fractional) node column i, row j: ((i + 1/2) h, (j + 1/2) h)."""
    return [(i + 0.5) * H, (j + 0.5) * H]


def at(points: list[list[float]]) -> torch.Tensor:
    return torch.tensor(points, dtype=torch.float32)


def times(n: int, t: float) -> torch.Tensor:
    return torch.full((n,), t)


def test_domain_and_range(flow, fields):
    assert (flow.length, flow.height) == (2.0, 1.0)
    assert flow.duration == pytest.approx(INTERVAL * (S - 1))
    assert flow.period is None
    assert flow.max_speed == pytest.approx(float(fields[0].norm(dim=1).max()))


def test_nodes_at_snapshot_times_read_the_stored_values(flow, fields):
    velocity, temperature = fields
    rows, cols = torch.meshgrid(torch.arange(NY), torch.arange(NX), indexing="ij")
    pos = torch.stack(((cols.flatten() + 0.5) * H, (rows.flatten() + 0.5) * H), dim=-1)
    for s in range(S):
        t = times(len(pos), s * INTERVAL)
        torch.testing.assert_close(flow.velocity(pos, t), velocity[s].flatten(1).T)
        torch.testing.assert_close(flow.temperature(pos, t), temperature[s].flatten())


@pytest.mark.parametrize("w", [0.5, 0.3])
def test_linear_between_nodes_in_x_y_and_between_snapshots_in_t(flow, fields, w):
    velocity, temperature = fields
    s, i, j = 1, 2, 1
    t = times(1, s * INTERVAL)
    x_between = flow.velocity(at([node(i + w, j)]), t)[0]
    torch.testing.assert_close(
        x_between, (1 - w) * velocity[s, :, j, i] + w * velocity[s, :, j, i + 1]
    )
    y_between = flow.temperature(at([node(i, j + w)]), t)[0]
    expected = (1 - w) * temperature[s, j, i] + w * temperature[s, j + 1, i]
    torch.testing.assert_close(y_between, expected)
    t_between = flow.velocity(at([node(i, j)]), times(1, (s + w) * INTERVAL))[0]
    expected = (1 - w) * velocity[s, :, j, i] + w * velocity[s + 1, :, j, i]
    torch.testing.assert_close(t_between, expected)


def test_velocity_is_zero_on_the_walls_and_linear_to_the_first_node(flow, fields):
    velocity, _ = fields
    generator = torch.Generator().manual_seed(1)
    along_x = torch.rand(16, generator=generator) * flow.length
    along_y = torch.rand(16, generator=generator)
    zeros, ones = torch.zeros(16), torch.ones(16)
    walls = torch.cat(
        (
            torch.stack((along_x, zeros), -1),  # bottom
            torch.stack((along_x, ones), -1),  # top
            torch.stack((zeros, along_y), -1),  # left
            torch.stack((2 * ones, along_y), -1),  # right
        )
    )
    t = torch.rand(len(walls), generator=generator) * flow.duration
    assert flow.velocity(walls, t).abs().max() < 1e-6
    # a quarter node spacing above the bottom wall: half the value of the first node
    quarter = at([[(3 + 0.5) * H, 0.25 * H]])
    torch.testing.assert_close(flow.velocity(quarter, times(1, 0.0))[0], 0.5 * velocity[0, :, 0, 3])


def test_temperature_on_the_walls_and_zero_gradient_at_the_sides(flow, fields):
    _, temperature = fields
    x = torch.linspace(0.0, 2.0, 9)
    bottom = flow.temperature(torch.stack((x, torch.zeros(9)), -1), times(9, 0.3))
    top = flow.temperature(torch.stack((x, torch.ones(9)), -1), times(9, 0.3))
    torch.testing.assert_close(bottom, torch.full((9,), 0.5))
    torch.testing.assert_close(top, torch.full((9,), -0.5))
    j = 2
    side = flow.temperature(at([[0.0, (j + 0.5) * H], [2.0, (j + 0.5) * H]]), times(2, 0.0))
    torch.testing.assert_close(side, temperature[0, j, [0, -1]])


def test_gradients_flow_to_positions_and_times(flow, fields):
    velocity, _ = fields
    s, i, j = 0, 2, 1
    pos = at([node(i + 0.4, j)]).requires_grad_()
    t = torch.tensor([0.2 * INTERVAL], requires_grad=True)
    u = flow.velocity(pos, t)[0, 0]
    du_dx, du_dt = torch.autograd.grad(u, (pos, t))
    # d/dx of the bilinear read at row j is the node difference over h (at t between s, s + 1)
    a = 0.8 * velocity[s, 0, j, i : i + 2] + 0.2 * velocity[s + 1, 0, j, i : i + 2]
    assert du_dx[0, 0] == pytest.approx(float((a[1] - a[0]) / H), rel=1e-4)
    b = 0.6 * velocity[:, 0, j, i] + 0.4 * velocity[:, 0, j, i + 1]
    assert du_dt[0] == pytest.approx(float((b[s + 1] - b[s]) / INTERVAL), rel=1e-4)
    assert torch.autograd.grad(flow.temperature(pos, t).sum(), pos)[0].abs().sum() > 0


def test_reading_outside_the_recording_is_refused(flow):
    pos = at([node(1, 1), node(2, 2)])
    for bad in ([0.0, flow.duration + 0.01], [-0.01, 0.5]):
        with pytest.raises(ValueError, match="outside the recording"):
            flow.velocity(pos, torch.tensor(bad))
    # within float rounding of the end: the end snapshot
    end = flow.velocity(pos, times(2, flow.duration))
    torch.testing.assert_close(flow.velocity(pos, times(2, flow.duration * (1 + 1e-5))), end)


def test_velocity_scale_changes_the_units(fields):
    k = 0.1
    base = RecordedFlow(*fields, INTERVAL * torch.arange(S))
    scaled = RecordedFlow(*fields, INTERVAL * torch.arange(S), velocity_scale=k)
    assert scaled.duration == pytest.approx(base.duration / k)
    assert scaled.max_speed == pytest.approx(k * base.max_speed)
    generator = torch.Generator().manual_seed(2)
    pos = torch.rand(32, 2, generator=generator) * torch.tensor([2.0, 1.0])
    t = torch.rand(32, generator=generator) * scaled.duration
    torch.testing.assert_close(scaled.velocity(pos, t), k * base.velocity(pos, k * t))
    torch.testing.assert_close(scaled.temperature(pos, t), base.temperature(pos, k * t))
    with pytest.raises(ValueError, match="outside the recording"):
        scaled.velocity(pos[:1], torch.tensor([1.01 * scaled.duration]))


def test_no_read_is_faster_than_max_speed(flow):
    generator = torch.Generator().manual_seed(3)
    pos = torch.rand(4096, 2, generator=generator) * torch.tensor([2.0, 1.0])
    t = torch.rand(4096, generator=generator) * flow.duration
    assert flow.velocity(pos, t).norm(dim=-1).max() <= flow.max_speed * (1 + 1e-6)


def test_dtype_follows_the_positions_and_buffers_stay_float32(flow):
    pos = at([node(1, 1)]).double()
    assert flow.velocity(pos, times(1, 0.1).double()).dtype == torch.float64
    assert flow.velocity_nodes.dtype == torch.float32


def test_half_precision_snapshots_are_read_as_float32(fields):
    velocity, temperature = fields
    flow = RecordedFlow(velocity.half(), temperature.half(), INTERVAL * torch.arange(S))
    assert flow.velocity_nodes.dtype == torch.float32
    u = flow.velocity(at([node(0, 0)]), times(1, 0.0))[0]
    torch.testing.assert_close(u, velocity[0, :, 0, 0].half().float())


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_reads_on_cuda_match_the_cpu(flow):
    gpu = RecordedFlow(
        flow.velocity_nodes[0, :, :, 1:-1, 1:-1].transpose(0, 1).cpu(),
        flow.temperature_nodes[0, 0, :, 1:-1, 1:-1].cpu(),
        INTERVAL * torch.arange(S),
    ).to("cuda")
    assert gpu.velocity_nodes.is_cuda
    pos, t = at([node(1.3, 2.2)]), times(1, 0.7)
    torch.testing.assert_close(gpu.velocity(pos.cuda(), t.cuda()).cpu(), flow.velocity(pos, t))


def test_refuses_non_uniform_or_too_few_snapshots(fields):
    velocity, temperature = fields
    with pytest.raises(ValueError, match="uniform"):
        RecordedFlow(velocity, temperature, torch.tensor([0.0, 0.5, 1.2]))
    with pytest.raises(ValueError, match=">= 2 snapshots"):
        RecordedFlow(velocity[:1], temperature[:1], torch.tensor([0.0]))


def test_check_env_specs_with_times_inside_the_recording(flow):
    dt, t_max = 0.05, 0.5
    assert t_max <= flow.duration
    task = TaskParams(start=(1.5, 0.8), goal=(0.25, 0.8), propel_max=0.02, dt=dt, t_max=t_max)
    env = MigrationEnv(flow, task, num_agents=4)
    check_env_specs(env)
    rollout = env.rollout(max_steps=3 * round(t_max / dt), break_when_any_done=False)
    assert float(rollout["next", "time"].max()) <= t_max + 1e-4 <= flow.duration


def test_downsampling_keeps_the_value_at_each_coarse_node():
    y, x = torch.meshgrid(torch.arange(8) + 0.5, torch.arange(16) + 0.5, indexing="ij")
    linear = 3 * x - 2 * y  # exact under bilinear interpolation
    coarse = downsample(linear, 4)
    yc, xc = torch.meshgrid(4 * (torch.arange(2) + 0.5), 4 * (torch.arange(4) + 0.5), indexing="ij")
    torch.testing.assert_close(coarse, 3 * xc - 2 * yc)
