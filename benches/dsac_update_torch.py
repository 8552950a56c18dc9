#!/usr/bin/env python3
"""One full DSAC update in PyTorch, the same as `huauv bench dsac` does in burn.

Run by hand (it is not part of the tests), on the same machine, one after the other:

    pip install torch
    python3 benches/dsac_update_torch.py --threads 2
    python3 benches/dsac_update_torch.py --threads 2 --hand-gradient
    huauv bench dsac

Same sizes (batch 256, observation 45, action 2, two hidden layers of 256, 64 quantiles), the
same steps in the same order (target with the quantile-wise min and the entropy term; both
critics with the quantile Huber loss over all N x N pairs; the actor through the min of the
critics' means; the temperature; Polyak target update), Adam with lr 1e-3 and eps 1e-8.
"""

import argparse
import time

import torch
import torch.nn as nn


def mlp(i, h, o):
    return nn.Sequential(nn.Linear(i, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, o))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--updates", type=int, default=50)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--hidden", type=int, default=256)
    p.add_argument("--quantiles", type=int, default=64)
    p.add_argument("--hand-gradient", action="store_true",
                   help="the loss's gradient in the critics' outputs by hand, as huauv does, "
                        "instead of autodiff through the N x N pairs; critics frozen in the "
                        "actor step")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    B, O, A, H, N = a.batch, 45, 2, a.hidden, a.quantiles
    actor = mlp(O, H, 2 * A)
    critics = [mlp(O + A, H, N) for _ in range(2)]
    targets = [mlp(O + A, H, N) for _ in range(2)]
    for t, c in zip(targets, critics):
        t.load_state_dict(c.state_dict())
    log_alpha = torch.zeros(1, requires_grad=True)
    opt_a = torch.optim.Adam(actor.parameters(), lr=1e-3, eps=1e-8)
    opt_c = [torch.optim.Adam(c.parameters(), lr=1e-3, eps=1e-8) for c in critics]
    opt_alpha = torch.optim.Adam([log_alpha], lr=1e-3, eps=1e-8)
    tau = ((torch.arange(N) + 0.5) / N).view(1, N, 1)
    obs, nobs = torch.randn(B, O), torch.randn(B, O)
    act, rew, done = torch.tanh(torch.randn(B, A)), torch.randn(B, 1), torch.zeros(B, 1)

    def sample(o):
        out = actor(o)
        mu, log_std = out[:, :A], out[:, A:].clamp(-20, 2)
        eps = torch.randn_like(mu)
        pre = mu + log_std.exp() * eps
        a_ = torch.tanh(pre)
        logp = (-0.5 * eps.pow(2) - log_std - 0.5 * torch.log(torch.tensor(2 * torch.pi))
                - torch.log(1 - a_.pow(2) + 1e-6)).sum(1, keepdim=True)
        return a_, logp

    def update():
        alpha = log_alpha.exp().detach()
        with torch.no_grad():
            na, nlogp = sample(nobs)
            x = torch.cat([nobs, na], 1)
            z = torch.min(targets[0](x), targets[1](x))
            y = rew + 0.99 * (1 - done) * (z - alpha * nlogp)
        # The actor through the critics as they are before this update's critic step, as
        # huauv (and the reference code) does.
        if a.hand_gradient:
            for c in critics:
                c.requires_grad_(False)
        pa, logp = sample(obs)
        x = torch.cat([obs, pa], 1)
        q = torch.min(critics[0](x).mean(1, keepdim=True), critics[1](x).mean(1, keepdim=True))
        la = (alpha * logp - q).mean()
        opt_a.zero_grad()
        la.backward()
        opt_a.step()
        if a.hand_gradient:
            for c in critics:
                c.requires_grad_(True)
        for c, o in zip(critics, opt_c):
            zc = c(torch.cat([obs, act], 1))
            o.zero_grad()
            if a.hand_gradient:
                with torch.no_grad():
                    u = y.unsqueeze(1) - zc.unsqueeze(2)  # [B, i, j]
                    w = (tau - (u < 0).float()).abs()
                    grad = -(w * u.clamp(-1.0, 1.0)).sum(2) / (B * N)
                zc.backward(grad)
            else:
                u = y.unsqueeze(1) - zc.unsqueeze(2)  # [B, i, j]
                huber = torch.where(u.abs() <= 1.0, 0.5 * u.pow(2), u.abs() - 0.5)
                loss = ((tau - (u < 0).float()).abs() * huber).sum(2).mean()
                loss.backward()
            o.step()
        lalpha = -(log_alpha * (logp.detach() + (-A))).mean()
        opt_alpha.zero_grad()
        lalpha.backward()
        opt_alpha.step()
        with torch.no_grad():
            for t, c in zip(targets, critics):
                for pt, pc in zip(t.parameters(), c.parameters()):
                    pt.mul_(0.995).add_(0.005 * pc)

    for _ in range(3):
        update()
    t0 = time.perf_counter()
    for _ in range(a.updates):
        update()
    ms = (time.perf_counter() - t0) * 1e3 / a.updates
    how = "hand loss gradient" if a.hand_gradient else "autodiff through the pairs"
    print(f"pytorch {torch.__version__}, {a.threads} threads, {how}: one DSAC update "
          f"{ms:.2f} ms (batch {B}, hidden {H}x{H}, {N} quantiles)")


if __name__ == "__main__":
    main()
