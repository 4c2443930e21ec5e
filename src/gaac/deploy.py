"""Deploy and watch a trained policy (issue 8): ONNX export and headless video.

``export_onnx`` writes the stage-3 optimal policy (paper Sec. III-C) with its state scaler
folded in: the ONNX graph maps *raw* environment states ``[B, S]`` to ``mu [B, A]`` and
``sigma [B, A]``, exactly as :meth:`GaussianPolicy.forward`.  Acting is left to the caller
(``a = mu`` or ``a ~ N(mu, sigma)``, clipped to the action box), as it is in PyTorch.

``play`` renders episodes of a saved policy to a video file with no screen: MountainCar
draws through Gymnasium's ``rgb_array`` mode (pygame), MuJoCo tasks through MuJoCo's
off-screen renderer (``MUJOCO_GL=egl`` by default, or ``osmesa``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from gaac.envs import make_env
from gaac.errors import ArtifactError, ConfigError, GaacError

ONNX_INPUT, ONNX_OUTPUTS = "state", ("mu", "sigma")
MUJOCO_GL_PACKAGES = {
    "egl": "Debian/Ubuntu packages libegl1 and libgl1 (with Mesa: libegl-mesa0)",
    "osmesa": "Debian/Ubuntu package libosmesa6",
}


class RenderError(GaacError):
    """The environment cannot draw frames headlessly on this machine."""


def _need(module: str, extra: str):
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ConfigError(
            f"this command needs the Python package {module!r}: pip install 'gaac[{extra}]'"
        ) from exc


def export_onnx(run_dir: Path, path: Path, opset: int = 17) -> Path:
    """Write the final policy of ``run_dir`` (scaler included) as an ONNX model at ``path``.

    The batch axis is dynamic.  Returns ``path``.
    """
    from gaac.runfolder import load_policy

    _need("onnx", "deploy")
    _cfg, spec, policy = load_policy(Path(run_dir))
    path = Path(path)
    if path.suffix != ".onnx":
        raise ConfigError(f"--onnx {str(path)!r} must name a .onnx file")
    path.parent.mkdir(parents=True, exist_ok=True)
    example = torch.zeros(2, spec.obs_dim)
    torch.onnx.export(
        policy.cpu().eval(),
        (example,),
        str(path),
        input_names=[ONNX_INPUT],
        output_names=list(ONNX_OUTPUTS),
        dynamic_axes={ONNX_INPUT: {0: "batch"}, "mu": {0: "batch"}, "sigma": {0: "batch"}},
        opset_version=opset,
        dynamo=False,  # the TorchScript exporter: one small static graph, no onnxscript needed
    )
    import onnx

    model = onnx.load(str(path))
    onnx.checker.check_model(model)
    meta = {
        "env_id": spec.env_id,
        "act_low": ",".join(f"{v:.9g}" for v in spec.act_low),
        "act_high": ",".join(f"{v:.9g}" for v in spec.act_high),
        "producer": "gaac export",
    }
    for k, v in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.save(model, str(path))
    return path


def onnx_policy(path: Path):
    """An onnxruntime session for an exported policy: ``f(states) -> (mu, sigma)``."""
    ort = _need("onnxruntime", "deploy")
    if not Path(path).is_file():
        raise ArtifactError(f"no ONNX file at {str(path)!r}")
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])

    def run(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mu, sigma = session.run(list(ONNX_OUTPUTS), {ONNX_INPUT: states.astype(np.float32)})
        return mu, sigma

    return run


# ------------------------------------------------------------------------ watch


@dataclass(frozen=True)
class PlayResult:
    returns: list[float]
    lengths: list[int]
    frames: int
    video: Path | None


def _render_env(env_id: str, max_episode_steps: int | None):
    """A ``render_mode='rgb_array'`` env, with a clear error where it cannot draw."""
    import gymnasium as gym

    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    try:
        env = make_env(env_id, max_episode_steps, render_mode="rgb_array")
        env.reset(seed=0)
        frame = env.render()
    except gym.error.DependencyNotInstalled as exc:
        raise RenderError(
            f"{env_id} cannot render: {exc}. For classic-control tasks: pip install 'gaac[video]'"
        ) from exc
    except Exception as exc:  # MuJoCo's GL back-ends fail with AttributeError/RuntimeError
        gl = os.environ.get("MUJOCO_GL", "")
        need = MUJOCO_GL_PACKAGES.get(gl, "an OpenGL back-end: MUJOCO_GL=egl or osmesa")
        raise RenderError(
            f"{env_id} cannot render headlessly with MUJOCO_GL={gl!r} ({type(exc).__name__}: "
            f"{exc}); it needs the {need}, or set MUJOCO_GL to the other of egl/osmesa"
        ) from exc
    if not isinstance(frame, np.ndarray) or frame.ndim != 3:
        raise RenderError(f"{env_id} gave no RGB frame in rgb_array mode (got {type(frame)})")
    return env


def play(
    run_dir: Path,
    episodes: int = 1,
    video: Path | None = None,
    deterministic: bool = True,
    seed: int = 0,
    fps: int | None = None,
) -> PlayResult:
    """Run ``episodes`` episodes of the saved policy, rendering each frame to ``video`` (MP4).

    Episodes are seeded ``seed, seed + 1, ...``; ``deterministic`` acts with ``a = mu``.
    Without ``video`` the episodes run without drawing (a quick look at the returns).
    """
    from gaac.runfolder import load_config, load_policy

    if episodes < 1:
        raise ConfigError(f"--episodes {episodes!r} is invalid: at least 1 episode")
    if video is not None and Path(video).suffix.lower() not in (".mp4", ".gif"):
        raise ConfigError(f"--video {str(video)!r} must end in .mp4 or .gif")
    _, cfg = load_config(Path(run_dir))
    if video is not None:  # first: a machine that cannot draw fails before any work
        imageio = _need("imageio", "video")
        if Path(video).suffix.lower() == ".mp4":
            _need("imageio_ffmpeg", "video")
        env = _render_env(cfg.env_id, cfg.collect.max_episode_steps)
        fps = fps or int(env.metadata.get("render_fps", 30))
        Path(video).parent.mkdir(parents=True, exist_ok=True)
        mp4 = Path(video).suffix.lower() == ".mp4"
        extra = {"macro_block_size": 2} if mp4 else {}  # H.264 needs even sizes, no more
        writer = imageio.get_writer(str(video), fps=fps, **extra)
    else:
        env = make_env(cfg.env_id, cfg.collect.max_episode_steps)
        writer = None
    _, spec, policy = load_policy(Path(run_dir))
    gen = torch.Generator().manual_seed(seed)
    returns, lengths, frames = [], [], 0
    try:
        for k in range(episodes):
            obs, _ = env.reset(seed=seed + k)
            total, steps, done = 0.0, 0, False
            while not done:
                if writer is not None:
                    writer.append_data(env.render())
                    frames += 1
                state = torch.as_tensor(np.asarray(obs, np.float32))[None]
                action = policy.act(state, deterministic, gen)[0].numpy()
                obs, reward, terminated, truncated, _ = env.step(action)
                total, steps = total + float(reward), steps + 1
                done = terminated or truncated
            if writer is not None:
                writer.append_data(env.render())
                frames += 1
            returns.append(total)
            lengths.append(steps)
    finally:
        if writer is not None:
            writer.close()
        env.close()
    return PlayResult(returns, lengths, frames, Path(video) if video else None)
