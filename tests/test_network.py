import numpy as np
import pytest
import torch

from proto.architecture import arrays, initial_parameters, parameter_shapes
from proto.messages import Weights, decode, encode
from proto.network import QNetwork, WeightsMismatch, load_weights, to_weights


@pytest.mark.parametrize("n_actions", [2, 3])
@pytest.mark.parametrize("dueling", [False, True])
def test_the_torch_free_layers_are_the_modules(n_actions, dueling):
    """proto.architecture (what an actor uses) names and shapes QNetwork's parameters."""
    net = QNetwork(n_actions, dueling)
    shapes = {k: tuple(v.shape) for k, v in net.state_dict().items()}
    assert parameter_shapes(n_actions, dueling) == shapes
    got = arrays(to_weights(net, 1))
    assert all(np.array_equal(got[k], v.numpy()) for k, v in net.state_dict().items())
    start = initial_parameters(n_actions, dueling, np.random.default_rng(0))
    assert {k: v.shape for k, v in start.items()} == shapes
    # As torch starts a layer: uniform within 1/sqrt(fan in).
    bound = 1 / np.sqrt(4 * 8 * 8)
    assert 0.9 * bound < np.abs(start["features.0.weight"]).max() <= bound


@pytest.mark.parametrize("n_actions", [2, 3])
@pytest.mark.parametrize("dueling", [False, True])
def test_output_shape(n_actions, dueling):
    net = QNetwork(n_actions, dueling)
    obs = torch.randint(0, 256, (5, 4, 80, 80), dtype=torch.uint8)
    q = net(obs)
    assert q.shape == (5, n_actions)
    assert q.dtype == torch.float32


def test_paper_layer_shapes():
    net = QNetwork(2)
    convs = [m for m in net.features if isinstance(m, torch.nn.Conv2d)]
    dense = [m for m in net.features if isinstance(m, torch.nn.Linear)]
    assert len(convs) == 3 and len(dense) == 1
    assert net.head.out_features == 2
    x = torch.zeros(1, 4, 80, 80)
    for conv, side in zip(convs, (19, 8, 6)):
        x = conv(x)
        assert x.shape[-1] == side


def test_weights_round_trip_over_the_wire():
    torch.manual_seed(0)
    a, b = QNetwork(2), QNetwork(2)
    obs = torch.randint(0, 256, (3, 4, 80, 80), dtype=torch.uint8)
    assert not torch.allclose(a(obs), b(obs))
    msg = decode(encode(to_weights(a, version=7)), Weights)
    assert msg.version == 7
    load_weights(b, msg)
    assert torch.equal(a(obs), b(obs))


def test_other_architecture_is_refused():
    msg = to_weights(QNetwork(3), version=1)
    net = QNetwork(2)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    with pytest.raises(WeightsMismatch):
        load_weights(net, msg)
    assert all(torch.equal(before[k], v) for k, v in net.state_dict().items())


def test_corrupt_weights_are_rejected_by_checksum():
    payload = bytearray(encode(to_weights(QNetwork(2), version=1)))
    payload[len(payload) // 2] ^= 0xFF
    from proto.messages import WireError
    with pytest.raises(WireError) as err:
        decode(bytes(payload), Weights)
    assert err.value.reason in ("bad_checksum", "not_msgpack", "bad_shape", "bad_field_type")
