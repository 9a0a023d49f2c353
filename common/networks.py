"""The small MLPs the scripts build, a numpy view of one for acting, and the PPO optimizer."""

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


class StackedLinear(nn.Module):
    """S linear layers as one: input (S, ..., in), weight (S, out, in), bias (S, out); one baddbmm for every seed."""

    def __init__(self, weight: nn.Parameter, bias: nn.Parameter):
        super().__init__()
        self.weight, self.bias = weight, bias

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        flat = x.reshape(x.shape[0], -1, x.shape[-1])
        out = torch.baddbmm(self.bias.unsqueeze(1), flat, self.weight.transpose(1, 2))
        return out.reshape(*x.shape[:-1], out.shape[-1])


class NumpyMLP:
    """A numpy view of an nn.Sequential of Linear (or StackedLinear)/Tanh/ReLU layers, for acting one step at a time.

    On one observation and a 64-64 net, torch's per-operation overhead makes its forward plus sampling
    ~40 us against ~12 us here. The arrays are views of the torch parameters (no copy), so this always
    computes with the current weights; it is for acting only (no gradients).
    """

    def __init__(self, net: nn.Sequential):
        self.layers = []
        for module in net:
            if isinstance(module, nn.Linear):
                self.layers.append((module.weight.detach().numpy().T, module.bias.detach().numpy()))
            elif isinstance(module, StackedLinear):  # (seeds, out, in): an input (seeds, batch, in), each seed's rows by its own
                self.layers.append((module.weight.detach().numpy().swapaxes(1, 2), module.bias.detach().numpy()[:, None]))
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


def sample_categorical(logits: np.ndarray, gumbel_noise: np.ndarray) -> np.ndarray:
    """One action per row of logits, drawn with probability softmax(logits) by the Gumbel-max trick.

    gumbel_noise (the shape of logits, e.g. from rng.gumbel) is drawn ahead for a whole rollout, so a
    step costs two numpy operations instead of a softmax, a random draw and a search.
    """
    return (logits + gumbel_noise).argmax(-1)


def flatten_parameters(module: nn.Module, with_grad: bool = True) -> torch.Tensor:
    """All of module's parameters in one flat tensor, returned: each parameter becomes a view into it and, with_grad,
    each .grad a view into its .grad, which backward fills in place. An update of the whole module is then one operation."""
    params = list(module.parameters())
    flat = torch.cat([p.detach().reshape(-1) for p in params])
    if with_grad:
        flat.requires_grad_()
        flat.grad = torch.zeros_like(flat)
    offset = 0
    for p in params:
        p.data = flat.data[offset : offset + p.numel()].view_as(p)
        if with_grad:
            p.grad = flat.grad[offset : offset + p.numel()].view_as(p)
        offset += p.numel()
    return flat


class FlatAdam:
    """Adam over all of a module's parameters held in one flat tensor, with the global-norm gradient clipping
    that goes before it.

    step() is torch.optim.Adam(fused=True)'s update (its kernel, a private op of the pinned torch, called
    directly; no weight decay, no amsgrad) and clip_grad_norm() is nn.utils.clip_grad_norm_'s; a test holds the
    pair equal to torch's. It is written out because on these 64-64 nets torch.optim's per-call bookkeeping,
    per-tensor clipping and zeroing cost ~140 us of a ~950 us PPO minibatch step; here each is a few operations
    on one flat tensor. Each parameter becomes a view into the flat tensor and each .grad a view into its
    gradient, which backward fills in place.

    Given a SeedPack instead of a module, flat holds one row a seed: each row has its own Adam state and step count
    and is clipped to its own norm, and step() and clip_grad_norm() take the seeds to act on (all by default).
    """

    def __init__(self, module, lr: float, eps: float = 1e-8, betas=(0.9, 0.999)):
        if isinstance(module, nn.Module):
            self.flat = flatten_parameters(module)
            self.grad = self.flat.grad
        else:  # a SeedPack: its (seeds, parameters) tensor and gradient
            self.flat, self.grad = module.flat, module.grad
        self.lr, self.eps, self.betas = lr, eps, betas
        self.exp_avg, self.exp_avg_sq = torch.zeros_like(self.flat), torch.zeros_like(self.flat)
        rows = (lambda t: list(t.unbind(0))) if self.flat.dim() == 2 else (lambda t: [t])
        self.rows = list(zip(rows(self.flat.data), rows(self.grad), rows(self.exp_avg), rows(self.exp_avg_sq)))
        self.steps = [torch.zeros(()) for _ in self.rows]  # tensors, as the fused kernel counts steps in place

    def zero_grad(self):
        self.grad.zero_()  # in place: the parameters' .grad are views of it

    def clip_grad_norm(self, max_norm: float, seeds=None):
        """Scale each seed's gradient down to global norm max_norm if it is longer (clip_grad_norm_'s factor, capped at 1);
        the norm, or with several seeds the list of their norms."""
        if self.flat.dim() == 1:
            norm = torch.linalg.vector_norm(self.grad).item()
            clip = max_norm / (norm + 1e-6)  # in Python: dividing by a tensor costs 10 us more
            if clip < 1.0:
                self.grad.mul_(clip)
            return norm
        seeds = range(len(self.rows)) if seeds is None else seeds
        norms = torch.linalg.vector_norm(self.grad if len(seeds) == len(self.rows) else self.grad[list(seeds)], dim=1).tolist()
        for s, norm in zip(seeds, norms):
            clip = max_norm / (norm + 1e-6)
            if clip < 1.0:
                self.grad[s].mul_(clip)
        return norms

    def step(self, seeds=None):
        rows = self.rows if seeds is None else [self.rows[s] for s in seeds]
        steps = self.steps if seeds is None else [self.steps[s] for s in seeds]
        with torch.no_grad():
            for count in steps:
                count += 1
            params, grads, exp_avgs, exp_avg_sqs = (list(x) for x in zip(*rows))
            torch._fused_adam_(params, grads, exp_avgs, exp_avg_sqs, [], steps, lr=self.lr, beta1=self.betas[0], beta2=self.betas[1],
                               weight_decay=0.0, eps=self.eps, amsgrad=False, maximize=False)
