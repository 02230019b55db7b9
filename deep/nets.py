r"""Networks for N agents at once: one MLP per agent, run either batched (stacked weights, ``torch.baddbmm``) or as
a per-agent loop of ordinary ``nn.Linear`` stacks.

Every learner holds "one network per agent" (actors, critics, adversaries, Table 3). Both classes here hold ``n``
such members and share one interface: the input is a padded tensor ``x`` of shape ``(n, B, in_max)`` (member i reads
its first ``in_dims[i]`` columns; the rest are zeros) and the output has shape ``(n, B, out_max)`` (member i writes
its first ``out_dims[i]`` columns; the rest are zeros). Layer l of member i computes

.. math::  h^{l+1}_i = f_l(h^l_i W^l_i + b^l_i),

:class:`StackedMLP` stores ``W^l`` as one tensor of shape ``(n, in, out)`` and evaluates all members with one
batched matrix multiply per layer; :class:`LoopMLP` keeps ``n`` independent ``nn.Sequential`` stacks and loops.
They compute the same function: the padded input rows of a stacked first layer multiply zero inputs and the padded
output columns of its last layer are sliced away, so neither receives a gradient and Adam leaves them untouched.
Both initialise member i exactly as ``nn.Linear`` would with that member's true fan-in, drawing from torch's global
generator in the same order, so a seed gives identical initial networks in both modes (tested).

:func:`clip_grad_norm_per_member` clips each member's gradient norm separately (as per-agent optimisers would),
in either mode.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from typing import Any, Self

import torch
from torch import nn

__all__ = ["ACTIVATIONS", "LoopMLP", "MultiMLP", "StackedMLP", "clip_grad_norm_per_member", "make_multi_mlp"]

ACTIVATIONS: dict[str, type[nn.Module] | None] = {"relu": nn.ReLU, "tanh": nn.Tanh, "none": None}


def _check_dims(n: int, in_dims: Sequence[int], out_dims: Sequence[int], hidden: Sequence[int]) -> None:
    if n < 1:
        raise ValueError(f"need at least one member, got n = {n}")
    if len(in_dims) != n or len(out_dims) != n:
        raise ValueError(f"in_dims and out_dims need one entry per member ({n}); got {len(in_dims)}, {len(out_dims)}")
    for what, dims in (("in_dims", in_dims), ("out_dims", out_dims), ("hidden", hidden)):
        if any(int(d) < 1 for d in dims):
            raise ValueError(f"{what} must be positive, got {tuple(dims)}")


def _apply(name: str, h: torch.Tensor) -> torch.Tensor:
    if name == "relu":
        return torch.relu(h)
    if name == "tanh":
        return torch.tanh(h)
    return h


def _linear_init(fan_in: int, fan_out: int) -> tuple[torch.Tensor, torch.Tensor]:
    """nn.Linear's default initialisation (U(−1/√fan_in, 1/√fan_in) for weight and bias), weight as (in, out)."""
    lin = nn.Linear(fan_in, fan_out)
    return lin.weight.detach().t().clone(), lin.bias.detach().clone()


class StackedMLP(nn.Module):
    """``n`` MLPs evaluated with one batched matrix multiply per layer (see the module docstring).

    Parameters
    ----------
    in_dims, out_dims : per-member input and output sizes.
    hidden : hidden layer widths (shared by all members), e.g. (500, 128) for the actors of Table 3.
    activation : "relu" | "tanh" between hidden layers; output_activation : "none" | "tanh" | "relu".
    """

    def __init__(
        self,
        in_dims: Sequence[int],
        out_dims: Sequence[int],
        hidden: Sequence[int],
        activation: str = "relu",
        output_activation: str = "none",
    ) -> None:
        super().__init__()
        n = len(in_dims)
        _check_dims(n, in_dims, out_dims, hidden)
        if activation not in ACTIVATIONS or output_activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {activation!r}/{output_activation!r}: expected {list(ACTIVATIONS)}")
        self.n = n
        self.in_dims = tuple(int(d) for d in in_dims)
        self.out_dims = tuple(int(d) for d in out_dims)
        self.in_max, self.out_max = max(self.in_dims), max(self.out_dims)
        self.activation, self.output_activation = activation, output_activation
        widths = [self.in_max, *[int(h) for h in hidden], self.out_max]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        n_layers = len(widths) - 1
        stacks_w = [torch.zeros(n, widths[k], widths[k + 1]) for k in range(n_layers)]
        stacks_b = [torch.zeros(n, 1, widths[k + 1]) for k in range(n_layers)]
        for i in range(n):  # member by member, layer by layer: the same draws as LoopMLP
            true = [self.in_dims[i], *[int(h) for h in hidden], self.out_dims[i]]
            for k in range(n_layers):
                w, b = _linear_init(true[k], true[k + 1])
                stacks_w[k][i, : true[k], : true[k + 1]] = w
                stacks_b[k][i, 0, : true[k + 1]] = b
        for w, b in zip(stacks_w, stacks_b, strict=True):
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))
        self._acts = [activation] * (n_layers - 1) + [output_activation]

    def _layers(self) -> list[tuple[torch.Tensor, torch.Tensor, str]]:
        # plain references (ParameterList iteration goes through nn.Module.__getattr__ on every call)
        params = self._parameters_cache
        if params is None or len(params) != len(self._acts):
            params = [(self.weights[k], self.biases[k], a) for k, a in enumerate(self._acts)]
            self._parameters_cache = params
        return params

    _parameters_cache: list[tuple[torch.Tensor, torch.Tensor, str]] | None = None

    def _apply(self, fn: Callable[[torch.Tensor], torch.Tensor], recurse: bool = True) -> Self:
        self._parameters_cache = None  # .to()/.cuda() may replace the parameters
        return super()._apply(fn, recurse)

    def __setstate__(self, state: dict[str, Any]) -> None:
        super().__setstate__(state)
        self._parameters_cache = None

    def __deepcopy__(self, memo: dict[int, Any]) -> StackedMLP:
        cls = type(self)
        new = cls.__new__(cls)
        memo[id(self)] = new
        for k, v in self.__dict__.items():
            new.__dict__[k] = None if k == "_parameters_cache" else copy.deepcopy(v, memo)
        return new

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (n, B, in_max) → (n, B, out_max)."""
        if x.dim() != 3 or x.shape[0] != self.n or x.shape[2] != self.in_max:
            raise ValueError(f"StackedMLP: expected input (n={self.n}, B, {self.in_max}), got {tuple(x.shape)}")
        h = x
        for w, b, act in self._layers():
            h = _apply(act, torch.baddbmm(b, h, w))
        return h

    def forward_member(self, i: int, x: torch.Tensor) -> torch.Tensor:
        """Member i alone: x (B, in_max) → (B, out_max) (used where only one agent's network is needed)."""
        h = x
        for w, b, act in self._layers():
            h = _apply(act, torch.addmm(b[i], h, w[i]))
        return h


class LoopMLP(nn.Module):
    """``n`` independent ``nn.Sequential`` MLPs evaluated in a Python loop; same interface as :class:`StackedMLP`."""

    def __init__(
        self,
        in_dims: Sequence[int],
        out_dims: Sequence[int],
        hidden: Sequence[int],
        activation: str = "relu",
        output_activation: str = "none",
    ) -> None:
        super().__init__()
        n = len(in_dims)
        _check_dims(n, in_dims, out_dims, hidden)
        if activation not in ACTIVATIONS or output_activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {activation!r}/{output_activation!r}: expected {list(ACTIVATIONS)}")
        self.n = n
        self.in_dims = tuple(int(d) for d in in_dims)
        self.out_dims = tuple(int(d) for d in out_dims)
        self.in_max, self.out_max = max(self.in_dims), max(self.out_dims)
        self.members = nn.ModuleList()
        for i in range(n):
            true = [self.in_dims[i], *[int(h) for h in hidden], self.out_dims[i]]
            layers: list[nn.Module] = []
            for k in range(len(true) - 1):
                layers.append(nn.Linear(true[k], true[k + 1]))
                act = ACTIVATIONS[output_activation if k == len(true) - 2 else activation]
                if act is not None:
                    layers.append(act())
            self.members.append(nn.Sequential(*layers))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (n, B, in_max) → (n, B, out_max)."""
        if x.dim() != 3 or x.shape[0] != self.n or x.shape[2] != self.in_max:
            raise ValueError(f"LoopMLP: expected input (n={self.n}, B, {self.in_max}), got {tuple(x.shape)}")
        outs = []
        for i, member in enumerate(self.members):
            y = member(x[i, :, : self.in_dims[i]])
            if self.out_dims[i] < self.out_max:
                y = nn.functional.pad(y, (0, self.out_max - self.out_dims[i]))
            outs.append(y)
        return torch.stack(outs, dim=0)

    def forward_member(self, i: int, x: torch.Tensor) -> torch.Tensor:
        """Member i alone: x (B, in_max) → (B, out_max)."""
        y = self.members[i](x[:, : self.in_dims[i]])
        if self.out_dims[i] < self.out_max:
            y = nn.functional.pad(y, (0, self.out_max - self.out_dims[i]))
        return y

    @torch.no_grad()
    def copy_from_stacked(self, stacked: StackedMLP) -> None:
        """Load the weights of an equally shaped :class:`StackedMLP` (for the equivalence test)."""
        for i, member in enumerate(self.members):
            linears = [m for m in member.children() if isinstance(m, nn.Linear)]
            for k, lin in enumerate(linears):
                w = stacked.weights[k][i, : lin.in_features, : lin.out_features]
                lin.weight.copy_(w.t())
                lin.bias.copy_(stacked.biases[k][i, 0, : lin.out_features])


MultiMLP = StackedMLP | LoopMLP


def make_multi_mlp(
    in_dims: Sequence[int],
    out_dims: Sequence[int],
    hidden: Sequence[int],
    *,
    batched: bool,
    activation: str = "relu",
    output_activation: str = "none",
) -> StackedMLP | LoopMLP:
    """A :class:`StackedMLP` (``batched=True``) or a :class:`LoopMLP`."""
    cls = StackedMLP if batched else LoopMLP
    return cls(in_dims, out_dims, hidden, activation=activation, output_activation=output_activation)


def clip_grad_norm_per_member(net: StackedMLP | LoopMLP, max_norm: float) -> torch.Tensor:
    """Scale each member's gradient so that its L2 norm is at most ``max_norm``; returns the (n,) pre-clip norms."""
    if not math.isfinite(max_norm) or max_norm <= 0:
        raise ValueError(f"max_norm must be finite and > 0, got {max_norm!r}")
    if isinstance(net, LoopMLP):
        member_norms = [torch.nn.utils.clip_grad_norm_(m.parameters(), max_norm) for m in net.members]
        return torch.stack([torch.as_tensor(v) for v in member_norms])
    grads = [p.grad for p in net.parameters() if p.grad is not None]
    if not grads:
        return torch.zeros(net.n)
    per = torch.stack([torch.linalg.vector_norm(g.reshape(net.n, -1), dim=1) for g in grads])  # (tensors, n)
    norms = torch.linalg.vector_norm(per, dim=0)
    scale = torch.clamp(max_norm / (norms + 1e-6), max=1.0)
    for g in grads:
        g.mul_(scale.view(-1, *([1] * (g.dim() - 1))))
    return norms
