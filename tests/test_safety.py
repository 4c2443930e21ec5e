"""Nothing loaded is unpickled or executed; every loader fails only with our own error type."""

import json
import pickle

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gaac.cli import main
from gaac.config import from_dict, load_yaml
from gaac.dataset import Transitions
from gaac.errors import ArtifactError, ConfigError, GaacError
from gaac.io.artifacts import load_arrays, load_module, read_json, read_manifest, save_arrays
from gaac.nets import BatchedMLP

FUZZ = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


class _Boom:
    def __reduce__(self):
        import os

        return (os.system, ("touch /tmp/gaac-pwned",))


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("safe") / "run"
    assert main(["run", "--preset", "smoke", "--out", str(out), "--quiet"]) == 0
    return out


def test_malicious_pickle_as_weights_is_refused_and_not_executed(tmp_path, capsys):
    import os

    marker = "/tmp/gaac-pwned"
    if os.path.exists(marker):
        os.remove(marker)
    evil = tmp_path / "policy.safetensors"
    evil.write_bytes(pickle.dumps(_Boom()))
    torch.save({"w": _Boom()}, tmp_path / "torch.safetensors")
    for path in (evil, tmp_path / "torch.safetensors"):
        with pytest.raises(ArtifactError, match="not a valid safetensors file"):
            load_arrays(path)
        with pytest.raises(ArtifactError):
            load_module(path, BatchedMLP(1, [2, 2]))
    assert not os.path.exists(marker)


def test_malicious_pickle_in_a_run_folder_is_caught_by_eval(finished_run, tmp_path, capsys):
    import os
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(finished_run, copy)
    (copy / "policy.safetensors").write_bytes(pickle.dumps(_Boom()))
    assert main(["eval", str(copy), "--quiet"]) == 2
    assert "corrupted" in capsys.readouterr().out.replace("\n", "")
    assert not os.path.exists("/tmp/gaac-pwned")


def test_python_object_yaml_is_refused(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("!!python/object/new:os.system [touch /tmp/gaac-pwned-yaml]\n")
    with pytest.raises(ConfigError, match="not valid safe YAML"):
        load_yaml(path)
    import os

    assert not os.path.exists("/tmp/gaac-pwned-yaml")


def test_newer_format_version_is_refused(finished_run, tmp_path):
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(finished_run, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["format_version"] = 99
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ArtifactError, match="format version 99.*upgrade gaac"):
        read_manifest(copy)


def test_folder_of_another_env_is_refused(finished_run, tmp_path, capsys):
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(finished_run, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["env_id"] = "Pendulum-v1"
    (copy / "manifest.json").write_text(json.dumps(manifest))
    assert main(["eval", str(copy), "--quiet"]) == 2
    assert "inconsistent" in capsys.readouterr().out.replace("\n", "")


# ------------------------------------------------------------------ fuzzing the loaders


@FUZZ
@given(st.binary(max_size=400))
def test_random_bytes_to_array_loader(tmp_path, blob):
    path = tmp_path / "x.safetensors"
    path.write_bytes(blob)
    try:
        load_arrays(path)
    except ArtifactError:
        pass


@FUZZ
@given(st.binary(max_size=300))
def test_random_bytes_to_json_loaders(tmp_path, blob):
    (tmp_path / "manifest.json").write_bytes(blob)
    for call in (lambda: read_json(tmp_path / "manifest.json"), lambda: read_manifest(tmp_path)):
        try:
            call()
        except ArtifactError:
            pass


@FUZZ
@given(st.binary(max_size=300))
def test_random_bytes_to_yaml_loader(tmp_path, blob):
    (tmp_path / "c.yaml").write_bytes(blob)
    try:
        load_yaml(tmp_path / "c.yaml")
    except ConfigError:
        pass


JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**6), 10**6)
    | st.floats(allow_nan=True)
    | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=10), inner, max_size=4)
    ),
    max_leaves=12,
)
CONFIG_KEYS = st.sampled_from(
    [
        "env_id",
        "seed",
        "device",
        "preset",
        "collect",
        "fitness",
        "ga",
        "distill",
        "evaluation",
        "rounds",
        "eta",
        "population",
        "hidden",
    ]
)
STRUCTURED = st.dictionaries(
    CONFIG_KEYS, JSON | st.dictionaries(CONFIG_KEYS, JSON, max_size=3), max_size=4
)


@FUZZ
@given(JSON | STRUCTURED)
def test_random_structures_to_config_loader(data):
    try:
        from_dict(data)
    except ConfigError:
        pass


MANIFEST_KEYS = st.sampled_from(
    [
        "format_version",
        "env_id",
        "seed",
        "stages_done",
        "timings",
        "artifacts",
        "env_steps",
        "failed_rounds",
        "stage1_steps",
    ]
)


@FUZZ
@given(st.dictionaries(MANIFEST_KEYS, JSON, max_size=9))
def test_random_structures_to_manifest_loader(tmp_path, data):
    (tmp_path / "manifest.json").write_text(json.dumps({"format_version": 1, **data}))
    try:
        read_manifest(tmp_path)
    except ArtifactError:
        pass


ARRAYS = st.dictionaries(
    st.sampled_from(
        [
            "obs",
            "theta",
            "delta",
            "action",
            "reward",
            "next_obs",
            "terminated",
            "truncated",
            "round",
            "episode",
            "step",
            "mean",
            "std",
            "weights.0",
            "biases.0",
        ]
    ),
    st.tuples(st.lists(st.integers(0, 3), max_size=3), st.sampled_from(["f4", "i8", "u1"])),
    max_size=15,
)


@FUZZ
@given(ARRAYS)
def test_random_arrays_to_dataset_and_weight_loaders(tmp_path, spec):
    arrays = {k: np.zeros(shape, dtype) for k, (shape, dtype) in spec.items()}
    path = tmp_path / "d.safetensors"
    save_arrays(path, arrays)
    try:
        Transitions.load(path)
    except ArtifactError:
        pass
    try:
        load_module(path, BatchedMLP(1, [2, 3]))
    except ArtifactError:
        pass


def test_own_errors_share_one_base():
    assert issubclass(ArtifactError, GaacError) and issubclass(ConfigError, GaacError)


DATASET_FIELDS = [
    "obs",
    "theta",
    "delta",
    "action",
    "reward",
    "next_obs",
    "terminated",
    "truncated",
    "round",
    "episode",
    "step",
]


@FUZZ
@given(
    st.fixed_dictionaries(
        {
            k: st.tuples(
                st.lists(st.integers(0, 3), min_size=0 if k == "delta" else 1, max_size=3),
                st.sampled_from(["f4", "i8", "u1"]),
            )
            for k in DATASET_FIELDS
        }
    )
)
def test_complete_datasets_of_random_shapes(tmp_path, spec):
    arrays = {k: np.zeros(shape, dtype) for k, (shape, dtype) in spec.items()}
    path = tmp_path / "d.safetensors"
    save_arrays(path, arrays)
    try:
        data, _ = Transitions.load(path)
    except ArtifactError:
        return
    assert data.obs.ndim == 2 and len(data.reward) == len(data.obs)
