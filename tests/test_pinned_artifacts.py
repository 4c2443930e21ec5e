"""Same seed, same artifacts: the SHA-256 of smoke runs' files is pinned across refactors.

A restructuring of the code (issue 18) must not change a single number a run writes.  The
pinned digests were taken before the restructuring; three smoke runs cover the paper's path,
the improved options (top-k selection, return-to-go PFM on all of D_o, a local tempered GA)
and an SB3 collector.  Float arithmetic differs between CPU instruction sets, so the digests
are compared only on the CPU capability they were taken on (others skip, saying why).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
import torch

from gaac import apply_overrides, make_preset, run
from gaac.artifacts import sha256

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
# run-specific metadata (dates, timings, paths) is not an artifact of the computation
VOLATILE = {"manifest.json", "summary.json"}


def digests(run_dir: Path) -> dict[str, str]:
    files = sorted(p for p in run_dir.rglob("*") if p.is_file())
    out = {
        str(p.relative_to(run_dir)): sha256(p)
        for p in files
        if p.name not in VOLATILE and "tensorboard" not in p.parts
    }
    summary = json.loads((run_dir / "summary.json").read_text())
    summary.pop("seconds")  # wall-clock: the one volatile field of the summary
    text = json.dumps(summary, sort_keys=True).encode()
    out["summary.json without seconds"] = hashlib.sha256(text).hexdigest()
    return out


def smoke_run(case: str, out: Path) -> dict[str, str]:
    cfg = apply_overrides(make_preset("smoke"), {**CASES[case], "seed": 3})
    run(cfg, out_dir=out, progress=False)
    return digests(out)


def capability() -> str:
    """What float results depend on: the CPU's instruction set, torch, and its thread count
    (reductions split over other thread counts round differently)."""
    cpu = torch.backends.cpu.get_cpu_capability()
    return f"{cpu} torch {torch.__version__} threads {torch.get_num_threads()}"


@pytest.mark.parametrize("case", sorted(CASES))
def test_smoke_run_artifacts_are_unchanged(case, tmp_path):
    pinned = json.loads(PINNED.read_text())
    if pinned["capability"] != capability():
        pytest.skip(f"digests pinned on {pinned['capability']!r}, this machine is {capability()!r}")
    assert smoke_run(case, tmp_path / case) == pinned["cases"][case]


if __name__ == "__main__":  # python tests/test_pinned_artifacts.py: (re)pin, on purpose only
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        out = {"capability": capability(), "cases": {c: smoke_run(c, Path(tmp) / c) for c in CASES}}
    PINNED.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
    print(f"pinned {sum(map(len, out['cases'].values()))} files on {out['capability']}")
