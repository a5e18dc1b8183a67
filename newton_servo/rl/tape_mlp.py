"""The actor's MLP inside a differentiable rollout (issues 29, 30): each policy step's forward pass is torch on the Warp
arrays' own memory (zero copy, `wp.to_torch`), and its backward pass is one function recorded on the `wp.Tape`
(`Tape.record_func`), written out by hand, so that the tape carries the reward's gradient through the layers to the
weights.

A dense layer per Warp thread spent most of an APG iteration (two thirds of its kernel time on the 2-core CPU, and
a launch per layer and activation per step); a matrix product is what BLAS and cuBLAS are for. The layers are
rsl-rl's `MLP` (linear, activation, ..., linear), the weights in torch's `nn.Linear` layout (out, in), so they copy
to and from a checkpoint's actor unchanged.

    z_k = y_{k-1} W_k^T + b_k,  y_k = act(z_k) (the last layer linear)
    backward: g_z = g_y act'(z) (from y: ELU' = y + 1 below 0, tanh' = 1 - y^2), g_W += g_z^T y_{k-1},
              g_b += sum_env g_z, g_y_{k-1} = g_z W_k (the input's gradient accumulated, as Warp's adjoints are)
"""

from __future__ import annotations

import torch
import warp as wp

from newton_servo.rl.window_graph import run_now

ACTIVATIONS = ("identity", "elu", "tanh")
"""The activations the differentiable actor supports (rsl-rl's names)."""


class TapeMLP:
    """`horizon` steps of an MLP of `dims` (inputs first) on the (N, dims[0]) arrays `inputs` (one per step); the raw
    output of step t is `outputs[t]`, (N, dims[-1]), a Warp array with its gradient."""

    def __init__(self, dims: tuple[int, ...], activation: str, inputs: list, device):
        if activation not in ACTIVATIONS:
            raise ValueError(f"the differentiable actor supports {', '.join(ACTIVATIONS)}, not '{activation}'")
        self.activation = activation
        n = inputs[0].shape[0]

        def z(*shape):
            return wp.zeros(shape, dtype=float, device=device, requires_grad=True)

        self.weights = [z(dims[k + 1], dims[k]) for k in range(len(dims) - 1)]
        self.biases = [z(dims[k + 1]) for k in range(len(dims) - 1)]
        self.inputs = inputs
        self.outputs = [z(n, dims[-1]) for _ in inputs]
        view = wp.to_torch
        self._w, self._gw = [view(w) for w in self.weights], [view(w.grad) for w in self.weights]
        self._b, self._gb = [view(b) for b in self.biases], [view(b.grad) for b in self.biases]
        self._x, self._gx = [view(a) for a in inputs], [view(a.grad) for a in inputs]
        self._out, self._gout = [view(a) for a in self.outputs], [view(a.grad) for a in self.outputs]
        tdev = self._w[0].device
        self._hidden = [[torch.zeros(n, d, device=tdev) for d in dims[1:-1]] for _ in inputs]
        """Each step's hidden activations y_k (kept for the backward pass)."""
        self.run = run_now
        """How the layers' torch work runs: now, or handed to a window graph being recorded."""

    def forward(self, t: int, tape: wp.Tape | None) -> wp.array:
        """Step `t`'s output from its input; on `tape` (where given) its backward pass. Both go through `self.run`
        (where a window's graph is being recorded, `newton_servo.rl.window_graph` cuts its graph there)."""
        self.run(lambda: self._forward(t))
        if tape is not None:
            tape.record_func(lambda: self.run(lambda: self._backward(t)),
                             [self.inputs[t], self.outputs[t], *self.weights, *self.biases])
        return self.outputs[t]

    def _forward(self, t: int) -> None:
        x, last = self._x[t], len(self._w) - 1
        with torch.no_grad():
            for k in range(last + 1):
                y = self._out[t] if k == last else self._hidden[t][k]
                torch.addmm(self._b[k], x, self._w[k].t(), out=y)
                if k < last:
                    self._activate(y)
                x = y

    def _activate(self, y: torch.Tensor) -> None:
        if self.activation == "elu":
            torch.nn.functional.elu(y, inplace=True)
        elif self.activation == "tanh":
            y.tanh_()

    def _derivative(self, y: torch.Tensor) -> torch.Tensor:
        """act'(z) from y = act(z)."""
        if self.activation == "elu":
            return torch.where(y < 0.0, y + 1.0, torch.ones_like(y))
        if self.activation == "tanh":
            return 1.0 - y * y
        return torch.ones_like(y)

    def _backward(self, t: int) -> None:
        # an environment whose state diverged carries NaN through its own chain of adjoints: its rows are dropped
        # here, so that one drone cannot turn the weights' gradient (a sum over environments) into NaN
        with torch.no_grad():
            g, last = self._gout[t], len(self._w) - 1
            ok = (torch.isfinite(g).all(dim=1) & torch.isfinite(self._x[t]).all(dim=1))[:, None]
            g = torch.where(ok, g, 0.0)
            for k in range(last, -1, -1):
                x = self._x[t] if k == 0 else self._hidden[t][k - 1]
                x = torch.where(ok, x, 0.0)
                self._gw[k].addmm_(g.t(), x)
                self._gb[k].add_(g.sum(0))
                if k == 0:
                    self._gx[t].addmm_(g, self._w[k])
                else:
                    g = (g @ self._w[k]) * self._derivative(x)

    # the parameters, in torch's nn.Linear layout: [W0, b0, W1, b1, ...]
    def parameter_arrays(self) -> list:
        return [a for pair in zip(self.weights, self.biases, strict=True) for a in pair]
