"""The grid on a local Ray instance started by the test: same folders, same resume contract."""

import json

import pytest

from gaac.experiments.grid import Job, run_grid

ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'gaac[ray]')")


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_grid_on_ray_writes_results_and_skips_them_on_rerun(local_ray, tmp_path):
    jobs = [Job(f"echo/{i}", "gaac.experiments.grid:echo_job", {"i": i}) for i in range(4)]
    jobs.append(
        Job(
            "gaac/smoke",
            "gaac.experiments.compare:gaac_job",
            {
                "preset": "smoke",
                "env_id": "MountainCarContinuous-v0",
                "seed": 0,
                "protocol": "budget",
                "eval_episodes": 2,
            },
        )
    )
    results = run_grid(jobs, tmp_path, backend="ray", progress=False)
    assert {k for k in results} == {j.key for j in jobs}
    for i in range(4):
        saved = json.loads((tmp_path / "echo" / str(i) / "result.json").read_text())
        assert saved["kwargs"] == {"i": i}
    assert (tmp_path / "gaac" / "smoke" / "run" / "policy.safetensors").exists()
    stamp = (tmp_path / "gaac" / "smoke" / "result.json").stat().st_mtime_ns
    again = run_grid(jobs, tmp_path, backend="ray", progress=False)
    assert again == results
    assert (tmp_path / "gaac" / "smoke" / "result.json").stat().st_mtime_ns == stamp
