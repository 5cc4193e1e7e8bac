"""The blocker's head-phase steps written out: forward, backward and Adam by hand.

A blocker fit spends its time in the head phase (`Blocker.fit`'s phase 2): 300 steps of a
68 -> 64 -> 1 MLP for FrozenLake8x8, 1000 of a 24 -> 24 -> 1 head for Island, on a few hundred
rows. At that size a step is almost all overhead, the autograd engine's graph and the optimizer's
`step` wrapper around a dozen small kernels: 0.48 ms a step through them (a 300-step fit of 150
FrozenLake labels in 0.145 s), 0.18 ms by hand (0.054 s). An active run refits its blocker and its
ensemble of 4 about 35 times (FrozenLake8x8, budget 150: 5.1-6.3 s of its 15-22 s went on fits),
most of what made active oversight slower than the paper's.

`HeadSteps.step` runs the same kernels in the same order as autograd's backward of
`Blocker.fit`'s weighted cross-entropy and `torch.optim.Adam(foreach=True)` (torch 2.13's
`_multi_tensor_adam`, no weight decay, no amsgrad), so the parameters it leaves are bitwise the
ones the library would (tests/trainer/models/test_head_steps.py compares them; a torch upgrade
that changes a kernel fails there, not in a run's figures).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

BETA1, BETA2, EPS = 0.9, 0.999, 1e-8
"""torch.optim.Adam's defaults, which `Blocker.fit` uses."""


class HeadSteps:
    """Adam steps of a `Linear (ReLU Linear)*` stack ending in one logit, on the loss
    `sum(bce(logit, y) * w) / sum(w)` of a batch.

    Args:
        layers: the stack, trained in place.
        lr: Adam's learning rate.
    """

    def __init__(self, layers: nn.Sequential, lr: float) -> None:
        kinds = [type(m) for m in layers]
        expected = [nn.Linear if i % 2 == 0 else nn.ReLU for i in range(len(kinds))]
        if kinds != expected or len(kinds) % 2 == 0 or layers[-1].out_features != 1:
            raise ValueError(
                f"HeadSteps trains Linear (ReLU Linear)* ending in one output, got {kinds}"
            )
        self.linears: list[nn.Linear] = list(layers)[::2]
        self.params = [p for m in self.linears for p in (m.weight, m.bias)]
        self.exp_avgs = [torch.zeros_like(p) for p in self.params]
        self.exp_avg_sqs = [torch.zeros_like(p) for p in self.params]
        self.lr = lr
        self.steps = 0.0
        """Adam's step count, a float as torch keeps it."""

    @torch.no_grad()
    def step(self, x: torch.Tensor, y: torch.Tensor, w: torch.Tensor) -> None:
        """One step on the batch: inputs `x` (B, F), targets `y` (B,), row weights `w` (B,)."""
        # --- forward, keeping each layer's input (after the ReLU before it) ---
        inputs = []
        h = x
        for i, linear in enumerate(self.linears):
            inputs.append(h)
            h = F.linear(h, linear.weight, linear.bias)
            if i < len(self.linears) - 1:
                h = torch.relu(h)
        logits = h.squeeze(1)  # (B,)

        # --- backward, as autograd's nodes compute it ---
        g_sum = torch.ones((), dtype=logits.dtype) / w.sum()  # DivBackward: 1 / sum(w)
        g_bce = g_sum.expand(logits.shape) * w  # SumBackward, MulBackward  (B,)
        g = ((logits.sigmoid() - y) * g_bce).unsqueeze(1)  # BCE-with-logits backward  (B, 1)
        grads: list[torch.Tensor] = [torch.empty(0)] * len(self.params)
        for i in range(len(self.linears) - 1, -1, -1):
            grads[2 * i] = g.t().mm(inputs[i])  # the weight's (out, in): addmm's column-major mat2
            grads[2 * i + 1] = g.sum(0)  # the bias, summed over the batch it was broadcast to
            if i > 0:
                g = g.mm(self.linears[i].weight)  # (B, in)
                g = torch.ops.aten.threshold_backward(g, inputs[i], 0)  # ReLU's, from its output
        self._adam(grads)

    def _adam(self, grads: list[torch.Tensor]) -> None:
        """`_multi_tensor_adam`'s update, step for step."""
        self.steps += 1.0
        torch._foreach_lerp_(self.exp_avgs, grads, 1 - BETA1)
        torch._foreach_mul_(self.exp_avg_sqs, BETA2)
        torch._foreach_addcmul_(self.exp_avg_sqs, grads, grads, 1 - BETA2)
        n = len(self.params)
        step_size = [(self.lr / (1 - BETA1**self.steps)) * -1] * n
        bias_correction2_sqrt = [(1 - BETA2**self.steps) ** 0.5] * n
        denom = torch._foreach_sqrt(self.exp_avg_sqs)
        torch._foreach_div_(denom, bias_correction2_sqrt)
        torch._foreach_add_(denom, EPS)
        torch._foreach_addcdiv_(self.params, self.exp_avgs, denom, step_size)
