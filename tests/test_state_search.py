"""Stage 2 route 'state' (the per-state GA judged in the model, policy-level acceptance): its
values are model returns, a distilled policy worse in the model is never kept, a rejection
narrows the box, W_2 is the kept policy's labels, and a run killed in the stage resumes."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from gaac import apply_overrides, make_preset, run
from gaac.artifacts import sha256
from gaac.progress import KILL_ENV
from gaac.rollouts import flat_weights, model_returns
from gaac.state_search import pooled, q_values, visited_states

TINY_STATE = {
    "route": "state",
    "max_epochs": 4,
    "starts": 4,
    "validation_starts": 4,
    "iterations": 3,
    "state_samples": 16,
    "state_generations": 2,
    "ga": {"population": 6, "parents": 4, "generations": 2},
}


def tiny(**model):
    return apply_overrides(make_preset("smoke"), {"seed": 1, "model": {**TINY_STATE, **model}})


@pytest.fixture(scope="module")
def state_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("state") / "run"
    return run(tiny(), out_dir=out, progress=False), out


def test_the_value_of_the_policys_own_action_is_its_model_return(state_run):
    """Q(s, mu(s)) with no pessimism is the members' mean model return of the policy from s."""
    res, _ = state_run
    model, policy = res.stage2.dynamics, res.policy
    starts = torch.as_tensor(res.stage1.data.obs[:5])
    with torch.no_grad():
        mu = policy(starts)[0]
    T = 40
    q = q_values(model, policy, starts, mu, T, kappa=0.0)
    ret = model_returns(model, policy, flat_weights(policy)[None], starts, torch.zeros(T, 5, 1), 0)
    torch.testing.assert_close(q, ret[0].mean(0), rtol=1e-5, atol=1e-5)
    worse = q_values(model, policy, starts, mu, T, kappa=1.0)
    assert (worse <= q + 1e-6).all()  # pessimism never raises a value


def test_a_distilled_policy_worse_in_the_model_is_never_kept(state_run):
    m = state_run[0].summary()["model"]
    assert m["final_validation"] >= m["start_validation"]
    radius = TINY_STATE.get("state_radius", 0.05)
    for it in m["iterations"]:
        assert it["radius"] == pytest.approx(radius)
        if it["kept"]:
            assert it["validation_best"] > it["validation_current"]
        else:
            radius /= 2  # a rejection narrows the next iteration's box


def test_w2_is_the_kept_policys_labels_and_stage3_that_policy(state_run):
    res, _ = state_run
    for a, b in zip(res.stage2.policy.parameters(), res.policy.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert float(np.max(res.stage3.loss)) == 0.0
    assert len(res.stage2.w2) == len(res.beo.mask.nonzero()[0])  # D_1's rows, no others


def test_visited_states_are_pooled_after_d1_as_rows_of_their_own(state_run):
    res, _ = state_run
    model, policy = res.stage2.dynamics, res.policy
    d1 = res.stage1.data.select(res.beo.mask)
    seen = visited_states(model, policy, torch.as_tensor(d1.obs[:3]), 10)
    assert seen.shape[1] == d1.obs.shape[1] and 3 <= len(seen) <= 3 * model.members * 10
    pool = pooled(d1, seen)
    assert len(pool) == len(d1) + len(seen)
    np.testing.assert_array_equal(pool.obs[: len(d1)], d1.obs)
    np.testing.assert_array_equal(pool.obs[len(d1) :], seen)
    assert not pool.terminated[len(d1) :].any() and (pool.reward[len(d1) :] == 0).all()


def test_kill_during_the_state_route_then_resume_gives_the_same_files(state_run, tmp_path):
    _, reference = state_run
    out = tmp_path / "killed"
    code = (
        "from gaac import apply_overrides, make_preset, run\n"
        f"cfg = apply_overrides(make_preset('smoke'), {{'seed': 1, 'model': {TINY_STATE!r}}})\n"
        f"run(cfg, out_dir={str(out)!r}, progress=False)\n"
    )
    env = {**os.environ, KILL_ENV: "stage2"}
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True)
    assert proc.returncode == -9
    assert not (out / "stage2_w2.safetensors").exists()
    run(None, out_dir=out, progress=False, resume=True)
    for name in ("search_policy.safetensors", "dynamics.safetensors", "policy.safetensors"):
        assert sha256(out / name) == sha256(reference / name), name
    assert (out / "model_metrics.json").read_text() == (
        reference / "model_metrics.json"
    ).read_text()


def test_state_route_settings_refuse_bad_values():
    from gaac.config import ModelConfig

    for field in ("state_radius", "state_samples", "state_generations"):
        with pytest.raises(ValueError, match=field):
            ModelConfig(**{field: 0})


def test_rejected_iterations_keep_the_starting_policy_and_halve_the_box(tmp_path):
    """With a margin no candidate can clear, every iteration is refused: the box halves each
    time and the run deploys the policy trained on W_1, as without stage 2's search."""
    res = run(tiny(margin=1e9, iterations=2), out_dir=tmp_path / "run", progress=False)
    its = res.summary()["model"]["iterations"]
    assert [it["kept"] for it in its] == [False, False]
    assert [it["radius"] for it in its] == pytest.approx([0.05, 0.025])
    m = res.summary()["model"]
    assert m["final_validation"] == m["start_validation"]
    stop = run(tiny(margin=1e9, iterations=4, stop_after=1), out_dir=tmp_path / "s", progress=False)
    assert [it["kept"] for it in stop.summary()["model"]["iterations"]] == [False]


def test_the_report_says_the_ga_ran_per_state(state_run):
    from gaac.experiments.run_report import build_run_report

    _, folder = state_run
    html = build_run_report(folder).read_text()
    assert "followed by the current policy" in html
    assert "return of the candidate policies" not in html
