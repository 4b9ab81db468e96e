#!/usr/bin/env python3
"""PyTorch-Python reference for `alpaca bench forecast`.

The same kind of closed-loop forecaster as src/pwm/bench.rs: a deep ensemble of
5 GRU-128 world models (nn.GRUCell + linear head predicting the normalised state
change), an MLP agent ([s, task] -> 64 -> 64 -> a, tanh) in the loop, batched over
samples (sample i uses member i mod 5; each member advances its share of the
samples with one GRUCell call per step). Synthetic spec S=10, A=3, K=3.

`--variant stacked` runs the members as one batched matmul per step (the trick the
Rust forecaster uses), to separate the algorithmic saving from the language.

Prints one JSON line per run: {"implementation": "python", "median_ms": ...}.
Needs a full `torch==2.15.0` (scripts/bench_forecast.sh creates .venv-bench).
"""
import argparse
import json
import time

import torch
from torch import nn

S, A, K, H, M = 10, 3, 3, 128, 5


class Agent(nn.Module):
    def __init__(self):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(S + K, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(),
                                 nn.Linear(64, A), nn.Tanh())

    def forward(self, s, k):
        return self.net(torch.cat([s, k], 1))


class Ensemble(nn.Module):
    def __init__(self):
        super().__init__()
        self.cells = nn.ModuleList([nn.GRUCell(S + A + K, H) for _ in range(M)])
        self.heads = nn.ModuleList([nn.Linear(H, S) for _ in range(M)])
        self.register_buffer("in_mean", torch.zeros(S + A + K))
        self.register_buffer("in_std", torch.ones(S + A + K))
        self.register_buffer("d_mean", torch.zeros(S))
        self.register_buffer("d_std", torch.full((S,), 0.05))


@torch.no_grad()
def forecast_loop(ens, agent, s0, task, n, steps):
    """Per-member GRUCell calls (the natural PyTorch implementation)."""
    g = (n + M - 1) // M
    nn_ = g * M
    s = s0.expand(nn_, S).clone()
    k = task.expand(nn_, K)
    hs = [torch.zeros(g, H) for _ in range(M)]
    out = torch.empty(steps + 1, nn_, S)
    out[0] = s
    for t in range(steps):
        a = agent(s, k).clamp(-1.0, 1.0)
        x = (torch.cat([s, a, k], 1) - ens.in_mean) / ens.in_std
        ds = []
        for m in range(M):
            xm = x[m * g:(m + 1) * g]
            hs[m] = ens.cells[m](xm, hs[m])
            ds.append(ens.heads[m](hs[m]))
        d = torch.cat(ds, 0)
        s = s + d * ens.d_std + ens.d_mean
        out[t + 1] = s
    return out


@torch.no_grad()
def forecast_stacked(ens, agent, s0, task, n, steps):
    """Members stacked into [M, ...] weights: one bmm per layer and step."""
    g = (n + M - 1) // M
    w_ih = torch.stack([c.weight_ih.t() for c in ens.cells])  # [M, I, 3H]
    w_hh = torch.stack([c.weight_hh.t() for c in ens.cells])
    b_ih = torch.stack([c.bias_ih for c in ens.cells]).unsqueeze(1)
    b_hh = torch.stack([c.bias_hh for c in ens.cells]).unsqueeze(1)
    w_o = torch.stack([h.weight.t() for h in ens.heads]) * ens.d_std
    b_o = torch.stack([h.bias for h in ens.heads]).unsqueeze(1) * ens.d_std + ens.d_mean
    s = s0.expand(M, g, S).clone()
    k = task.expand(M * g, K)
    h = torch.zeros(M, g, H)
    out = torch.empty(steps + 1, M * g, S)
    out[0] = s.reshape(-1, S)
    for t in range(steps):
        a = agent(s.reshape(-1, S), k).clamp(-1.0, 1.0)
        x = ((torch.cat([s.reshape(-1, S), a, k], 1) - ens.in_mean) / ens.in_std).view(M, g, -1)
        gi = torch.baddbmm(b_ih, x, w_ih)
        gh = torch.baddbmm(b_hh, h, w_hh)
        rz = torch.sigmoid(gi[..., :2 * H] + gh[..., :2 * H])
        r, z = rz[..., :H], rz[..., H:]
        nn_ = torch.tanh(gi[..., 2 * H:] + r * gh[..., 2 * H:])
        h = nn_ + z * (h - nn_)
        s = torch.baddbmm(s + b_o, h, w_o)
        out[t + 1] = s.reshape(-1, S)
    return out


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--samples", type=int, default=100)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--reps", type=int, default=7)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--variant", choices=["loop", "stacked"], default="loop")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    ens, agent = Ensemble().eval(), Agent().eval()
    s0 = torch.full((1, S), 0.1)
    task = torch.full((1, K), 0.2)
    fn = forecast_loop if a.variant == "loop" else forecast_stacked
    fn(ens, agent, s0, task, a.samples, 5)  # warm-up
    times, cpu = [], []
    for _ in range(max(1, a.reps)):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        out = fn(ens, agent, s0, task, a.samples, a.steps)
        float(out.sum())
        times.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)
    times.sort()
    cpu.sort()
    med = times[len(times) // 2]
    print(json.dumps({
        "implementation": "python" if a.variant == "loop" else "python-stacked",
        "samples": a.samples, "steps": a.steps, "median_ms": med, "min_ms": times[0],
        "samples_steps_per_s": a.samples * a.steps / (med / 1e3),
        "median_cpu_ms": cpu[len(cpu) // 2], "threads": a.threads,
        "torch": torch.__version__, "device": "cpu",
    }))
    if torch.cuda.is_available():
        print(json.dumps({"note": "CUDA available; this reference runs on the CPU"}))


if __name__ == "__main__":
    main()
