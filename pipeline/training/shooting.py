"""Free window starts (multiple shooting) for the output error from observations.

With ``--window-starts free`` (the default under ``--observations q``) each training window starts from a
state that is a parameter, fitted with the weights (Forgione and Piga 2021, truncated simulation error),
instead of from the smoothing differentiator's estimate, whose q' error otherwise dominates short windows.
The training trajectories are cut at fixed records, the nodes t_j = j S (S = ``--rollout-steps``, the
longest window), so that every start is a persistent parameter: ``StartTable`` holds each node's (q, q')
in units of the state's scale, started at the smoother's estimate there (``sensors.smoothed_states``), and
the optimiser moves it at its own learning rate (``--start-lr``). A window of k <= S records starts at a
node, in the learner's own coordinates (``Learner.state_from_velocity``); once the curriculum reaches S,
each window ends where the next begins, and the state its rollout reaches there is tied to that node's
free start by the continuity term (``learners.shooting_loss``, weighted by ``--continuity-weight``).
Where both terms vanish the windows join into one trajectory of the learner through the observations.
"""

from __future__ import annotations

import torch
from torch import nn

from pipeline import learners
from pipeline.learners.scales import floored_std
from pipeline.records.run import FreeStarts
from pipeline.training.splits import Trajectories

RESIDUAL_CHUNK = 1024  # windows per rollout when the whole table's residuals are measured


class StartParameters(nn.Module):
    """Window starts that are parameters (multiple shooting): (..., width) states held in units of ``scale``,
    started at ``states``, each moved by the optimiser at the starts' own learning rate.

    Only ``table`` is in the state dict; what it started from and the scale are rebuilt with the module.
    """

    scale: torch.Tensor
    estimate: torch.Tensor

    def __init__(self, states: torch.Tensor, scale: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("scale", scale, persistent=False)
        self.register_buffer("estimate", states.detach() / scale, persistent=False)
        self.table = nn.Parameter(self.estimate.clone())

    def all(self) -> torch.Tensor:
        """Every start in physical units."""
        return self.table * self.scale

    def moved(self) -> torch.Tensor:
        """How far each start moved from where it started, in physical units."""
        return (self.table - self.estimate) * self.scale


class StartTable(StartParameters):
    """The free starts of a training split: (N, J, 2n) states (q, q') / scale at the records 0, S, 2S, ... <= T - 1,
    started at the smoother's estimate there."""

    records: torch.Tensor

    def __init__(self, data: Trajectories, every: int) -> None:
        N, T, width = data.x.shape
        if not 1 <= every < T:
            raise ValueError(f"free window starts every {every} records: expected 1 to {T - 1} (the trajectories' "
                             f"{T} records)")
        flat = data.x.reshape(-1, width).detach().cpu().double().numpy()
        # q and q' each floored against their own group, as the learners' scales are (fit_scales)
        n = data.n
        like = dict(dtype=data.x.dtype, device=data.x.device)
        scale = torch.cat([torch.as_tensor(s, **like) for s in (floored_std(flat[:, :n]), floored_std(flat[:, n:]))])
        records = torch.arange(0, T, every, device=data.x.device)
        super().__init__(data.x[:, records], scale)
        self.n, self.every, self.length = n, int(every), T
        self.register_buffer("records", records, persistent=False)

    @property
    def nodes(self) -> int:
        """Start records per trajectory."""
        return len(self.records)

    def usable(self, k: int) -> int:
        """How many of each trajectory's first nodes start a window of ``k`` records inside the trajectory."""
        return (self.length - 1 - k) // self.every + 1

    def draw(self, k: int, size: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """Random windows of ``k`` records from the nodes: their trajectories and nodes, (size,) each."""
        if not 1 <= k <= self.every:
            raise ValueError(f"a window from the free starts spans 1 to {self.every} records, got {k}")
        device = self.table.device
        b = torch.randint(self.table.shape[0], (size,), generator=gen).to(device)
        j = torch.randint(self.usable(k), (size,), generator=gen).to(device)
        return b, j

    def velocity_state(self, b: torch.Tensor, j: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(q, q') in physical units (rad, rad/s) at nodes ``j`` of trajectories ``b``, (len(b), n) each."""
        x = self.table[b, j] * self.scale
        return x[:, : self.n], x[:, self.n :]

    def state(self, model: learners.Learner, b: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
        """The learner's own state at those nodes, (len(b), 2n)."""
        return model.state_from_velocity(*self.velocity_state(b, j))


def free_start_loss(model: learners.Learner, starts: StartTable, data: Trajectories, k: int, size: int,
                    gen: torch.Generator, dt: float) -> tuple[torch.Tensor, torch.Tensor | None]:
    """(output error, continuity or None) of ``size`` random windows of ``k`` records from the free starts; the
    continuity term is there once the windows reach the next node (k = S)."""
    b, j = starts.draw(k, size, gen)
    t = starts.records[j][:, None] + torch.arange(k + 1, device=b.device)[None]
    x_next = starts.state(model, b, j + 1) if k == starts.every else None
    return learners.shooting_loss(model, starts.state(model, b, j), data.u[b[:, None], t[:, :-1]],
                                  data.q_obs[b[:, None], t[:, 1:]], dt, x_next)


@torch.no_grad()
def residuals(model: learners.Learner, starts: StartTable, data: Trajectories, dt: float) -> FreeStarts:
    """The continuity of the whole table under ``model`` (every window of S records that ends at the next node),
    and how far the starts moved from the smoother's estimate: run.json's record of them."""
    model.eval()
    k, n = starts.every, starts.n
    usable = starts.usable(k)
    b, j = (v.reshape(-1) for v in torch.meshgrid(torch.arange(starts.table.shape[0], device=starts.table.device),
                                                  torch.arange(usable, device=starts.table.device), indexing="ij"))
    squares, q_squares = [], []
    for lo in range(0, len(b), RESIDUAL_CHUNK):
        bb, jj = b[lo : lo + RESIDUAL_CHUNK], j[lo : lo + RESIDUAL_CHUNK]
        t = starts.records[jj][:, None] + torch.arange(k, device=bb.device)[None]
        end = learners.rollout(model, starts.state(model, bb, jj), data.u[bb[:, None], t], dt)[:, -1]
        error = end - starts.state(model, bb, jj + 1)
        squares.append(((error / model.state_scale()) ** 2).mean(-1))
        q_squares.append((error[:, :n] ** 2).mean(-1))
    moved = starts.moved()
    rms = lambda v: float(torch.sqrt(v.mean()))  # noqa: E731
    return FreeStarts(nodes=starts.table.shape[0] * starts.nodes, every=k,
                      continuity=float(torch.cat(squares).mean()), continuity_q_rms=rms(torch.cat(q_squares)),
                      moved_q_rms=rms(moved[..., :n] ** 2), moved_qdot_rms=rms(moved[..., n:] ** 2))
