"""Same seed, same artifacts: the SHA-256 of smoke runs' files is pinned across refactors.

A restructuring of the code (issue 18) must not change a single number a run writes.  The
pinned digests were taken before the restructuring; three smoke runs cover the paper's path,
the improved options (top-k selection, return-to-go PFM on all of D_o, a local tempered GA)
and an SB3 collector.  Float arithmetic differs between CPU instruction sets, and between
CPUs of one instruction set (an AMD EPYC with AVX512 writes other policies than the AVX512
machine of the first pin), so digests are pinned per machine (``machines``: capability and
CPU model) and compared on the machine they were taken on; the first pin (``cases``) stands for
its capability wherever no machine of that capability has its own; others skip, saying why.
A machine pinned later was pinned from the code of its day (AVX2 on an AMD EPYC: 2026-12-22,
when no AVX2 machine had a pin): it guards the changes after that day there, not those before.

config.json is compared field by field with the pinned config (``configs``, one per case and
the same on every machine), not by its digest: a refactor may reshape the config (issue 18's
nested ``model`` groups) without changing a number a run computes, and a field that changes
is named rather than hidden in a digest.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
import torch

from gaac import apply_overrides, make_preset, run
from gaac.io.artifacts import sha256

PINNED = Path(__file__).with_name("pinned_artifacts.json")
CASES = {
    "paper": {},
    "improved": {
        "select": {"mode": "top-k", "top_k": 3},
        "fitness": {"target": "return", "data": "all", "standardise_target": True},
        "ga": {"box": "local", "local_radius": 0.1, "temperature": 1.0},
        "evaluation": {"modes": ["stochastic", "shrunk", "deterministic"]},
    },
    "ppo-collector": {"collect": {"collector": "ppo", "rounds": 1, "episodes_per_round": 3}},
}
# run-specific metadata (dates, timings, paths) is not an artifact of the computation;
# config.json is compared by its fields (``configs``)
VOLATILE = {"manifest.json", "summary.json", "config.json", ".gaac.lock"}
"""The lock file is empty: it holds no number of the run."""
UNDEFINED = ("pfm_cv_mse", "pfm_cv_r2")
"""Summary metrics that can be undefined (a PFM cross-validated on too few episodes)."""


def _nan(obj):
    if isinstance(obj, dict):
        return {k: _nan(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_nan(v) for v in obj]
    return float("nan") if obj is None else obj


def _digest(path: Path) -> str:
    """A file's SHA-256; a metrics JSON file's as the pins were taken, before JSON was strict:
    an undefined metric is written null now, where it was a bare NaN then (the same value)."""
    if path.suffix != ".json":
        return sha256(path)
    text = json.dumps(_nan(json.loads(path.read_text())), indent=2) + "\n"
    return hashlib.sha256(text.encode()).hexdigest()


def digests(run_dir: Path) -> dict[str, str]:
    files = sorted(p for p in run_dir.rglob("*") if p.is_file())
    out = {
        str(p.relative_to(run_dir)): _digest(p)
        for p in files
        if p.name not in VOLATILE and "tensorboard" not in p.parts
    }
    summary = json.loads((run_dir / "summary.json").read_text())
    summary.pop("seconds")  # wall-clock: the one volatile field of the summary
    summary.pop("stage2_route")  # a label of which stage 2 ran, added after the pins: no number
    for key in UNDEFINED:
        if key in summary and summary[key] is None:
            summary[key] = float("nan")
    text = json.dumps(summary, sort_keys=True).encode()
    out["summary.json without seconds"] = hashlib.sha256(text).hexdigest()
    return out


def smoke_run(case: str, out: Path) -> tuple[dict[str, str], dict]:
    """The run's digests and its config.json."""
    cfg = apply_overrides(make_preset("smoke"), {**CASES[case], "seed": 3})
    run(cfg, out_dir=out, progress=False)
    return digests(out), json.loads((out / "config.json").read_text())


def fields(config: dict, where: str = "") -> dict[str, object]:
    """A nested config as ``{"model.search.kappa": 1.0, ...}`` (lists as lists)."""
    out: dict[str, object] = {}
    for key, value in config.items():
        path = f"{where}.{key}" if where else key
        if isinstance(value, dict):
            out.update(fields(value, path))
        else:
            out[path] = value
    return out


def config_differences(got: dict, pinned: dict) -> list[str]:
    """Each field whose value differs, or that one config holds and the other not."""
    a, b = fields(got), fields(pinned)
    return [
        f"{k}: {a.get(k, '<absent>')!r} != pinned {b.get(k, '<absent>')!r}"
        for k in sorted(set(a) | set(b))
        if k not in a or k not in b or a[k] != b[k]
    ]


def test_fields_name_each_difference():
    pinned = {"seed": 3, "model": {"route": "off", "search": {"kappa": 1.0}}}
    assert config_differences(pinned, pinned) == []
    moved = {"seed": 3, "model": {"route": "off", "kappa": 1.0}}
    assert config_differences(moved, pinned) == [
        "model.kappa: 1.0 != pinned '<absent>'",
        "model.search.kappa: '<absent>' != pinned 1.0",
    ]
    assert config_differences({**pinned, "seed": 4}, pinned) == ["seed: 4 != pinned 3"]


def capability() -> str:
    """What float results depend on: the CPU's instruction set, torch, and its thread count
    (reductions split over other thread counts round differently)."""
    cpu = torch.backends.cpu.get_cpu_capability()
    return f"{cpu} torch {torch.__version__} threads {torch.get_num_threads()}"


def machine() -> str:
    """The capability and the CPU's model name (Linux; 'unknown CPU' elsewhere)."""
    cpuinfo = Path("/proc/cpuinfo")
    lines = cpuinfo.read_text().splitlines() if cpuinfo.is_file() else []
    model = next((ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("model name")), "")
    return f"{capability()} | {model or 'unknown CPU'}"


def pinned_cases(pinned: dict) -> dict | None:
    """This machine's pinned digests: its own, else the first pin where it shares the
    capability and no machine of that capability has a pin of its own, else None."""
    machines = pinned.get("machines", {})
    if machine() in machines:
        return machines[machine()]
    same = [m for m in machines if m.split(" | ")[0] == capability()]
    return pinned["cases"] if pinned["capability"] == capability() and not same else None


@pytest.mark.parametrize("case", sorted(CASES))
def test_smoke_run_artifacts_are_unchanged(case, tmp_path):
    pinned = json.loads(PINNED.read_text())
    cases = pinned_cases(pinned)
    if cases is None:
        where = [pinned["capability"], *pinned.get("machines", {})]
        pytest.skip(f"digests pinned on {where!r}, this machine is {machine()!r}")
    got, config = smoke_run(case, tmp_path / case)
    assert got == cases[case]
    assert config_differences(config, pinned["configs"][case]) == []


if __name__ == "__main__":  # python tests/test_pinned_artifacts.py: pin this machine, on purpose
    import tempfile

    pinned = json.loads(PINNED.read_text()) if PINNED.is_file() else {}
    with tempfile.TemporaryDirectory() as tmp:
        runs = {c: smoke_run(c, Path(tmp) / c) for c in CASES}
    cases = {c: d for c, (d, _) in runs.items()}
    pinned["configs"] = {c: config for c, (_, config) in runs.items()}
    if "cases" not in pinned:
        pinned.update(capability=capability(), cases=cases)
    else:
        pinned.setdefault("machines", {})[machine()] = cases
    PINNED.write_text(json.dumps(pinned, indent=1, sort_keys=True) + "\n")
    print(f"pinned {sum(map(len, cases.values()))} files on {machine()}")
