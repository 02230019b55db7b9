"""The joint-action layout of N agents: the index tables of a learner and the small tensor helpers on them.

Agents are i = 0..N−1. Per-agent tensors are zero-padded and stacked on a leading agent axis: observations
(N, B, obs_max), actor outputs (N, B, act_max). The joint action enters the critics as a *flat* vector of size
F = Σ_i d_i (d_i = A_i one-hot entries for discrete actions, the action dimension otherwise), in agent order. For
discrete actions agent i's others' joint action b ∈ A_{−i} is enumerated in C order over the others (as in
:class:`are_ref.AgentView`); for continuous ones the others' dimensions are gathered into D_oth slots.

:class:`JointLayout` is the first base of :class:`deep.learner.MultiAgentLearner`, which sets the sizes it reads.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import torch
from torch import nn

__all__ = ["JointLayout", "MAX_OTHER_JOINT"]

MAX_OTHER_JOINT = 4096
"""Largest others' joint action set |A_{−i}| a discrete learner enumerates (the interaction set lives on it)."""


class JointLayout:
    """Index tables of the joint action and the tensor helpers that use them (module docstring)."""

    # set by the learner before :meth:`_build_tables`
    n: int
    F: int
    S: int
    act_dims: tuple[int, ...]
    act_max: int
    discrete: bool
    low: float
    high: float
    device: torch.device

    # ------------------------------------------------------------------------------------------------------------
    # index tables

    def _build_tables(self) -> None:
        n, F = self.n, self.F
        offsets = np.cumsum([0, *self.act_dims])
        self._offsets = offsets
        flat_idx = [i * self.act_max + k for i in range(n) for k in range(self.act_dims[i])]
        self._flat_idx = torch.tensor(flat_idx, dtype=torch.long)
        act_valid = torch.zeros(n, self.act_max, dtype=torch.bool)
        own_pos = torch.full((n, self.act_max), F, dtype=torch.long)
        own_mask = torch.zeros(n, F, dtype=torch.bool)
        for i, d in enumerate(self.act_dims):
            act_valid[i, :d] = True
            own_pos[i, :d] = torch.arange(offsets[i], offsets[i] + d)
            own_mask[i, offsets[i] : offsets[i] + d] = True
        self._act_valid, self._own_pos, self._own_mask = act_valid, own_pos, own_mask
        self.others = [[j for j in range(n) if j != i] for i in range(n)]
        if self.discrete:
            counts = [math.prod(self.act_dims[j] for j in self.others[i]) for i in range(n)]
            self.other_counts = counts
            self.O_max = max(counts)
            if self.O_max > MAX_OTHER_JOINT:
                raise ValueError(
                    f"the others' joint action set has {self.O_max} elements (> {MAX_OTHER_JOINT}); discrete "
                    "learners enumerate it for the interaction set"
                )
            oth_act = torch.zeros(n, self.O_max, max(n - 1, 1), dtype=torch.long)
            oth_valid = torch.zeros(n, self.O_max, dtype=torch.bool)
            enc = torch.zeros(n, self.act_max, self.O_max, F)
            for i in range(n):
                ranges = [range(self.act_dims[j]) for j in self.others[i]]
                for b, combo in enumerate(itertools.product(*ranges)):
                    oth_valid[i, b] = True
                    if combo:
                        oth_act[i, b, : n - 1] = torch.tensor(combo)
                    for a in range(self.act_dims[i]):
                        enc[i, a, b, offsets[i] + a] = 1.0
                        for j, aj in zip(self.others[i], combo, strict=True):
                            enc[i, a, b, offsets[j] + aj] = 1.0
            self._oth_act, self._oth_valid, self._joint_enc = oth_act, oth_valid, enc
            others_idx = torch.tensor([o if o else [0] for o in self.others], dtype=torch.long)  # (n, n-1)
            self._others_idx = others_idx
            self.delta_dim = self.O_max
        else:
            dims = [sum(self.act_dims[j] for j in self.others[i]) for i in range(n)]
            self.D_oth = max(max(dims), 1)
            oth_pos = torch.full((n, self.D_oth), F, dtype=torch.long)
            oth_valid_c = torch.zeros(n, self.D_oth, dtype=torch.bool)
            for i in range(n):
                pos = [p for j in self.others[i] for p in range(offsets[j], offsets[j] + self.act_dims[j])]
                oth_pos[i, : len(pos)] = torch.tensor(pos, dtype=torch.long)
                oth_valid_c[i, : len(pos)] = True
            self._oth_pos, self._oth_valid_c = oth_pos, oth_valid_c
            self.delta_dim = self.D_oth
            # numpy maps from a flat joint position to (agent, dimension), for acting
            self._flat_agent = np.repeat(np.arange(n), self.act_dims)
            self._flat_dim = np.concatenate([np.arange(d) for d in self.act_dims])
            self._flat_of_others = [oth_pos[i, oth_valid_c[i]].numpy() for i in range(n)]

    def _move_tables(self) -> None:
        for name in ("_flat_idx", "_act_valid", "_own_pos", "_own_mask", "_oth_act", "_oth_valid", "_joint_enc",
                     "_others_idx", "_oth_pos", "_oth_valid_c"):
            if hasattr(self, name):
                setattr(self, name, getattr(self, name).to(self.device))


    # ------------------------------------------------------------------------------------------------------------
    # small tensor helpers

    def _tensor(self, x: Any) -> torch.Tensor:
        return torch.as_tensor(np.asarray(x, dtype=np.float32), device=self.device)

    def to_flat(self, per_agent: torch.Tensor) -> torch.Tensor:
        """(..., N, act_max) → (..., F): the flat joint action (padding dropped)."""
        lead = per_agent.shape[:-2]
        return per_agent.reshape(*lead, self.n * self.act_max).index_select(-1, self._flat_idx)

    def replace_own(self, joint: torch.Tensor, own: torch.Tensor) -> torch.Tensor:
        """Put agent i's ``own`` action (N, ..., act_max) into its slot of ``joint`` (N, ..., F)."""
        n = self.n
        mid = joint.shape[1:-1]
        j2 = joint.reshape(n, -1, self.F)
        o2 = own.reshape(n, -1, self.act_max)
        full = torch.zeros(n, j2.shape[1], self.F + 1, device=joint.device, dtype=joint.dtype)
        full = full.scatter(2, self._own_pos.unsqueeze(1).expand(n, j2.shape[1], self.act_max), o2)
        mask = self._own_mask.unsqueeze(1).to(joint.dtype)
        return (j2 * (1 - mask) + full[..., : self.F]).reshape(n, *mid, self.F)

    def shift_others(self, joint: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        """Continuous: add agent i's nature shift δ_i (N, M, D_oth) to the others' dims of ``joint`` (N, M, F),
        then clip to the action bounds (clipping toward a nominal inside the box never lengthens a shift)."""
        n, m = joint.shape[:2]
        full = torch.zeros(n, m, self.F + 1, device=joint.device, dtype=joint.dtype)
        full = full.scatter_add(2, self._oth_pos.unsqueeze(1).expand(n, m, self.D_oth), delta)
        return torch.clamp(joint + full[..., : self.F], self.low, self.high)

    def others_gather(self, flat: torch.Tensor) -> torch.Tensor:
        """Continuous: (M, F) per-dimension values → (N, M, D_oth), agent i's others' dims (zero-padded)."""
        m = flat.shape[0]
        padded = torch.cat([flat, torch.zeros(m, 1, device=flat.device, dtype=flat.dtype)], dim=1)
        return padded[:, self._oth_pos].permute(1, 0, 2) * self._oth_valid_c.unsqueeze(1)

    def q_values(self, net: nn.Module, x: torch.Tensor, joint: torch.Tensor) -> torch.Tensor:
        """Q_i(x, a) for every agent: x (N, M, S) or (M, S), joint (N, M, F) or (M, F) → (N, M)."""
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.n, *x.shape)
        if joint.dim() == 2:
            joint = joint.unsqueeze(0).expand(self.n, *joint.shape)
        return net(torch.cat([x, joint], dim=-1))[..., 0]

