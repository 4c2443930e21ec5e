"""Stage 2 in a learned model (route 'policy'): batched paths equal plain ones, a policy the
model judges worse is never kept, and a run killed in the new stage resumes to the same files."""

import copy
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gaac import apply_overrides, make_preset, run
from gaac.config import (
    BALANCE_WEIGHT,
    EnsembleConfig,
    GuardsConfig,
    ModelConfig,
    SearchConfig,
    SearchGAConfig,
)
from gaac.io.artifacts import sha256
from gaac.nets import fast_elu
from gaac.progress import KILL_ENV
from gaac.stage2.model.balance import balance_points, closed_loop_rho, probe_starts
from gaac.stage2.model.dynamics import DynamicsModel
from gaac.stage2.model.rollouts import (
    SURVIVAL_FLOOR,
    Draws,
    Tally,
    _grouped_returns,
    batched_mu,
    flat_weights,
    gene_index,
    gene_weights,
    model_returns,
    pessimistic,
    returns_of,
)
from gaac.stage2.model.scoring import scorer, stratified_starts
from gaac.stage2.model.search import accept, goal_episodes, reaches_goal, success_guard

TINY_SEARCH = {
    "starts": 4,
    "validation_starts": 4,
    "iterations": 2,
    "ga": {"population": 6, "parents": 4, "generations": 2},
}
TINY_MODEL = {"route": "policy", "ensemble": {"max_epochs": 4}, "search": TINY_SEARCH}


def model_overrides(guards=None, **search):
    """TINY_MODEL with ``search`` fields (model.search.*) and ``guards`` (model.guards.*)."""
    out = {**TINY_MODEL, "search": {**TINY_SEARCH, **search}}
    return {**out, "guards": guards} if guards else out


def tiny(seed=1, guards=None, **search):
    over = model_overrides(guards, **search)
    return apply_overrides(make_preset("smoke"), {"seed": seed, "model": over})


def tiny_search(**fields):
    """The search config of TINY_MODEL (the default GA operators) with ``fields``."""
    base = {k: v for k, v in TINY_SEARCH.items() if k != "ga"}
    return SearchConfig(**{**base, "ga": SearchGAConfig(), **fields})


def keeps_nothing(monkeypatch):
    """Every GA run's best is refused (what a search that keeps nothing deploys: its start)."""
    import gaac.stage2.model.search as ps

    monkeypatch.setattr(ps, "accept", lambda *_: False)


@pytest.fixture(scope="module")
def model_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("model") / "run"
    return run(tiny(), out_dir=out, progress=False), out


def test_batched_mu_equals_each_policy_alone(model_run):
    res, _ = model_run
    policy = res.policy
    base = flat_weights(policy)
    flats = torch.stack([base, base + 0.01 * torch.randn_like(base)])
    states = torch.randn(2, 7, 2)
    together = batched_mu(policy, flats, states)
    for p in range(2):
        alone = copy.deepcopy(policy)
        torch.nn.utils.vector_to_parameters(flats[p], alone.net.parameters())
        torch.testing.assert_close(together[p], alone(states[p])[0])


def test_head_genes_are_the_mean_outputs_only(model_run):
    policy = model_run[0].policy
    idx = gene_index(policy, "head")
    H, A = policy.hidden[-1], policy.act_dim
    assert len(idx) == H * A + A
    bumped = flat_weights(policy).clone()
    bumped[idx] += 1.0
    states = torch.randn(5, 2)
    mu = batched_mu(policy, bumped[None], states[None])[0]
    moved = copy.deepcopy(policy)
    torch.nn.utils.vector_to_parameters(bumped, moved.net.parameters())
    torch.testing.assert_close(moved(states)[1], policy(states)[1])  # sigma untouched
    assert not torch.allclose(mu, policy(states)[0])


def test_the_scale_gene_multiplies_mu_and_leaves_sigma_alone(model_run):
    """model.scale_gene: the factor gene times the (unchanged) head genes gives c x mu, and the
    head genes without it give the policy itself, for 'head' and 'all' genes alike."""
    policy = model_run[0].policy
    base, head = flat_weights(policy), gene_index(policy, "head")
    states = torch.randn(5, 2)
    mu, sigma = policy(states)
    for genes in ("head", "all"):
        idx = gene_index(policy, genes)
        g = base[idx].expand(3, -1)
        c = torch.tensor([[1.0], [0.5], [1.3]])
        flats = gene_weights(base, torch.cat([g, c], 1), idx, head)
        for p in range(3):
            moved = copy.deepcopy(policy)
            torch.nn.utils.vector_to_parameters(flats[p], moved.net.parameters())
            torch.testing.assert_close(moved(states)[0], c[p] * mu)
            torch.testing.assert_close(moved(states)[1], sigma)
        torch.testing.assert_close(gene_weights(base, g, idx, None), base.expand(3, -1))


def test_a_run_with_the_scale_gene_reports_each_runs_factor_inside_its_box(tmp_path):
    """Each GA run's best factor lies in [1 - s, 1 + s]; the search still never ends below its
    start; and the factor is folded into the head: the deployed policy's hidden layers are
    the starting policy's (the plain search's, from the same W_1-trained start)."""
    res = run(tiny(scale_gene=0.4, iterations=2), out_dir=tmp_path / "r", progress=False)
    m = res.summary()["model"]
    for it in m["iterations"]:
        assert 0.6 <= it["scale"] <= 1.4
    assert m["final_validation"] >= m["start_validation"]
    plain = run(tiny(iterations=2), out_dir=tmp_path / "p", progress=False)
    hidden = zip(res.policy.net.weights[:-1], plain.policy.net.weights[:-1], strict=True)
    for a, b in hidden:
        torch.testing.assert_close(a, b)  # the same W_1-trained start: only the head moves


def test_model_rollouts_of_a_population_equal_each_candidate_alone(model_run):
    res, _ = model_run
    model, policy = res.stage2.dynamics, res.policy
    base = flat_weights(policy)
    flats = torch.stack([base, base + 0.05 * torch.randn_like(base), base])
    starts, noise = torch.randn(3, 2) * 0.1, torch.randn(30, 3, 1)
    together = model_returns(model, policy, flats, starts, noise, 0.1)
    for p in range(3):
        alone = model_returns(model, policy, flats[p : p + 1], starts, noise, 0.1)
        assert alone.shape == (1, model.members, 3)
        torch.testing.assert_close(together[p], alone[0], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(together[0], together[2])  # common random numbers


class _Goal(DynamicsModel):
    """x moves by the action; the episode ends (p exactly 1) once x passes 0.5."""

    def step(self, s, a):
        nxt = torch.cat([s[..., :1] + 0.05 * a, s[..., 1:] * 0.9 + a], -1)
        p = (nxt[..., 0] > 0.5).float()
        return nxt, -0.1 * a[..., 0] ** 2 + 100.0 * p, p


def test_head_only_candidates_leave_the_batch_when_ended_and_score_the_same(model_run):
    """The compacted rollouts (candidates differing only in the output layer: the GA's 'head'
    genes) give the returns of the full batch, also when some rollouts end early and others
    run to the horizon."""
    res, _ = model_run
    policy = res.policy
    model = _Goal(2, 1, (4,), members=3)
    base = flat_weights(policy)
    idx = gene_index(policy, "head")
    gen = torch.Generator().manual_seed(0)
    flats = base.expand(6, -1).clone()
    flats[:, idx] += 2.0 * torch.randn(6, len(idx), generator=gen)
    starts = torch.rand(5, 2, generator=gen) - 0.5
    noise = torch.randn(120, 5, 1, generator=gen)
    fast = model_returns(model, policy, flats, starts, noise, 0.3)
    grouped = _grouped_returns(model, policy, flats, starts, noise, 0.3)
    assert ((fast > 50).sum() > 0) and ((fast < 50).sum() > 0)  # some ended, some did not
    torch.testing.assert_close(fast, grouped, rtol=1e-5, atol=1e-4)


class _Fading(DynamicsModel):
    """x drifts by 0.01 a step whatever the action; past x = 0.5 each step ends the episode with
    probability 1/2, so survival halves there and never reaches exactly 0; every step pays 1."""

    def step(self, s, a):
        nxt = s + torch.tensor([0.01, 0.0])
        p = 0.5 * (nxt[..., 0] > 0.5).float()
        return nxt, torch.ones_like(p), p


def _fading_return(x0: float, T: int) -> float:
    """_Fading's return from x0 over T steps, rolled out to the end."""
    alive, ret, x = 1.0, 0.0, x0
    for _ in range(T):
        x += 0.01
        ret += alive
        alive *= 0.5 if x > 0.5 else 1.0
    return ret


def test_a_rollout_ends_once_every_members_survival_is_below_the_floor(model_run):
    """A column whose survival only fades (never exactly 0) stops once every member's is below
    SURVIVAL_FLOOR: it loses at most twice the floor of its return (halving survival), and
    the member steps saved are counted."""
    res, _ = model_run
    policy = res.policy
    model = _Fading(2, 1, (4,), members=3)
    gen = torch.Generator().manual_seed(1)
    base = flat_weights(policy)
    idx = gene_index(policy, "head")
    flats = base.expand(4, -1).clone()
    flats[:, idx] += 2.0 * torch.randn(4, len(idx), generator=gen)
    x0 = [0.005, 0.305, 0.455, 0.605, -2.0]  # the last never passes 0.5: it runs to the horizon
    starts = torch.tensor([[x, 0.0] for x in x0])
    T = 120
    noise = torch.randn(T, 5, 1, generator=gen)
    tally = Tally()
    fast = returns_of(model, policy, flats, [Draws(starts, noise, 0.3)], tally)[0]
    grouped = _grouped_returns(model, policy, flats, starts, noise, 0.3)
    torch.testing.assert_close(fast, grouped, rtol=1e-5, atol=1e-4)
    full = torch.tensor([_fading_return(x, T) for x in x0])
    assert bool((fast <= full + 1e-4).all())
    assert float((full - fast).max()) <= 2 * SURVIVAL_FLOOR + 1e-4
    assert float(fast[..., -1].min()) == T  # the column that never fades runs to the end
    assert 0 < tally.steps < 3 * 4 * 5 * T  # the faded ones stopped before the horizon
    assert tally.candidates == 4


def test_draws_rolled_out_in_one_batch_equal_each_alone(model_run):
    """The search scores its ordinary starts and its noise-free probes in one batch: each
    draws' returns are those of its own batch (to float rounding)."""
    res, _ = model_run
    model, policy = res.stage2.dynamics, res.policy
    gen = torch.Generator().manual_seed(2)
    base = flat_weights(policy)
    idx = gene_index(policy, "head")
    flats = base.expand(3, -1).clone()
    flats[1:, idx] += 0.1 * torch.randn(2, len(idx), generator=gen)
    a = Draws(torch.randn(4, 2, generator=gen) * 0.1, torch.randn(25, 4, 1, generator=gen), 0.1)
    probes = torch.randn(model.members, 3, 2, 2, generator=gen) * 0.1
    b = Draws(probes, torch.zeros(25, 2, 1), 0.0)
    together = returns_of(model, policy, flats, [a, b])
    for d, got in zip((a, b), together, strict=True):
        alone = returns_of(model, policy, flats, [d])[0]
        torch.testing.assert_close(got, alone, rtol=1e-5, atol=1e-5)


def test_ensemble_member_equals_a_one_member_model():
    torch.manual_seed(0)
    big = DynamicsModel(3, 2, (8,), members=4)
    one = DynamicsModel(3, 2, (8,), members=1)
    state = {k: (v[2:3] if k.startswith("net.") else v) for k, v in big.state_dict().items()}
    one.load_state_dict(state)
    s, a = torch.randn(4, 5, 3), torch.randn(4, 5, 2)
    nxt, r, p = big.step(s, a)
    nxt1, r1, p1 = one.step(s[2:3], a[2:3])
    torch.testing.assert_close(nxt[2:3], nxt1)
    torch.testing.assert_close(r[2:3], r1)
    torch.testing.assert_close(p[2:3], p1)


def test_fast_elu_is_torchs_elu_within_one_ulp_of_one_at_every_magnitude():
    """The rollouts' ELU (exp(min(x, 0)) - 1 + max(x, 0)) against torch's own, from -1e4 to
    1e4, zeros, subnormals and infinities included: equal where x >= 0, within 1.2e-7 below."""
    x = torch.cat([
        torch.linspace(-30, 30, 100_001), torch.logspace(-40, 4, 2_000), -torch.logspace(-40, 4, 2_000),
        torch.tensor([0.0, -0.0, float("inf"), float("-inf")]),
    ])  # fmt: skip
    want = torch.nn.functional.elu(x)
    got = fast_elu(x.clone())
    assert torch.equal(got[x >= 0], want[x >= 0])
    finite = torch.isfinite(x)
    assert float((got - want)[finite].abs().max()) <= 1.2e-7
    assert got[~finite].tolist() == [float("inf"), -1.0]


def test_the_rollout_step_is_the_models_step_to_float_rounding():
    """The rollouts step the ensemble by ``rollout_step`` (the standardisation folded into the
    first and last layers, the fast ELU): what ``step`` predicts, to float rounding, also with
    one hidden layer or none and with the observation box binding; a hand-written model keeps
    its own step."""
    torch.manual_seed(3)
    for hidden in ((8, 8), (8,), ()):
        model = DynamicsModel(3, 2, hidden, members=4)
        for name in ("x_mean", "d_mean", "r_mean"):
            getattr(model, name).normal_()
        for name in ("x_std", "d_std", "r_std"):
            getattr(model, name).uniform_(0.5, 2.0)
        model.obs_low.fill_(-1.0)
        model.obs_high.fill_(1.0)
        model.bonus.fill_(5.0)
        s, a = torch.randn(4, 7, 3), torch.randn(4, 7, 2)
        with torch.no_grad():
            want, got = model.step(s, a), model.rollout_step()(s, a)
        assert bool((want[0].abs() == 1.0).any())  # the box binds somewhere
        for x, y in zip(want, got, strict=True):
            torch.testing.assert_close(y, x, rtol=1e-5, atol=1e-5)
    goal = _Goal(2, 1, (4,), members=1)
    assert goal.rollout_step() == goal.step


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-1e6, 1e6, allow_nan=False),
    st.floats(-1e6, 1e6) | st.just(float("nan")) | st.just(float("inf")),
)
def test_a_policy_worse_in_the_model_is_never_kept(current, candidate):
    kept = accept(current, candidate)
    if np.isnan(candidate) or candidate <= current:
        assert not kept
    assert kept == (bool(np.isfinite(candidate)) and candidate > current)


def test_the_search_never_ends_below_where_it_started(model_run):
    m = model_run[0].summary()["model"]
    assert m["final_validation"] >= m["start_validation"]
    for it in m["iterations"]:
        if it["kept"]:
            assert it["validation_best"] > it["validation_current"]


def test_stage3_is_the_kept_policy_and_w2_its_labels(model_run):
    res, _ = model_run
    kept = res.stage2.policy
    for a, b in zip(kept.parameters(), res.policy.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert float(np.max(res.stage3.loss)) == 0.0
    d1 = res.stage1.data.select(res.beo.mask)
    assert len(res.stage2.w2) == len(d1)  # every D_1 state relabelled
    with torch.no_grad():
        x = torch.as_tensor(res.scaler(d1.obs))
        np.testing.assert_array_equal(res.stage2.w2.theta, kept.params_scaled(x).numpy())


def test_pessimism_scores_disagreement_low():
    returns = torch.tensor([[1.0, 1.0, 1.0], [3.0, 0.0, 0.0]])[..., None]  # [P, E, K=1]
    assert pessimistic(returns, 0.0).tolist() == [1.0, 1.0]
    assert pessimistic(returns, 1.0)[1] < pessimistic(returns, 1.0)[0]


def test_stratified_starts_put_one_state_in_every_stratum(model_run):
    """The clean start states cover D_o's first-state box evenly: in each dimension that
    varies, every one of the k equal strata holds exactly one state."""
    d_o = model_run[0].stage1.data
    first = d_o.obs[d_o.step == 0]
    lo, hi = first.min(0), first.max(0)
    k = 9
    starts = stratified_starts(d_o, k, np.random.default_rng(0))
    assert starts.shape == (k, first.shape[1])
    assert (starts >= lo - 1e-6).all() and (starts <= hi + 1e-6).all()
    varies = hi > lo
    assert varies.any()
    cells = np.floor((starts[:, varies] - lo[varies]) / (hi - lo)[varies] * k).clip(0, k - 1)
    for j in range(cells.shape[1]):
        assert sorted(cells[:, j].astype(int)) == list(range(k))


def test_model_config_refuses_bad_values():
    with pytest.raises(
        ValueError, match="ModelConfig.route=.pfm. is invalid; accepted: off, policy"
    ):
        ModelConfig(route="pfm")
    with pytest.raises(ValueError, match="ModelConfig.route=.state. is invalid"):
        ModelConfig(route="state")  # the state route is gone
    with pytest.raises(
        ValueError, match=r"SearchConfig.balance_rho=-1.02 is invalid: it must be in \[0, "
    ):
        SearchConfig(balance_rho=-1.02)
    with pytest.raises(ValueError, match=r"SearchConfig.scale_gene=1.0 is invalid.*\[0, 1\)"):
        SearchConfig(scale_gene=1.0)
    with pytest.raises(
        ValueError, match="EnsembleConfig.loss=.l1. is invalid; accepted: mse, huber, auto"
    ):
        EnsembleConfig(loss="l1")
    with pytest.raises(ValueError, match="EnsembleConfig.members=0 is invalid"):
        EnsembleConfig(members=0)
    with pytest.raises(ValueError, match="SearchConfig.genes=.some. is invalid"):
        SearchConfig(genes="some")
    with pytest.raises(ValueError, match="SearchGAConfig.population=5 is invalid"):
        SearchGAConfig(population=5)
    with pytest.raises(ValueError, match="GuardsConfig.success=-1 is invalid"):
        GuardsConfig(success=-1)
    with pytest.raises(ValueError, match="GuardsConfig.real_check_steps=0 is invalid"):
        GuardsConfig(real_check_steps=0)
    for removed in ("holdout", "huber_delta", "balance_weight", "margin", "tail", "kappa"):
        with pytest.raises(TypeError):
            ModelConfig(**{removed: 1.0})  # now a constant, gone, or under model.search


def killed_in_stage2_then_resumed(model: dict, out: Path) -> None:
    """A tiny run with ``model`` (seed 1) killed during stage 2 in a subprocess, then resumed
    here in ``out``; stage 2's files were not written before the kill."""
    code = (
        "from gaac import apply_overrides, make_preset, run\n"
        f"cfg = apply_overrides(make_preset('smoke'), {{'seed': 1, 'model': {model!r}}})\n"
        f"run(cfg, out_dir={str(out)!r}, progress=False)\n"
    )
    env = {**os.environ, KILL_ENV: "stage2"}
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True)
    assert proc.returncode == -9
    assert not (out / "stage2_w2.safetensors").exists()
    assert not (out / "search_policy.safetensors").exists()
    run(None, out_dir=out, progress=False, resume=True)


def test_kill_during_the_model_stage_then_resume_gives_the_same_files(model_run, tmp_path):
    _, reference = model_run
    out = tmp_path / "killed"
    killed_in_stage2_then_resumed(TINY_MODEL, out)
    for name in ("search_policy.safetensors", "dynamics.safetensors", "policy.safetensors"):
        assert sha256(out / name) == sha256(reference / name), name
    assert (out / "model_metrics.json").read_text() == (
        reference / "model_metrics.json"
    ).read_text()


@pytest.mark.parametrize(
    ("gains", "kept"),
    [
        ([1.0, 1.0, 1.0, 1.0, 1.0], True),  # every episode gains
        ([3.0, 1.0, 2.0, 2.5, 1.5], True),  # a mean gain of 2, its standard error 0.35
        ([9.0, -7.0, 8.0, -6.0, 1.0], False),  # a mean gain of 1 inside its noise
        ([-1.0, 0.0, 0.0, 0.0, 0.0], False),  # a loss
    ],
)
def test_the_real_check_keeps_a_gain_only_beyond_two_standard_errors(monkeypatch, gains, kept):
    import gaac.stage2.model.route as ms
    from gaac.envs import env_spec

    start = np.array([10.0, 20.0, 30.0, 40.0, 50.0])
    fake = {"start": start, "final": start + np.array(gains)}
    monkeypatch.setattr(ms, "returns_on_seeds", lambda p, *_: (fake[p], np.full(5, 7, np.int64)))
    cfg = tiny(guards={"real_check": 5})
    check = ms.real_check("start", "final", env_spec(cfg), cfg)
    assert check["kept"] is kept and ms.CHECK_SE == 2.0
    assert check["steps"] == 70 and check["final_returns"] == list(fake["final"])
    assert check["gain_se"] == pytest.approx(np.std(gains, ddof=1) / np.sqrt(5))


def test_real_check_keeps_the_search_only_where_the_real_env_agrees(tmp_path, monkeypatch):
    import gaac.stage2.model.route as ms
    import gaac.stage2.model.search as ps
    from gaac.stage3.distill import distill

    res = run(tiny(guards={"real_check": 2}), out_dir=tmp_path / "kept", progress=False)
    check = res.stage2.metrics.get("real_check")
    if check is not None:  # the search changed the policy: two real episodes of each judged it
        assert check["episodes"] == 2 and len(check["start_returns"]) == 2
        assert check["kept"] == (check["final"] - check["start"] > 2 * check["gain_se"])
        assert res.env_steps == res.scaler_steps + res.stage1.env_steps + check["steps"]
        assert res.summary()["stage2_steps"] == check["steps"] > 0
    # a check the final policy loses: the starting policy (trained on W_1) is kept
    real = ms.real_check

    def losing(start, final, spec, cfg, device="cpu"):
        out = real(start, final, spec, cfg, device)
        return {**out, "final": out["start"] - 1.0, "kept": False}

    monkeypatch.setattr(ms, "real_check", losing)
    monkeypatch.setattr(ps, "accept", lambda *_: True)  # the model keeps every GA's best
    lost = run(tiny(guards={"real_check": 2}), out_dir=tmp_path / "lost", progress=False)
    assert lost.stage2.metrics["real_check"]["kept"] is False
    start = distill(
        lost.stage1.data.select(lost.beo.mask),
        lost.spec,
        lost.scaler,
        lost.config.distill,
        lost.config.seed,
    ).policy
    np.testing.assert_array_equal(
        flat_weights(lost.stage2.policy).numpy(), flat_weights(start).numpy()
    )
    resumed = run(out_dir=tmp_path / "lost", resume=True, progress=False)
    assert resumed.env_steps == lost.env_steps  # the check's steps come back with stage 2


def test_a_model_run_on_an_unbounded_observation_box_resumes(tmp_path):
    # MuJoCo's observation box is +-inf: the model keeps it, and the folder must load it back
    cfg = apply_overrides(tiny(), {"env_id": "InvertedPendulum-v5"})
    first = run(cfg, out_dir=tmp_path / "ip", progress=False)
    assert torch.isinf(first.stage2.dynamics.obs_high).all()
    again = run(out_dir=tmp_path / "ip", resume=True, progress=False)
    assert torch.isinf(again.stage2.dynamics.obs_high).all()
    np.testing.assert_array_equal(
        again.evaluation["deterministic"].returns, first.evaluation["deterministic"].returns
    )


def test_a_diverging_model_rollout_earns_the_floor_never_a_nan():
    from gaac.stage2.model.dynamics import DynamicsModel
    from gaac.stage3.distill import new_policy

    class Exploding(DynamicsModel):
        def step(self, s, a):  # states double each step: they overflow float32 within ~130
            return s * 2.0 + 1.0, torch.ones(s.shape[:-1]), torch.zeros(s.shape[:-1])

    model = Exploding(2, 1, (4,), 2)
    model.r_mean.fill_(1.0)
    model.r_std.fill_(0.5)
    from gaac.envs import StateScaler, check_env_id

    spec = check_env_id("MountainCarContinuous-v0")
    policy = new_policy(spec, (4,), StateScaler.identity(2))
    flat = flat_weights(policy)[None]
    T = 200
    ret = model_returns(model, policy, flat, torch.ones(3, 2), torch.zeros(T, 3, 1), 0.0)
    assert torch.isfinite(ret).all()
    overflow = 127  # 2**128 overflows float32: reward 1 until then, then 1 - 3 * 0.5 = -0.5
    assert ret.max() < overflow and ret.min() > overflow - 0.5 * (T - overflow) - 10


class _Drift(DynamicsModel):
    """x is pulled towards ``centre`` (where the step leaves it in place, whatever the
    action's sign) plus the action; y never moves; never terminates."""

    centre = 0.3

    def step(self, s, a):
        dx = -0.2 * (s[..., :1] - self.centre) + 0.1 * a
        nxt = torch.cat([s[..., :1] + dx, s[..., 1:]], -1)
        return nxt, torch.zeros_like(s[..., 0]), torch.zeros_like(s[..., 0])


def test_balance_points_are_found_where_the_step_leaves_the_state_in_place():
    """The search finds, per member and candidate, the state the closed loop holds still
    (inside the box, fixed dimensions kept); with none in the box, it reports none."""
    model = _Drift(2, 1, (4,), members=2)
    lo, hi = torch.tensor([0.0, 0.5]), torch.tensor([1.0, 0.5])  # y fixed by the box
    inits = torch.tensor([[0.05, 0.5], [0.9, 0.5], [0.6, 0.5]])
    box = (torch.tensor([-1.0]), torch.tensor([1.0]))

    def zero(states):  # two candidates: a = 0, and a = 0.5 (balance at x = 0.55)
        return torch.stack([torch.zeros_like(states[0, :, :1]), 0.5 + 0 * states[1, :, :1]])

    points, found = balance_points(model, zero, 2, lo, hi, inits, box)
    assert found.all()
    torch.testing.assert_close(
        points[..., 0], torch.tensor([[0.3, 0.55], [0.3, 0.55]]), atol=2e-4, rtol=0
    )
    assert (points[..., 1] == 0.5).all()
    _Drift.centre = 5.0  # the balance point leaves the box: none found
    try:
        _, none = balance_points(model, zero, 2, lo, hi, inits, box)
    finally:
        _Drift.centre = 0.3
    assert not none.any()


class _Saturating(DynamicsModel):
    """x is pulled towards 0.7 at a rate that saturates far from it (a plain Newton step from
    there overshoots far out of the box); y drifts by a constant the box cannot undo."""

    def step(self, s, a):
        dx = -0.05 * torch.tanh(8.0 * (s[..., :1] - 0.7))
        nxt = torch.cat([s[..., :1] + dx, s[..., 1:] + 0.01], -1)
        return nxt, torch.zeros_like(s[..., 0]), torch.zeros_like(s[..., 0])


def test_balance_points_find_the_least_move_where_no_state_is_held_still():
    """Levenberg-Marquardt settles on the state the step moves least (x at 0.7: y's drift stays)
    from starts where the pull has saturated, and reports it as found (its move, 0.01, is
    below the tolerance)."""
    model = _Saturating(2, 1, (4,), members=1)
    lo, hi = torch.tensor([0.0, 0.5]), torch.tensor([1.0, 0.5])
    inits = torch.tensor([[0.02, 0.5], [0.98, 0.5]])
    box = (torch.tensor([-1.0]), torch.tensor([1.0]))
    points, found = balance_points(model, lambda st: 0 * st[..., :1], 1, lo, hi, inits, box)
    assert found.all()
    torch.testing.assert_close(points[..., 0], torch.tensor([[0.7]]), atol=1e-4, rtol=0)
    assert (points[..., 1] == 0.5).all()


def test_probe_starts_sit_either_side_of_a_balance_point_or_fall_back():
    lo, hi = torch.tensor([0.0, 0.5]), torch.tensor([2.0, 0.5])
    points = torch.tensor([[[1.0, 0.5], [1.999, 0.5]]])  # [E=1, P=2, S]
    found = torch.tensor([[True, False]])
    fallback = torch.tensor([[0.1, 0.5], [0.2, 0.5]])
    starts = probe_starts(points, found, fallback, lo, hi, offset=0.01)
    torch.testing.assert_close(starts[0, 0], torch.tensor([[1.02, 0.5], [0.98, 0.5]]))
    torch.testing.assert_close(starts[0, 1], fallback)


def test_balance_probes_join_each_members_returns(model_run):
    """model.balance_probes: the score is the pessimistic return over the ordinary starts and
    each member's two probe starts (and nothing changes without it)."""
    res, _ = model_run
    policy, model, d_o = res.policy, res.stage2.dynamics, res.stage1.data
    T = 30
    cfg = tiny_search(kappa=0.5)
    on = tiny_search(kappa=0.5, balance_probes=True)
    plain, probed = scorer(policy, model, d_o, T, cfg, 2), scorer(policy, model, d_o, T, on, 2)
    flat = flat_weights(policy)[None].expand(3, -1).clone()
    flat[1:] += 0.05 * torch.randn_like(flat[1:])
    ordinary = model_returns(model, policy, flat, plain.train_starts, plain.train_noise, 0.05)
    probes = probed.probe_returns(flat, T)
    assert probes.shape == (3, model.members, 2)
    both = pessimistic(torch.cat([ordinary, probes], -1), 0.5)
    torch.testing.assert_close(probed.train(flat), both)
    torch.testing.assert_close(plain.train(flat), pessimistic(ordinary, 0.5))


class _Linear:
    """A linear model per member, ``s' = A_e s + B a``: the closed loop's Jacobian under
    ``a = K s`` is ``A_e + B K`` exactly."""

    def __init__(self, A: torch.Tensor, B: torch.Tensor):
        self.A, self.B = A, B  # [E, S, S], [S, A]

    def step(self, s, a):
        nxt = torch.einsum("eij,epj->epi", self.A, s) + a @ self.B.T
        return nxt, torch.zeros_like(s[..., 0]), torch.zeros_like(s[..., 0])


def test_closed_loop_rho_is_the_spectral_radius_of_the_members_mean_jacobian():
    """model.balance_rho's measure: the members' Jacobians (found ones only) averaged, then
    the largest |eigenvalue|; the policy's slope enters through autograd, a clipped action
    not at all; a candidate with no balance point anywhere gets 1 and no penalty."""
    # MountainCar's step at the valley bottom: x' = x + v', v' = v - k x + b a
    k, b = 0.0075, 0.0015
    A = torch.tensor([[1 - k, 1.0], [-k, 1.0]])
    members = torch.stack([A, A + torch.tensor([[0.0, 0.0], [0.0, 0.004]]), A - 0.5])
    model = _Linear(members, torch.tensor([[b], [b]]))
    K = torch.tensor([[0.0, 20.0], [0.0, 5.0], [0.0, 2000.0]])  # [P, S]: a = K_p s

    def mu(states):  # [P, B, S] -> [P, B, 1], the third candidate clipped to [-1, 1]
        return torch.einsum("ps,pbs->pb", K, states)[..., None]

    points = torch.full((3, 3, 2), 1e-3)  # where the slope is linear and the third is clipped
    found = torch.tensor([[True, True, True], [True, True, False], [False, False, False]])
    box = (torch.tensor([-1.0]), torch.tensor([1.0]))
    rho, any_found = closed_loop_rho(model, mu, points, found, box)
    assert any_found.tolist() == [True, True, True]
    want = []
    for p, used in ((0, [0, 1]), (1, [0, 1]), (2, [0])):
        J = members[used].mean(0)
        if p < 2:
            J = J + torch.tensor([[b], [b]]) @ K[p : p + 1]
        want.append(torch.linalg.eigvals(J.double()).abs().max())
    torch.testing.assert_close(rho, torch.stack(want).float())
    assert rho[0] > rho[1] > 1.0  # a steeper push along v escapes faster
    assert abs(float(rho[2]) - 1.0) < 2e-3  # clipped: the policy adds nothing, A alone
    _, none = closed_loop_rho(model, mu, points, torch.zeros(3, 3, dtype=torch.bool), box)
    assert not none.any()


class _Valley(DynamicsModel):
    """MountainCar's shape: a valley at x = -0.5 (inside its start box) that holds the car,
    a push ``0.001 a``; every policy of the smoke run balances close to the bottom."""

    def step(self, s, a):
        v = s[..., 1:] - 0.1 * (s[..., :1] + 0.5) + 0.001 * a
        nxt = torch.cat([s[..., :1] + v, v], -1)
        return nxt, -0.1 * a[..., 0] ** 2, torch.zeros_like(s[..., 0])


def test_balance_rho_takes_weight_per_unit_short_off_the_score(model_run):
    """model.search.balance_rho: each candidate's score is the one without it, less
    config.BALANCE_WEIGHT times how far its radius (at the same balance points) falls short; none is lost above."""
    res, _ = model_run
    policy, d_o = res.policy, res.stage1.data
    model = _Valley(2, 1, (4,), members=2)
    T = 30
    flat = flat_weights(policy)[None].expand(3, -1).clone()
    flat[1:] += 0.05 * torch.randn_like(flat[1:])
    plain = scorer(policy, model, d_o, T, tiny_search(balance_probes=True), 2)
    rho, found = plain.rho(flat)
    assert found.all()
    high = float(rho.max()) + 0.5
    strict = tiny_search(balance_probes=True, balance_rho=high)
    lax = tiny_search(balance_probes=True, balance_rho=float(rho.min()) - 0.5)
    want = plain.train(flat) - BALANCE_WEIGHT * (high - rho)
    torch.testing.assert_close(scorer(policy, model, d_o, T, strict, 2).train(flat), want)
    torch.testing.assert_close(scorer(policy, model, d_o, T, lax, 2).train(flat), plain.train(flat))


def test_a_run_with_balance_rho_reports_each_runs_radius(tmp_path):
    """The run's model metrics say where each GA run's current and best policies stood."""
    res = run(tiny(balance_rho=1.05), out_dir=tmp_path / "r", progress=False)
    its = res.summary()["model"]["iterations"]
    assert len(its) == 2
    assert all(np.isfinite(it["rho_current"]) and np.isfinite(it["rho_best"]) for it in its)


def _linear_system(outliers: int, seed: int = 0):
    """Ten 100-step episodes of s' = s + 0.1 a (s, a in [-1, 1]); ``outliers`` training steps
    whose next state jumps by 5 instead (a wall that stops the smooth dynamics)."""
    from gaac.dataset import Transitions

    rng = np.random.default_rng(seed)
    n, steps = 10, 100
    obs = rng.uniform(-1, 1, (n * steps, 1)).astype(np.float32)
    act = rng.uniform(-1, 1, (n * steps, 1)).astype(np.float32)
    nxt = obs + 0.1 * act
    nxt[rng.choice(n * steps, outliers, replace=False)] += 5.0
    z = np.zeros(n * steps)
    return Transitions(
        obs=obs,
        theta=np.concatenate([act, np.ones_like(act)], 1),
        delta=z.astype(np.float32),
        action=act,
        reward=(-0.1 * act[:, 0] ** 2).astype(np.float32),
        next_obs=nxt.astype(np.float32),
        terminated=z.astype(bool),
        truncated=z.astype(bool),
        round=np.repeat(np.arange(n), steps).astype(np.int64),
        episode=z.astype(np.int64),
        step=np.tile(np.arange(steps), n).astype(np.int64),
    )


def test_a_huber_fit_is_pulled_less_by_a_few_steps_the_dynamics_do_not_explain():
    """Protects model.loss 'huber' (MountainCar's left wall stopped the car dead in a few
    dozen steps, and the squared-error fit bent around them): on data where 2 % of the steps
    jump far off a linear system, the Huber-fitted ensemble predicts the clean steps closer
    than the squared-error one, and both fit the clean system alike."""
    from gaac.stage2.model.dynamics import fit_dynamics

    box = (np.array([-np.inf], np.float32), np.array([np.inf], np.float32))
    act_box = (np.array([-1.0], np.float32), np.array([1.0], np.float32))
    clean = _linear_system(0)
    probe = torch.tensor([[-0.5, 1.0], [0.0, -1.0], [0.5, 0.5]])  # (s, a)
    truth = probe[:, :1] + 0.1 * probe[:, 1:]

    def error(data, loss):
        cfg = EnsembleConfig(max_epochs=40, patience=40, loss=loss, members=2)
        model = fit_dynamics(data, cfg, 0, box, act_box).model
        with torch.no_grad():
            s, _, _ = model.step(probe[:, :1].expand(2, -1, -1), probe[:, 1:].expand(2, -1, -1))
        return float((s.mean(0) - truth).abs().max())

    dirty = _linear_system(20)
    assert error(dirty, "huber") < 0.5 * error(dirty, "mse")
    assert error(clean, "huber") < 0.02 and error(clean, "mse") < 0.02


def test_loss_auto_is_mse_to_the_bit_unless_that_fit_stopped_at_once():
    """Protects model.loss 'auto' (mse, refitted under Huber only where most members kept an
    epoch before the patience: fresh seed 15's members kept epochs 8-9 of a patience of 20):
    where the mse fit trained on, 'auto' returns that very model; where every member's kept
    epoch is below the patience (patience 50 over a 30-epoch cap), it returns the Huber fit."""
    from gaac.stage2.model.dynamics import fit_dynamics, stopped_at_once

    assert stopped_at_once(np.array([9, 9, 8, 8, 8]), 20)
    assert not stopped_at_once(np.array([54, 34, 34, 35, 30]), 20)  # tuning seed 118
    assert not stopped_at_once(np.array([5, 5, 300, 300, 300]), 20)
    box = (np.array([-np.inf], np.float32), np.array([np.inf], np.float32))
    act_box = (np.array([-1.0], np.float32), np.array([1.0], np.float32))
    data = _linear_system(20)

    def fit(loss, patience):
        cfg = EnsembleConfig(max_epochs=30, patience=patience, loss=loss, members=2)
        return fit_dynamics(data, cfg, 0, box, act_box)

    def same(a, b):
        sa, sb = a.model.state_dict(), b.model.state_dict()
        return all(torch.equal(sa[k], sb[k]) for k in sa)

    mse, auto = fit("mse", 5), fit("auto", 5)
    assert not stopped_at_once(mse.epochs, 5) and same(auto, mse)
    assert auto.loss == "mse" and not auto.refitted
    huber, auto = fit("huber", 50), fit("auto", 50)
    assert same(auto, huber) and not same(auto, fit("mse", 50))
    assert auto.loss == "huber" and auto.refitted


def test_the_guards_return_leaves_out_the_probes_and_the_radius_penalty(model_run):
    """model.guards.success judges by the return alone on the held-out starts: a scorer with
    probes and a radius floor gives the same as a plain one, whose return is its score."""
    res, _ = model_run
    policy, d_o = res.policy, res.stage1.data
    model = _Valley(2, 1, (4,), members=2)
    cfg = tiny_search()
    flat = flat_weights(policy)[None].expand(3, -1).clone()
    flat[1:] += 0.05 * torch.randn_like(flat[1:])
    plain = scorer(policy, model, d_o, 30, cfg, 2)
    shaped_cfg = tiny_search(balance_probes=True, balance_rho=9.0)
    shaped = scorer(policy, model, d_o, 30, shaped_cfg, 2)
    assert not torch.allclose(shaped.validate(flat), plain.validate(flat))
    torch.testing.assert_close(shaped.validate_returns(flat), plain.validate(flat))


class _Final:
    def __init__(self, value):
        self.value = value

    def validate_returns(self, flat):
        assert flat.shape[0] == 1
        return torch.tensor([self.value])


@pytest.mark.parametrize(
    "successes, need, final, goal, verdict",
    [
        (5, 5, -3.7, 0.0, False),  # the model says the search's policy fails: the start stays
        (5, 5, 0.0, 0.0, True),
        (5, 5, 96.0, 0.0, True),
        (5, 5, 96.0, 100.0, False),  # the task's own goal return decides
        (6, 5, float("nan"), 0.0, False),
        (6, 5, float("inf"), 0.0, False),
        (4, 5, -3.7, 0.0, None),  # too few successful D_1 episodes: the guard does not apply
        (5, 0, -3.7, 0.0, None),  # off
        (5, 5, -3.7, None, None),  # a task without a goal return
    ],
)
def test_the_success_guard_refuses_a_policy_the_model_says_fails(
    successes, need, final, goal, verdict
):
    out = success_guard(_Final(final), torch.zeros(3), successes, need, goal)
    if verdict is None:
        assert out is None
    else:
        assert out["deployed"] is verdict and out["successes"] == successes
        assert out["deployed"] == reaches_goal(final, goal)


def test_goal_episodes_counts_d1_episodes_ended_by_termination(model_run):
    d_o = model_run[0].stage1.data
    keys = set(zip(d_o.round.tolist(), d_o.episode.tolist(), strict=True))
    ended = {(r, e) for r, e, t in zip(d_o.round, d_o.episode, d_o.terminated, strict=True) if t}
    assert goal_episodes(d_o) == len(ended) <= len(keys)
    one = d_o.select(d_o.round == d_o.round[0])
    assert goal_episodes(one) == len({(r, e) for r, e in ended if r == d_o.round[0]})


def test_a_run_whose_model_says_its_search_fails_deploys_the_start(tmp_path, monkeypatch):
    """model.guards.success in a whole run: with D_1's successes enough and the model's return
    of the search's policy below MountainCar's goal return 0, the run's policy is the starting
    one (that of a search that kept nothing); with too few successes the guard is silent and
    the search's stays."""
    import gaac.stage2.model.route as ms
    import gaac.stage2.model.search as ps

    unguarded = run(tiny(), out_dir=tmp_path / "plain", progress=False)
    assert any(it["kept"] for it in unguarded.summary()["model"]["iterations"])
    with monkeypatch.context() as m:
        keeps_nothing(m)
        start = run(tiny(), out_dir=tmp_path / "none", progress=False)
    monkeypatch.setattr(ps.Scorer, "validate_returns", lambda self, f: torch.full((1,), -5.0))
    monkeypatch.setattr(ms, "goal_episodes", lambda d1: 3)
    for need, like in ((3, start), (4, unguarded)):
        res = run(tiny(guards={"success": need}), out_dir=tmp_path / f"g{need}", progress=False)
        theirs = like.policy.state_dict()
        for name, value in res.policy.state_dict().items():
            torch.testing.assert_close(value, theirs[name], rtol=0, atol=0)
        guard = res.summary()["model"].get("success_guard")
        assert (guard is not None) == (need == 3)
        if guard is not None:
            assert guard == {"successes": 3, "final": -5.0, "deployed": False}


def test_a_model_run_writes_its_own_stage_2_files_and_no_pfm(model_run):
    """The model route is a stage of its own: its folder holds W_2, the kept policy, the
    ensemble and the metrics (with the GA's history), never the paper's PFM files; its
    summary says so, and the files load back to the same stage 2."""
    from gaac.stage2.model.route import FILES, METRICS, ModelStage2
    from gaac.stage2.optimise import PFM_FILES

    res, out = model_run
    for name in (*FILES, METRICS, "logs/search_generations.csv"):
        assert (out / name).is_file(), name
    assert "stage2_w2.safetensors" in FILES  # W_2: the one file both routes write
    for name in (*set(PFM_FILES) - set(FILES), "logs/pfm_cv.csv"):
        assert not (out / name).exists(), name
    assert isinstance(res.stage2, ModelStage2) and res.fitness is None
    summary = res.summary()
    assert summary["stage2_route"] == "model"
    assert not any(k.startswith(("pfm_", "ga_")) or k == "d_prime" for k in summary)
    for key in ("model_one_step_error", "model_horizon_error", "search_start_return",
                "search_kept_return", "search_runs_kept", "search_runs", "relabelled_rows"):  # fmt: skip
        assert key in summary, key
    assert summary["search_runs"] == len(summary["model"]["iterations"]) == 2
    assert len(summary["model"]["ga_history"]) == 2 * 2  # runs x generations
    shell = copy.deepcopy(res.stage2.policy)
    loaded = ModelStage2.load(out, shell, res.spec, res.config, "cpu")
    np.testing.assert_array_equal(loaded.w2.theta, res.stage2.w2.theta)
    assert loaded.metrics == json.loads((out / METRICS).read_text())
    for a, b in zip(loaded.policy.parameters(), res.stage2.policy.parameters(), strict=True):
        assert torch.equal(a, b)


def test_the_summary_says_what_the_search_did(model_run):
    """The run's summary counts the search's work (its generations, the candidates scored, the
    rollouts' member steps) and its table prints them: what the search's seconds bought."""
    from rich.console import Console

    from gaac.cli import print_summary

    res, _ = model_run
    s = res.summary()
    work = s["model"]["search_work"]
    ga = TINY_SEARCH["ga"]
    assert work["generations"] == TINY_SEARCH["iterations"] * ga["generations"]
    assert work["candidates"] >= work["generations"] * (ga["population"] - ga["parents"])
    assert 0 < work["rollout_steps"] <= work["candidates"] * 2 * 4 * 5 * 999
    console = Console(width=200, record=True)
    print_summary(s, console)
    text = console.export_text()
    assert "search work: generations, candidates, model member steps" in text
    assert f"{work['generations']}, {work['candidates']:,}," in text


def _with_goal(data, spread: float):
    """``data`` with a second state dimension that no step changes: each episode's own
    constant (a goal's position), ``spread`` apart across episodes."""
    goal = (np.arange(len(np.unique(data.round)))[data.round] * spread).astype(np.float32)
    return dataclasses.replace(
        data,
        obs=np.concatenate([data.obs, goal[:, None]], 1),
        next_obs=np.concatenate([data.next_obs, goal[:, None]], 1),
    )


def test_a_state_the_data_never_change_stays_put_in_the_model():
    """Protects the model on tasks with a goal in the observation (Reacher's target, Pusher's
    goal): its change was scaled by 1 instead of 0, so the network's near-zero output moved a
    state whose spread is 1e-6 thousands of input stds a step, and the model's returns reached
    -1e36.  Now it keeps its value exactly, in the model's step and in the search's rollouts."""
    from gaac.stage2.model.dynamics import fit_dynamics

    data = _with_goal(_linear_system(0), 1e-6)
    box = (np.full(2, -np.inf, np.float32), np.full(2, np.inf, np.float32))
    act_box = (np.array([-1.0], np.float32), np.array([1.0], np.float32))
    cfg = EnsembleConfig(max_epochs=5, patience=5, members=2)
    model = fit_dynamics(data, cfg, 0, box, act_box).model
    assert model.d_std[1] == 0 and model.d_std[0] > 0
    s = torch.tensor([[0.2, 3e-6], [-0.4, 7e-6]]).expand(2, -1, -1)
    a = torch.ones(2, 2, 1)
    for step in (model.step, model.rollout_step()):
        x = s
        with torch.no_grad():
            for _ in range(100):
                x, r, _ = step(x, a)
        assert torch.equal(x[..., 1], s[..., 1]) and torch.isfinite(r).all()


def test_the_reported_errors_of_a_state_the_data_never_change_are_in_its_data_units():
    """Protects the held-out errors the run reports (and the summary's model errors) on a task
    with a goal in the observation: they are in units of the data's state-change std, read
    before the model's own std of a never-changing state is zeroed (after it: a division by
    zero, an infinite error)."""
    from gaac.stage2.model.dynamics import fit_dynamics

    data = _with_goal(_linear_system(0), 1e-6)
    box = (np.full(2, -np.inf, np.float32), np.full(2, np.inf, np.float32))
    act_box = (np.array([-1.0], np.float32), np.array([1.0], np.float32))
    res = fit_dynamics(data, EnsembleConfig(max_epochs=5, patience=5, members=2), 0, box, act_box)
    assert res.model.d_std[1] == 0
    assert np.isfinite(res.one_step_error["state"]).all()
    assert res.one_step_error["state"][1] == 0  # the model keeps it exactly, as the data do


def test_the_search_keeps_predicted_states_inside_the_datas_support():
    """Protects the search from a model that extrapolates without bound: where the observation
    box leaves a side open, the rollouts keep states within D_o's range widened by half of it
    (the model's own step, whose held-out errors are reported, does not)."""
    from gaac.stage2.model.dynamics import SUPPORT_MARGIN, data_support, fit_dynamics

    data = _linear_system(0)  # states in [-1, 1.1]: s' = s + 0.1 a
    lo_d, hi_d = float(data.next_obs.min()), float(data.next_obs.max())
    w = max(hi_d, float(data.obs.max())) - min(lo_d, float(data.obs.min()))
    low, high = data_support(data, np.array([-np.inf]), np.array([np.inf]))
    assert high[0] == pytest.approx(max(hi_d, float(data.obs.max())) + SUPPORT_MARGIN * w)
    assert data_support(data, np.array([-2.0]), np.array([np.inf]))[0][0] == -np.inf  # bounded
    box = (np.array([-np.inf], np.float32), np.array([np.inf], np.float32))
    act_box = (np.array([-1.0], np.float32), np.array([1.0], np.float32))
    model = fit_dynamics(
        data, EnsembleConfig(max_epochs=5, patience=5, members=2), 0, box, act_box
    ).model
    s, a = torch.zeros(2, 1, 1), torch.ones(2, 1, 1)  # pushed up 0.1 a step, 100 steps
    step = model.rollout_step()
    x, y = s, s
    with torch.no_grad():
        for _ in range(100):
            x, _, _ = step(x, a)
            y, _, _ = model.step(y, a)
    assert float(x.max()) <= float(model.support_high[0]) < float(y.min())
