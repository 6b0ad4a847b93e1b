"""The actor's numpy forward pass gives the Q-values torch gives, for every architecture."""
import numpy as np
import pytest
import torch

from actor.inference import GreedyQ
from proto.network import QNetwork, WeightsMismatch, architecture_id


def _arrays(net):
    return {k: v.numpy() for k, v in net.state_dict().items()}


def _stacks(rng, n):
    binary = rng.integers(0, 2, (n, 4, 80, 80), dtype=np.uint8) * 255
    grey = rng.integers(0, 256, (n, 4, 80, 80), dtype=np.uint8)
    return np.concatenate([binary, grey, np.zeros((1, 4, 80, 80), np.uint8)])


@pytest.mark.parametrize("n_actions", [2, 3])
@pytest.mark.parametrize("dueling", [False, True])
def test_equals_torch(n_actions, dueling):
    torch.manual_seed(n_actions + 10 * dueling)
    net = QNetwork(n_actions, dueling).eval()
    with torch.no_grad():  # biases away from zero, so every layer's bias is exercised
        for p in net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    greedy = GreedyQ(_arrays(net))
    stacks = _stacks(np.random.default_rng(0), 8)
    with torch.no_grad():
        expected = net(torch.from_numpy(stacks)).numpy()
    got = np.stack([greedy.q_values(s) for s in stacks])
    assert got.shape == (len(stacks), n_actions)
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-5)
    assert [greedy(s) for s in stacks] == list(expected.argmax(axis=1))


def test_takes_a_non_contiguous_stack():
    net = QNetwork(2).eval()
    stack = _stacks(np.random.default_rng(1), 1)[1]
    view = np.asfortranarray(stack)
    greedy = GreedyQ(_arrays(net))
    np.testing.assert_allclose(greedy.q_values(view), greedy.q_values(stack))


@pytest.mark.parametrize("n_actions", [2, 3])
@pytest.mark.parametrize("dueling", [False, True])
def test_network_for_each_architecture_id(n_actions, dueling):
    net = QNetwork.for_arch(architecture_id(n_actions, dueling))
    assert (net.n_actions, net.dueling) == (n_actions, dueling)


@pytest.mark.parametrize("arch", ["", "nature-cnn", "mlp-a2", "nature-cnn-4x80x80-a", "dueling-x",
                                  "nature-cnn-4x84x84-a2", "fancy-nature-cnn-4x80x80-a2"])
def test_unknown_architecture_ids_are_refused(arch):
    with pytest.raises(WeightsMismatch):
        QNetwork.for_arch(arch)
