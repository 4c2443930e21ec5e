"""model.amplitude_gene: the deployed mean clamped to an amplitude the GA searches.

Protects: the bound at the action half-range acts as the plain policy does wherever the env
clips; a population's batched means and model returns with their own amplitudes equal each
candidate alone; the gene multiplies the amplitude and nothing else, never above the
half-range; a run with it saves, reloads, resumes and exports the policy it deploys."""

import copy
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from gaac import run
from gaac.config import ModelConfig, SearchConfig
from gaac.io.artifacts import sha256
from gaac.io.runfolder import load_policy
from gaac.stage2.model.rollouts import (
    _grouped_returns,
    amplitude_index,
    batched_mu,
    flat_weights,
    gene_index,
    gene_weights,
    model_returns,
    with_amplitude,
    with_weights,
)

sys.path.insert(0, str(Path(__file__).parent))
from test_model_stage2 import (  # noqa: E402
    killed_in_stage2_then_resumed,
    model_overrides,
    tiny,
)

AMP = {"amplitude_gene": 0.5, "scale_gene": 0.5, "iterations": 3}


@pytest.fixture(scope="module")
def amp_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("amplitude") / "run"
    return run(tiny(**AMP), out_dir=out, progress=False), out


def _candidates(policy, amps):
    """Flat weights of ``policy`` with each amplitude of ``amps`` [P] and a perturbed head."""
    base = flat_weights(policy)
    flats = base.expand(len(amps), -1).clone()
    head = gene_index(policy, "head")
    flats[1:, head] += 0.3 * torch.randn(len(amps) - 1, head.numel())
    flats[:, amplitude_index(policy)] = torch.tensor(amps)[:, None]
    return flats


def test_the_bound_at_the_half_range_acts_as_the_plain_policy(amp_run):
    """What the GA starts from is the W_1-trained policy itself: the same a = mu (clipped) and
    the same sigma on any state, where mu itself is clamped to [-1, 1] instead of clipped
    later."""
    policy = amp_run[0].stage2.policy
    plain = copy.deepcopy(policy)
    plain.register_buffer("amplitude", None)
    bounded = with_amplitude(plain)
    assert torch.equal(bounded.amplitude, (plain.act_high - plain.act_low) / 2)
    states = 5 * torch.randn(200, 2)
    torch.testing.assert_close(bounded.act(states, True), plain.act(states, True))
    torch.testing.assert_close(bounded(states)[1], plain(states)[1])
    mu = bounded(states)[0]
    assert mu.abs().max() <= 1.0
    with pytest.raises(ValueError, match="plain linear-mean"):
        with_amplitude(bounded)


def test_the_mean_is_clamped_to_the_amplitude_and_unchanged_inside_it(amp_run):
    policy = copy.deepcopy(amp_run[0].policy)
    states = 5 * torch.randn(300, 2)
    policy.amplitude.fill_(1e6)
    free = policy(states)[0]
    bound = float(free.abs().median())  # half the states inside it, half clamped
    policy.amplitude.fill_(bound)
    mu = policy(states)[0]
    torch.testing.assert_close(mu, free.clamp(-bound, bound))
    inside = free.abs() < bound
    assert inside.any() and torch.equal(mu[inside], free[inside])


def test_a_populations_means_with_their_own_amplitudes_equal_each_alone(amp_run):
    policy = amp_run[0].policy
    flats = _candidates(policy, [1.0, 0.3, 0.05])
    states = torch.randn(3, 11, 2)
    together = batched_mu(policy, flats, states)
    for p in range(3):
        alone = with_weights(policy, flats[p])
        torch.testing.assert_close(together[p], alone(states[p])[0])
    assert together[2].abs().max() <= 0.05 + 1e-7


def test_shared_rollouts_with_amplitudes_equal_the_grouped_ones(amp_run):
    """The head-only path (one shared body, compacted columns) and each candidate's own network
    give the same model returns when the candidates differ in their amplitude too."""
    res, _ = amp_run
    model, policy = res.stage2.dynamics, res.policy
    flats = _candidates(policy, [1.0, 0.4, 0.1, 0.4])
    starts, noise = torch.randn(5, 2) * 0.1, torch.randn(40, 5, 1)
    shared = model_returns(model, policy, flats, starts, noise, 0.1)
    grouped = _grouped_returns(model, policy, flats, starts, noise, 0.1)
    torch.testing.assert_close(shared, grouped, rtol=1e-5, atol=1e-5)
    assert not torch.allclose(shared[0], shared[2])  # the amplitude reaches the returns


def test_the_amplitude_gene_multiplies_the_amplitude_alone_up_to_the_half_range(amp_run):
    policy = amp_run[0].policy
    base = flat_weights(policy)
    idx, head, pos = gene_index(policy, "head"), gene_index(policy, "head"), amplitude_index(policy)
    half = (policy.act_high - policy.act_low) / 2
    g = base[idx].expand(3, -1)
    scale = torch.ones(3, 1)
    factor = torch.tensor([[0.5], [1.0], [1.5]])
    flats = gene_weights(base, torch.cat([g, scale, factor], 1), idx, head, (pos, half))
    want = torch.minimum(base[pos] * factor, half)
    torch.testing.assert_close(flats[:, pos], want)
    rest = torch.ones(base.numel(), dtype=torch.bool)
    rest[pos] = False
    torch.testing.assert_close(flats[:, rest], base[rest].expand(3, -1))


def test_a_run_searches_the_amplitude_and_deploys_what_it_kept(amp_run):
    """Each GA run's best amplitude lies in the box its factor allows, never above the
    half-range; the search never ends below its start; the saved policy carries the amplitude
    and acts as the run's own."""
    res, out = amp_run
    m = res.summary()["model"]
    amp = 1.0
    for it in m["iterations"]:
        (a,) = it["amplitude"]
        assert 0.5 * amp - 1e-6 <= a <= min(1.0, 1.5 * amp) + 1e-6
        if it["kept"]:
            amp = a
    assert float(res.policy.amplitude[0]) == pytest.approx(amp)
    assert m["final_validation"] >= m["start_validation"]
    _, _, loaded = load_policy(out)
    states = torch.randn(50, 2)
    assert torch.equal(loaded.amplitude, res.policy.amplitude)
    torch.testing.assert_close(loaded(states)[0], res.policy(states)[0], rtol=0, atol=0)
    w2 = res.stage2.w2.theta[:, :1]
    assert np.abs(w2).max() <= amp + 1e-6  # W_2 holds the clamped mean


def test_a_run_killed_in_the_amplitude_search_resumes_to_the_same_files(amp_run, tmp_path):
    _, reference = amp_run
    out = tmp_path / "killed"
    killed_in_stage2_then_resumed(model_overrides(**AMP), out)
    for name in ("search_policy.safetensors", "policy.safetensors", "evaluation.json"):
        assert sha256(out / name) == sha256(reference / name), name
    assert (out / "model_metrics.json").read_text() == (
        reference / "model_metrics.json"
    ).read_text()


def test_the_onnx_export_of_a_bounded_policy_matches_it(amp_run, tmp_path):
    pytest.importorskip("onnxruntime")
    from gaac.io.deploy import export_onnx, onnx_policy

    _, out = amp_run
    path = export_onnx(out, tmp_path / "policy.onnx")
    _, _, policy = load_policy(out)
    states = (5 * np.random.default_rng(0).standard_normal((200, 2))).astype(np.float32)
    mu, sigma = onnx_policy(path)(states)
    with torch.no_grad():
        t_mu, t_sigma = policy(torch.from_numpy(states))
    np.testing.assert_allclose(mu, t_mu.numpy(), rtol=0, atol=1e-5)
    np.testing.assert_allclose(sigma, t_sigma.numpy(), rtol=0, atol=1e-5)


def test_the_amplitude_gene_refuses_what_it_cannot_bound():
    with pytest.raises(ValueError, match=r"SearchConfig.amplitude_gene=1.0 is invalid.*\[0, 1\)"):
        SearchConfig(amplitude_gene=1.0)
    with pytest.raises(ValueError, match=r"amplitude_gene=0.5 needs model.route 'policy'.*'off'"):
        ModelConfig(search=SearchConfig(amplitude_gene=0.5))
    ModelConfig(route="policy", search=SearchConfig(amplitude_gene=0.5))  # where it applies
