"""The small MLPs every script builds, and the Q-network of the teacher."""

import numpy as np
import torch
import torch.nn as nn


def layer_init(layer: nn.Linear, gain: float = np.sqrt(2), bias: float = 0.0) -> nn.Linear:
    """Orthogonal weights and constant bias, as SB3 and CleanRL initialise their PPO networks."""
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.constant_(layer.bias, bias)
    return layer


def mlp(in_dim: int, hidden_sizes, out_dim: int, activation=nn.Tanh, out_gain: float | None = None) -> nn.Sequential:
    """Linear-activation layers then a linear head; out_gain set means orthogonal init (gain sqrt(2) inside)."""
    sizes = [in_dim, *hidden_sizes]
    layers = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        linear = nn.Linear(a, b)
        layers += [layer_init(linear) if out_gain is not None else linear, activation()]
    head = nn.Linear(sizes[-1], out_dim)
    layers.append(layer_init(head, out_gain) if out_gain is not None else head)
    return nn.Sequential(*layers)



class NumpyMLP:
    """A numpy view of an nn.Sequential of Linear/Tanh/ReLU layers, for acting one step at a time.

    On one observation and a 64-64 net, torch's per-operation overhead makes its forward plus sampling
    ~40 us against ~12 us here. The arrays are views of the torch parameters (no copy), so this always
    computes with the current weights; it is for acting only (no gradients).
    """

    def __init__(self, net: nn.Sequential):
        self.layers = []
        for module in net:
            if isinstance(module, nn.Linear):
                self.layers.append((module.weight.detach().numpy().T, module.bias.detach().numpy()))
            elif isinstance(module, (nn.Tanh, nn.ReLU)):
                self.layers.append(np.tanh if isinstance(module, nn.Tanh) else _relu)
            else:
                raise TypeError(f"NumpyMLP cannot run {type(module).__name__}")

    def __call__(self, x: np.ndarray) -> np.ndarray:
        for layer in self.layers:
            x = layer(x) if callable(layer) else x @ layer[0] + layer[1]
        return x


def _relu(x):
    return np.maximum(x, 0.0)


def sample_categorical(logits: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One action per row of logits, drawn with probability softmax(logits), by inverting the CDF."""
    cdf = np.exp(logits - logits.max(-1, keepdims=True)).cumsum(-1)
    u = rng.random((len(logits), 1)) * cdf[:, -1:]
    return (u > cdf).sum(-1)


def clip_grad_norm_(parameters, max_norm: float) -> torch.Tensor:
    """torch.nn.utils.clip_grad_norm_ (L2, same scaling) in three foreach calls.

    The library version spends most of its ~70 us sorting tensors by device and dtype, which matters
    when it runs 320 times a rollout on a net this small.
    """
    grads = [p.grad for p in parameters if p.grad is not None]
    total_norm = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
    torch._foreach_mul_(grads, (max_norm / (total_norm + 1e-6)).clamp(max=1.0))
    return total_norm


def flatten_parameters(module: nn.Module) -> nn.Parameter:
    """Move all of module's parameters into one contiguous tensor, and their gradients into another.

    Each parameter becomes a view into the returned flat parameter and each .grad a view into its .grad,
    which backward fills in place. Adam, gradient clipping and zeroing then touch one tensor instead of
    one per layer: ~120 us saved of a ~950 us PPO minibatch step on these 64-64 nets. Zero the gradient
    with flat.grad.zero_() (optimizer.zero_grad() would set it to None and break the views).
    """
    params = list(module.parameters())
    flat = nn.Parameter(torch.cat([p.detach().reshape(-1) for p in params]))
    flat.grad = torch.zeros_like(flat)
    offset = 0
    for p in params:
        n = p.numel()
        p.data = flat.data[offset : offset + n].view_as(p)
        p.grad = flat.grad[offset : offset + n].view_as(p)
        offset += n
    return flat
