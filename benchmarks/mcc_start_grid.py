"""Where a MountainCar policy fails: its a = mu from every start of a fine grid, not 100 draws.

    python benchmarks/mcc_start_grid.py RUN_DIR [RUN_DIR ...] [--points 4001] [--out FILE.md]

MountainCarContinuous-v0 starts at rest (v = 0) at a position uniform in [-0.6, -0.4].  A policy
that fails does so from a narrow band of those positions (beside the closed-loop balance point
near the valley bottom), so 100 or even 1,000 random episodes estimate its failing share
poorly.  This script runs each run folder's deployed policy from ``--points`` evenly spaced
start positions at once, with the env's own equations vectorised in numpy (float32 state, as
the env stores it), and first checks that step against ``env.step`` on random states and
actions: a mismatch stops the script.  It reports the failing share of the start range, where
the failing bands lie, the grid's mean return (the expected return over the start
distribution, up to the grid's resolution) and the slowest success.

It also reports the policy's closed-loop balance points at rest in the start range (where
``0.0015 mu(x, 0)`` balances gravity, ``0.0025 cos 3x``) and the spectral radius there of the
env's closed-loop step ``(x, v) -> (x + v', v')``, ``v' = v + 0.0015 mu(x, v) - 0.0025 cos 3x``
(the policy's slopes by central differences): a start at distance d from such a point escapes
as ``rho^t d``, so the failing band narrows as rho grows.  Where the run folder holds the model
route's dynamics ensemble, the radius the search saw (``gaac.balance.closed_loop_rho``: the
members' mean Jacobian at their own balance points) stands beside it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from gaac import artifacts
from gaac.artifacts import write_text
from gaac.balance import balance_points, closed_loop_rho
from gaac.dynamics import DynamicsModel
from gaac.rollouts import batched_mu, flat_weights
from gaac.runfolder import DYNAMICS, load_policy

LOW, HIGH, LIMIT = -0.6, -0.4, 999


def step(x: np.ndarray, v: np.ndarray, a: np.ndarray):
    """MountainCarContinuous-v0's step on float32 states and actions, in the env's own
    arithmetic (float32, the cosine in float64) -> (x, v, reward, terminated)."""
    f32 = np.float32
    gravity = 0.0025 * np.cos((f32(3) * x).astype(np.float64))
    # an action inside [-1, 1] stays float32 (the push in float32); a clipped one becomes the
    # Python float +-1.0, and the push is then taken in float64 before joining v
    inside = (force := np.clip(a, f32(-1.0), f32(1.0))) == a
    push = np.where(
        inside,
        (force * f32(0.0015) - gravity.astype(f32)).astype(np.float64),
        np.sign(a).astype(np.float64) * 0.0015 - gravity,
    )
    v = (v + push.astype(f32)).astype(f32)
    v = np.clip(v, f32(-0.07), f32(0.07))
    x = (x + v).astype(f32)
    at_wall = x <= f32(-1.2)
    x = np.clip(x, f32(-1.2), f32(0.6))
    v = np.where(at_wall & (v < 0), f32(0), v)
    term = (x >= f32(0.45)) & (v >= 0)
    r = 100.0 * term - 0.1 * a.astype(np.float64) ** 2
    return x, v, r, term


def check_step(trials: int = 2000) -> None:
    """The vectorised step equals the env's own on random states and actions (or stop)."""
    env = gym.make("MountainCarContinuous-v0").unwrapped
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    for _ in range(trials):
        s = np.array([rng.uniform(-1.2, 0.6), rng.uniform(-0.07, 0.07)], np.float32)
        a = np.array([rng.uniform(-1.5, 1.5)], np.float32)
        env.state = s.copy()
        obs, r, term, _, _ = env.step(a)
        x, v, r2, t2 = step(s[:1].copy(), s[1:].copy(), a.copy())
        got = np.array([x[0], v[0]], np.float32)
        if not (np.array_equal(got, obs) and bool(t2[0]) == term and abs(r2[0] - r) < 1e-5):
            raise SystemExit(f"the vectorised step differs from env.step at s={s}, a={a}")


def _mu(policy, x: np.ndarray, v: np.ndarray) -> np.ndarray:
    obs = torch.as_tensor(np.stack([x, v], 1).astype(np.float32))
    return np.clip(policy.act(obs, True).numpy()[:, 0].astype(np.float64), -1.0, 1.0)


def _push(policy, x: np.ndarray) -> np.ndarray:
    """The velocity change at rest: 0.0015 mu(x, 0) - 0.0025 cos 3x."""
    return 0.0015 * _mu(policy, x, np.zeros_like(x)) - 0.0025 * np.cos(3 * x)


def balance_radii(policy, h: float = 1e-4) -> list[tuple[float, float]]:
    """``[(x*, rho)]``: each balance point at rest in the start range (a sign change of the
    push on a grid, refined by bisection) and the spectral radius of the env's closed-loop
    step there."""
    xs = np.linspace(LOW, HIGH, 20001)
    push = _push(policy, xs)
    out = []
    for i in np.flatnonzero(np.sign(push[:-1]) != np.sign(push[1:])):
        lo, hi = xs[i], xs[i + 1]
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if np.sign(_push(policy, np.array([mid]))[0]) == np.sign(push[i]):
                lo = mid
            else:
                hi = mid
        x, one, zero = np.array([0.5 * (lo + hi)]), np.array([h]), np.array([0.0])
        mu_v = (_mu(policy, x, one) - _mu(policy, x, -one))[0] / (2 * h)
        mu_x = (_mu(policy, x + h, zero) - _mu(policy, x - h, zero))[0] / (2 * h)
        a_x, a_v = 0.0015 * mu_x + 0.0075 * np.sin(3 * x[0]), 0.0015 * mu_v
        jac = np.array([[1 + a_x, 1 + a_v], [a_x, 1 + a_v]])
        out.append((float(x[0]), float(np.abs(np.linalg.eigvals(jac)).max())))
    return out


def model_radius(run_dir: Path, cfg, policy) -> float | None:
    """The radius the model route's search saw for the deployed policy (None without a model,
    or where no member balances in the start box): its members' balance points found as the
    search finds them (gaac.balance.balance_points, 8 starts spread over the box), their mean
    Jacobian's radius."""
    manifest = artifacts.read_manifest(run_dir)
    if DYNAMICS not in manifest.get("artifacts", {}):
        return None
    m = cfg.model
    model = DynamicsModel(2, 1, m.hidden, m.members)
    artifacts.load_module(
        artifacts.verify(run_dir, DYNAMICS, manifest), model, ("obs_low", "obs_high")
    )
    flat = flat_weights(policy)[None]
    lo, hi = torch.tensor([LOW, 0.0]), torch.tensor([HIGH, 0.0])  # the start box, at rest
    inits = torch.stack([torch.linspace(LOW, HIGH, 10)[1:-1], torch.zeros(8)], 1)
    act_box = (policy.act_low, policy.act_high)

    def mu(states):
        return batched_mu(policy, flat, states)

    points, found = balance_points(model, mu, 1, lo, hi, inits, act_box)
    rho, any_found = closed_loop_rho(model, mu, points, found, act_box)
    return float(rho[0]) if bool(any_found[0]) else None


def sweep(run_dir: Path, points: int) -> dict:
    cfg, _, policy = load_policy(run_dir)
    x0 = np.linspace(LOW, HIGH, points).astype(np.float32)
    x, v = x0.copy(), np.zeros(points, np.float32)
    ret, done, steps = np.zeros(points), np.zeros(points, bool), np.full(points, LIMIT)
    for t in range(LIMIT):
        obs = torch.as_tensor(np.stack([x, v], 1))
        a = policy.act(obs, True).numpy()[:, 0]
        x2, v2, r, term = step(x, v, a)
        live = ~done
        ret += np.where(live, r, 0.0)
        steps = np.where(live & term, t + 1, steps)
        x, v = np.where(live, x2, x), np.where(live, v2, v)
        done |= term
        if done.all():
            break
    bad = ~done
    edges = np.flatnonzero(np.diff(np.r_[0, bad.astype(int), 0]))
    bands = [(float(x0[i]), float(x0[j - 1])) for i, j in zip(edges[::2], edges[1::2], strict=True)]
    return {
        "failed_share": float(bad.mean()),
        "bands": bands,
        "mean": float(ret.mean()),
        "slowest_success": int(steps[done].max()) if done.any() else None,
        "radii": balance_radii(policy),
        "model_radius": model_radius(run_dir, cfg, policy),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("runs", nargs="+", type=Path, help="finished MountainCar run folders")
    ap.add_argument("--points", type=int, default=4001, help="start positions in [-0.6, -0.4]")
    ap.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = ap.parse_args()
    if args.points < 2:
        ap.error(f"--points {args.points}: at least 2 are needed")
    check_step()
    lines = [
        f"Produced by: `python benchmarks/mcc_start_grid.py ... --points {args.points}` "
        "(a = μ from every start position of the grid, v = 0)",
        "",
        "| run | grid mean | failed share of the start range | failing bands (x) | slowest success (steps) | balance point x*: radius (env) | radius (model) |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for run in args.runs:
        r = sweep(run, args.points)
        bands = ", ".join(f"{a:.4f} … {b:.4f}" for a, b in r["bands"]) or "–"
        name = "/".join(run.parts[-4:-1]) if run.name == "run" else str(run)
        radii = ", ".join(f"{x:.4f}: {rho:.4f}" for x, rho in r["radii"]) or "–"
        mr = "–" if r["model_radius"] is None else f"{r['model_radius']:.4f}"
        lines.append(
            f"| {name} | {r['mean']:.2f} | {100 * r['failed_share']:.2f} % | {bands} | "
            f"{r['slowest_success']} | {radii} | {mr} |"
        )
        print(lines[-1], flush=True)
    if args.out is not None:
        write_text(args.out, "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
