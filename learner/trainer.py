"""The online and target networks, the optimizer, and one gradient step."""
from __future__ import annotations

import copy

import torch
from torch import nn

from proto.messages import STACK, Batch
from proto.network import QNetwork

from .loss import batch_loss
from .settings import LearnerSettings, resolve_device


# Adam's fused kernel, not torch's default on the CPU (a loop over the parameters): less CPU
# per gradient step (docs/benchmarks.md, "`dino bench optimizer`").
ADAM_KERNEL = {"fused": True, "foreach": None}


def configure_torch(settings: LearnerSettings) -> None:
    """torch's settings for a training process, on the calling thread (and the threads it
    starts after): ``torch_threads`` CPU threads, and subnormal floats (below 1.2e-38) as
    zero, as TensorFlow has them on CPUs: trained on the game's frames, the gradient steps
    met enough of them to take measurably longer (docs/benchmarks-log.md, "Subnormal
    floats")."""
    torch.set_num_threads(settings.torch_threads)
    torch.set_flush_denormal(True)


class Trainer:
    """One gradient step per batch, by the rule, loss and clipping of the settings."""

    def __init__(self, settings: LearnerSettings, network: nn.Module | None = None) -> None:
        torch.manual_seed(settings.seed)
        self.settings = settings
        self.device = torch.device(resolve_device(settings.device))
        self.online = (network or QNetwork(settings.n_actions, settings.dueling)).to(self.device)
        self.target = copy.deepcopy(self.online)
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=settings.lr, **ADAM_KERNEL)
        self.updates = 0
        self.samples = 0
        self.last_q_mean = 0.0
        self.last_td = torch.zeros(0)

    def step(self, batch: Batch) -> float:
        """A step on a replay batch; returns the loss, and keeps ``last_td`` for priorities.

        n-step batches: R = sum_k gamma^k r_k over the ``steps`` taken, bootstrapped with
        gamma^steps from s', which starts ``steps`` frames after s.
        """
        dev, s = self.device, self.settings
        frames = torch.tensor(batch.frames, device=dev)  # decoded arrays are read-only
        steps = torch.tensor(batch.steps, device=dev).long()
        offsets = steps.view(-1, 1) + torch.arange(STACK, device=dev)
        next_obs = frames[torch.arange(len(batch), device=dev).unsqueeze(1), offsets]
        powers = s.gamma ** torch.arange(batch.n_step, device=dev, dtype=torch.float32)
        rewards = (torch.tensor(batch.rewards, device=dev) * powers).sum(dim=1)
        weights = None
        if batch.prioritized:
            # Importance sampling: w = (N P(i)) ** -beta, normalised by the largest.
            w = (batch.size * torch.tensor(batch.probs, device=dev)) ** -s.beta
            weights = w / w.max()
        return self.step_tensors(
            frames[:, :STACK], torch.tensor(batch.actions, device=dev), rewards,
            torch.tensor(batch.terminals, dtype=torch.float32, device=dev), next_obs,
            torch.tensor(batch.next_epsilons, device=dev), discounts=s.gamma ** steps.float(),
            weights=weights)

    def step_tensors(self, obs, actions, rewards, terminals, next_obs, next_epsilons,
                     discounts=None, weights=None) -> float:
        s = self.settings
        loss, q_mean, self.last_td = batch_loss(
            s.algo, self.online, self.target, s.gamma if discounts is None else discounts, obs,
            actions, rewards, terminals, next_obs, next_epsilons, loss=s.loss, weights=weights)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if s.max_grad_norm > 0:
            nn.utils.clip_grad_norm_(self.online.parameters(), s.max_grad_norm)
        self.optimizer.step()
        self.updates += 1
        self.samples += len(actions)
        self.last_q_mean = q_mean.item()
        if self.updates % s.target_sync == 0:
            self.target.load_state_dict(self.online.state_dict())
        return loss.item()

    def state_dict(self) -> dict:
        return {"online": self.online.state_dict(), "target": self.target.state_dict(),
                "optimizer": self.optimizer.state_dict(), "updates": self.updates,
                "samples": self.samples}

    def load_state_dict(self, state: dict) -> None:
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        # The kernel is this optimizer's, not the checkpoint's (which may predate it): the
        # saved groups name it, so the step counters are cast for it too.
        saved = state["optimizer"]
        self.optimizer.load_state_dict({**saved, "param_groups": [
            {**g, **ADAM_KERNEL} for g in saved["param_groups"]]})
        self.updates = state["updates"]
        self.samples = state["samples"]
