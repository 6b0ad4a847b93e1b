import pytest
import torch

from learner import checkpoint
from learner.fleet import _ActorCount
from learner.settings import LearnerSettings
from learner.trainer import Trainer
from proto.messages import Weights, decode


def _trained(settings: LearnerSettings) -> Trainer:
    return _trained_on(Trainer(settings))


def _trained_on(trainer: Trainer) -> Trainer:
    """Three steps on the same batches for every trainer."""
    gen = torch.Generator().manual_seed(0)
    for _ in range(3):
        obs = torch.randint(0, 256, (4, 4, 80, 80), dtype=torch.uint8, generator=gen)
        trainer.step_tensors(obs, torch.tensor([0, 1, 0, 1]), torch.full((4,), 0.1),
                             torch.zeros(4), obs, torch.full((4,), 0.05))
    return trainer


def test_round_trip_restores_everything(tmp_path):
    settings = LearnerSettings(device="cpu", seed=1)
    trainer = _trained(settings)
    checkpoint.save(tmp_path, trainer, weights_version=9, fleet={"episodes": 4})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["learner.pt", "weights.msgpack"]

    fresh = Trainer(LearnerSettings(device="cpu", seed=2))
    rest = checkpoint.load(tmp_path, fresh)
    assert rest["weights_version"] == 9 and rest["fleet"] == {"episodes": 4}
    assert fresh.updates == 3 and fresh.samples == 12
    for a, b in zip(trainer.online.parameters(), fresh.online.parameters()):
        assert torch.equal(a, b)
    for a, b in zip(trainer.target.parameters(), fresh.target.parameters()):
        assert torch.equal(a, b)
    assert fresh.optimizer.state_dict()["state"].keys() == trainer.optimizer.state_dict()["state"].keys()
    weights = decode((tmp_path / "weights.msgpack").read_bytes(), Weights)
    assert weights.version == 9 and weights.arch == trainer.online.arch


def test_a_checkpoint_of_the_per_parameter_adam_resumes_on_the_fused_kernel(tmp_path):
    """A checkpoint whose optimizer stepped with torch's default CPU kernel (checkpoints
    before the learner used the fused one): the resumed learner steps fused, from the same
    moments, as the checkpoint's own kernel would have."""
    settings = LearnerSettings(device="cpu", seed=1)
    trainer = Trainer(settings)
    trainer.optimizer = torch.optim.Adam(trainer.online.parameters(), lr=settings.lr, foreach=False)
    trainer = _trained_on(trainer)
    checkpoint.save(tmp_path, trainer, weights_version=3, fleet={})
    fresh = Trainer(LearnerSettings(device="cpu", seed=2))
    checkpoint.load(tmp_path, fresh)
    assert all(g["fused"] for g in fresh.optimizer.param_groups)
    for a, b in zip(trainer.optimizer.state_dict()["state"].values(),
                    fresh.optimizer.state_dict()["state"].values()):
        assert torch.equal(a["exp_avg"], b["exp_avg"]) and torch.equal(a["exp_avg_sq"], b["exp_avg_sq"])
        assert float(a["step"]) == float(b["step"]) == 3
    _trained_on(trainer), _trained_on(fresh)  # three more steps on each kernel
    for a, b in zip(trainer.online.parameters(), fresh.online.parameters()):
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-6)


def test_missing_corrupt_and_foreign_checkpoints(tmp_path):
    trainer = Trainer(LearnerSettings(device="cpu"))
    with pytest.raises(checkpoint.CheckpointError, match="without --resume"):
        checkpoint.load(tmp_path, trainer)
    checkpoint.save(tmp_path, trainer, 1, {})
    (tmp_path / "learner.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(checkpoint.CheckpointError, match="unreadable"):
        checkpoint.load(tmp_path, trainer)
    checkpoint.save(tmp_path, Trainer(LearnerSettings(device="cpu", dueling=not trainer.settings.dueling)), 1, {})
    with pytest.raises(checkpoint.CheckpointError, match="--dueling"):
        checkpoint.load(tmp_path, trainer)


def test_actor_counts_survive_restarts():
    count = _ActorCount()
    for incarnation, steps in ((1, 10), (1, 50), (2, 5), (2, 20), (1, 60)):
        count.report(incarnation, steps)  # restarted after 50; (1, 60) is a late status
    assert count.total == 70
    # After a learner restart, from its checkpoint:
    kept_running = _ActorCount(*count.carried())
    kept_running.report(2, 25)
    assert kept_running.total == 75
    restarted = _ActorCount(*count.carried())
    restarted.report(3, 3)
    assert restarted.total == 73
    # A restart that reports more steps than it had before is still a restart.
    restarted.report(4, 100)
    assert restarted.total == 173
