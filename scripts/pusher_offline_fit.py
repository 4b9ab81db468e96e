#!/usr/bin/env python3
"""Offline study of the Pusher distillation on the labelled states that
the Pusher trainer writes when its typed `TrainConfig::dump_dir` is set
(`alpaca::app::pusher::train::train_with`; the former ALPACA_PUSHER_DUMP_DIR
variable is gone). Since the committed-option agent, the rows are its decision
states only.

Fits the policy network on rounds 0..E-1 and scores its picks on round E (the
states the policy of that round visited, before it was fitted to them: the
training record's `new_states_before_fit`), with the trainer's loss (expected
regret over tau plus ce x cross-entropy to softmax(-regret/tau)). Prints the share
of acceptable (regret <= 0.15) and near-optimal (<= 0.02) picks and the mean
regret. Options vary the inputs' standardisation, width, depth, regularisation,
data size and ensemble size, to see what limits the network.

Needs a full PyTorch (e.g. the .venv-bench that scripts/bench_forecast.sh makes):
  (a Rust caller of train_with with TrainConfig { dump_dir: Some("/tmp/dump"), .. })
  .venv-bench/bin/python scripts/pusher_offline_fit.py --dir /tmp/dump --eval 5 --std
"""
import argparse
import glob
import os
import sys

import numpy as np
import torch
import torch.nn as nn

N_PRIMITIVES = 11
ACCEPTABLE, NEAR_OPTIMAL = 0.15, 0.02


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--dir', required=True, help='TrainConfig::dump_dir of a training run')
    p.add_argument('--features', type=int, default=140, help='features per row (N_FEATURES)')
    p.add_argument('--eval', type=int, default=-1, help='round scored (default: the last)')
    p.add_argument('--within', action='store_true',
                   help='score the last 20%% of every round 0..E instead (same distribution)')
    p.add_argument('--hidden', type=int, default=256)
    p.add_argument('--layers', type=int, default=2)
    p.add_argument('--epochs', type=int, default=40)
    p.add_argument('--std', action='store_true', help='standardise the inputs')
    p.add_argument('--wd', type=float, default=0.0, help='AdamW weight decay')
    p.add_argument('--dropout', type=float, default=0.0)
    p.add_argument('--noise', type=float, default=0.0, help='input noise (in feature std units)')
    p.add_argument('--ce', type=float, default=0.2)
    p.add_argument('--tau', type=float, default=0.03)
    p.add_argument('--max-train', type=int, default=0, help='subsample the training rows')
    p.add_argument('--members', type=int, default=1, help='ensemble size (mean log-probabilities)')
    p.add_argument('--threads', type=int, default=1)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    nf, width = a.features, a.features + N_PRIMITIVES + 1
    files = sorted(glob.glob(os.path.join(a.dir, 'round*.bin')),
                   key=lambda f: int(os.path.basename(f)[5:-4]))
    if len(files) < 2:
        sys.exit(f'{a.dir}: needs at least two round*.bin files')
    rounds = [np.fromfile(f, dtype='<f4') for f in files]
    if any(r.size % width for r in rounds):
        sys.exit(f'rows are not {width} floats wide: is --features right?')
    rounds = [r.reshape(-1, width) for r in rounds]
    ev = a.eval if a.eval >= 0 else len(rounds) - 1
    if not 1 <= ev < len(rounds):
        sys.exit(f'--eval must be in 1..{len(rounds) - 1}')
    if a.within:
        train = np.concatenate([r[:int(0.8 * len(r))] for r in rounds[:ev + 1]])
        test = np.concatenate([r[int(0.8 * len(r)):] for r in rounds[:ev + 1]])
    else:
        train, test = np.concatenate(rounds[:ev]), rounds[ev]
    if a.max_train:
        train = train[np.random.default_rng(0).permutation(len(train))[:a.max_train]]

    def split(d):
        x = torch.tensor(d[:, :nf])
        c = torch.tensor(d[:, nf:nf + N_PRIMITIVES]).clamp(-1, 2)
        return x, c - c.min(1, keepdim=True).values

    xtr, rtr = split(train)
    xte, rte = split(test)
    mu, sd = xtr.mean(0), xtr.std(0).clamp_min(1e-3)
    if a.std:
        xtr, xte = (xtr - mu) / sd, (xte - mu) / sd
    ytr = torch.softmax(-rtr / a.tau, 1)

    def score(logp, r):
        reg = r.gather(1, logp.argmax(1, keepdim=True))[:, 0]
        return {'acceptable': round(float((reg <= ACCEPTABLE).float().mean()), 4),
                'near_optimal': round(float((reg <= NEAR_OPTIMAL).float().mean()), 4),
                'regret': round(float(reg.mean()), 4)}

    test_logps = []
    for m in range(a.members):
        torch.manual_seed(m)
        layers, n = [], nf
        for _ in range(a.layers):
            layers += [nn.Linear(n, a.hidden), nn.ReLU()] + ([nn.Dropout(a.dropout)] if a.dropout else [])
            n = a.hidden
        net = nn.Sequential(*layers, nn.Linear(n, N_PRIMITIVES))
        opt = (torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=a.wd) if a.wd
               else torch.optim.Adam(net.parameters(), lr=1e-3))
        for ep in range(a.epochs):
            for g in opt.param_groups:
                g['lr'] = 3e-4 if 3 * ep >= 2 * a.epochs else 1e-3
            perm = torch.randperm(len(xtr))
            for s in range(0, len(xtr), 256):
                i = perm[s:s + 256]
                x = xtr[i]
                if a.noise:
                    x = x + a.noise * torch.randn_like(x) * (1.0 if a.std else sd)
                lp = torch.log_softmax(net(x), 1)
                loss = (lp.exp() * rtr[i]).sum(1).mean() / a.tau - a.ce * (ytr[i] * lp).sum(1).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()
        net.eval()
        with torch.no_grad():
            train_fit = score(torch.log_softmax(net(xtr), 1), rtr)
            test_logps.append(torch.log_softmax(net(xte), 1))
    print({'args': ' '.join(sys.argv[1:]), 'train_rows': len(xtr), 'test_rows': len(xte),
           'train': train_fit, 'test': score(torch.stack(test_logps).mean(0), rte)})


if __name__ == '__main__':
    main()
