"""Issue 2/7: how far can batching M stage-1 rounds go?  The update step against its limit.

    python benchmarks/stage1_limit.py        (run it on a quiet machine)

Times one stage-1 update step (mcc-paper nets: actor 40-40, critic 400-400, batch of one
transition per round) for M = 1 and M = 10 rounds, two ways:

* ``autograd``: the shipped step (stacked weights, baddbmm, autograd, one fused Adam);
* ``compiled``: the critic's gradient written by hand (rank-one outer products) and fused into
  Adam, compiled with torch.compile -- close to the memory-traffic floor;

and the machine's memory bandwidth (a large tensor copy), which sets that floor: each step must
read and write every critic weight's p, m, v.  Writes benchmarks/results/stage1-limit.md.
"""

from __future__ import annotations

import time
from pathlib import Path

import torch
from torch.nn import functional as F

from gaac.nets import BatchedMLP, gaussian_head

OUT = Path(__file__).parent / "results" / "stage1-limit.md"


def autograd_step(M: int):
    S, A = 2, 1
    actor, critic = BatchedMLP(M, [S, 40, 40, 2 * A]), BatchedMLP(M, [S, 400, 400, 1])
    oa = torch.optim.Adam(actor.parameters(), lr=1e-5, fused=True)
    oc = torch.optim.Adam(critic.parameters(), lr=5e-4, fused=True)
    s, s2, r, eps = torch.randn(M, S), torch.randn(M, S), torch.randn(M), torch.randn(M, A)

    def step(_t: float) -> None:
        mu, sigma = gaussian_head(actor(s[:, None, :])[:, 0, :], A)
        a = (mu + sigma * eps).detach()
        vals = critic(torch.stack([s, s2], 1))[..., 0]
        delta = r + 0.99 * vals[:, 1].detach() - vals[:, 0]
        logp = -(((a - mu) / sigma) ** 2).sum(-1) / 2 - torch.log(sigma).sum(-1)
        oa.zero_grad()
        oc.zero_grad()
        (delta.pow(2).sum() + (-logp * delta.detach()).sum()).backward()
        oa.step()
        oc.step()

    return step


def compiled_critic_step(M: int):
    S, H = 2, 400
    P = [torch.randn(M, S, H) * 0.1, torch.zeros(M, 1, H), torch.randn(M, H, H) * 0.05]
    P += [torch.zeros(M, 1, H), torch.randn(M, H, 1) * 0.05, torch.zeros(M, 1, 1)]
    m, v = [torch.zeros_like(p) for p in P], [torch.zeros_like(p) for p in P]
    s, s2, r = torch.randn(M, 1, S), torch.randn(M, 1, S), torch.randn(M, 1, 1)
    lr, b1, b2, eps = 5e-4, 0.9, 0.999, 1e-8

    def step(t: float) -> None:
        W1, c1, W2, c2, W3, c3 = P
        x = torch.cat([s, s2], 1)
        z1 = torch.baddbmm(c1, x, W1)
        h1 = F.elu(z1)
        z2 = torch.baddbmm(c2, h1, W2)
        h2 = F.elu(z2)
        V = torch.baddbmm(c3, h2, W3)
        g3 = -2 * (r + 0.99 * V[:, 1:2] - V[:, 0:1])
        g2 = (g3 * W3.transpose(1, 2)) * torch.where(z2[:, :1] > 0, 1.0, torch.exp(z2[:, :1]))
        g1 = torch.bmm(g2, W2.transpose(1, 2)) * torch.where(
            z1[:, :1] > 0, 1.0, torch.exp(z1[:, :1])
        )
        grads = [x[:, :1].transpose(1, 2) * g1, g1, h1[:, :1].transpose(1, 2) * g2, g2]
        grads += [h2[:, :1].transpose(1, 2) * g3, g3]
        for p, mm, vv, g in zip(P, m, v, grads, strict=True):
            mm.mul_(b1).add_(g, alpha=1 - b1)
            vv.mul_(b2).addcmul_(g, g, value=1 - b2)
            p.addcdiv_(mm, (vv / (1 - b2**t)).sqrt_().add_(eps), value=-lr / (1 - b1**t))

    return torch.compile(step)


def per_step_ms(step, iters: int = 400) -> float:
    for i in range(40):
        step(float(i + 1))
    t = time.perf_counter()
    for i in range(iters):
        step(float(i + 41))
    return (time.perf_counter() - t) / iters * 1e3


def bandwidth_gbs() -> float:
    a, b = torch.ones(64 * 2**20 // 4), torch.empty(64 * 2**20 // 4)
    for _ in range(3):
        b.copy_(a)
    t = time.perf_counter()
    for _ in range(20):
        b.copy_(a)
    return 20 * 2 * a.numel() * 4 / (time.perf_counter() - t) / 1e9


def main() -> None:
    torch.set_num_threads(2)
    bw = bandwidth_gbs()
    rows = []
    for name, make in (
        ("autograd (shipped)", autograd_step),
        ("compiled critic", compiled_critic_step),
    ):
        t1, t10 = per_step_ms(make(1)), per_step_ms(make(10))
        rows.append((name, t1, t10, 10 * t1 / t10))
        print(f"{name}: M=1 {t1:.3f} ms, M=10 {t10:.3f} ms, ratio {10 * t1 / t10:.2f}", flush=True)
    critic = 2 * 400 + 400 + 400 * 400 + 400 + 400 + 1
    floor_mb = 10 * critic * 4 * 7 / 1e6  # p, m, v read + written, g read: 7 passes
    lines = [
        "# Stage 1: the batched update step against its limit",
        "",
        f"Produced by: `python benchmarks/stage1_limit.py` ({torch.__version__}, 2 threads,"
        " other jobs paused).",
        "",
        "| update step | M = 1 (ms) | M = 10 (ms) | 10 x t(1) / t(10) |",
        "| --- | --- | --- | --- |",
        *[f"| {n} | {a:.3f} | {b:.3f} | {c:.2f} |" for n, a, b, c in rows],
        "",
        f"Copy bandwidth: {bw:.1f} GB/s.  Ten 400-400 critics hold {10 * critic / 1e6:.2f} M"
        f" weights; one Adam step moves at least ~{floor_mb:.0f} MB of p, m, v and g, i.e."
        f" >= {floor_mb / 1e3 / bw * 1e3:.2f} ms at that bandwidth for M = 10.",
    ]
    OUT.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
