"""Deploy and watch a trained policy: ONNX export and headless video.

``export_onnx`` writes the stage-3 optimal policy (paper Sec. III-C) with its state scaler
folded in: the ONNX graph maps *raw* environment states ``[B, S]`` to ``mu [B, A]`` and
``sigma [B, A]``, exactly as :meth:`GaussianPolicy.forward`.  Where the env's observations
are structured (a Dict, a goal), ``S`` is their flat form (:mod:`gaac.observations`; the
model's metadata names it under ``observation``).  Acting is left to the caller
(``a = mu`` or ``a ~ N(mu, sigma)``, clipped to the action box), as it is in PyTorch.

``play`` renders episodes of a saved policy to a video file with no screen: MountainCar
draws through Gymnasium's ``rgb_array`` mode (pygame), MuJoCo tasks through MuJoCo's
off-screen renderer (``MUJOCO_GL=egl`` by default, or ``osmesa``).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from gaac.envs import EnvSpec
from gaac.errors import ArtifactError, ConfigError, GaacError

ONNX_INPUT, ONNX_OUTPUTS = "state", ("mu", "sigma")
MAX_FPS = 240
"""Fastest frame rate of a video."""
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


def output_file(path: Path, flag: str, suffixes: tuple[str, ...], force: bool = False) -> Path:
    """Check that ``path`` may be written by a command's ``flag``: it names a file with one of
    ``suffixes`` in a folder that exists or can be made, and it does not exist yet (unless
    ``force``: then an existing *file* is replaced, atomically).  Refused, naming the path."""
    path = Path(path)
    if str(path) in ("", ".") or path.name in ("", ".", ".."):
        raise ConfigError(f"{flag} {str(path)!r} must name a file")
    if path.suffix.lower() not in suffixes:
        raise ConfigError(f"{flag} {str(path)!r} must end in {' or '.join(suffixes)}")
    try:
        if path.is_dir():
            raise ConfigError(f"{flag} {str(path)!r} is a folder; name a file")
        if (path.exists() or path.is_symlink()) and not force:
            raise ArtifactError(
                f"{flag} {str(path)!r} exists; pass --force to replace it, or name another "
                "file (nothing was written)"
            )
        path.parent.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=path.parent, prefix=f".{path.name}.", delete=True)
        probe.close()
    except OSError as exc:
        raise ArtifactError(
            f"{flag} {str(path)!r} cannot be written: {exc.strerror or exc} (nothing was written)"
        ) from exc
    return path


def export_onnx(run_dir: Path, path: Path, opset: int = 17, force: bool = False) -> Path:
    """Write the final policy of ``run_dir`` (scaler included) as an ONNX model at ``path``.

    The batch axis is dynamic.  An existing file is refused unless ``force``; the file is
    written under a temporary name and renamed into place.  Returns ``path``.
    """
    from gaac.io.artifacts import atomic_write
    from gaac.io.runfolder import load_policy

    _need("onnx", "deploy")
    path = output_file(path, "--onnx", (".onnx",), force)
    _cfg, spec, policy = load_policy(Path(run_dir))
    example = torch.zeros(2, spec.obs_dim)

    def write(tmp: Path) -> None:
        torch.onnx.export(
            policy.cpu().eval(),
            (example,),
            str(tmp),
            input_names=[ONNX_INPUT],
            output_names=list(ONNX_OUTPUTS),
            dynamic_axes={ONNX_INPUT: {0: "batch"}, "mu": {0: "batch"}, "sigma": {0: "batch"}},
            opset_version=opset,
            dynamo=False,  # the TorchScript exporter: one small static graph, no onnxscript
        )
        import onnx

        model = onnx.load(str(tmp))
        onnx.checker.check_model(model)
        meta = {
            "env_id": spec.env_id,
            "env_kwargs": spec.env_kwargs,
            "observation": spec.observation,
            "act_low": ",".join(f"{v:.9g}" for v in spec.act_low),
            "act_high": ",".join(f"{v:.9g}" for v in spec.act_high),
            "producer": "gaac export",
        }
        for k, v in meta.items():
            entry = model.metadata_props.add()
            entry.key, entry.value = k, v
        onnx.save(model, str(tmp))

    atomic_write(path, write)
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


def _render_env(spec: EnvSpec):
    """A ``render_mode='rgb_array'`` env, with a clear error where it cannot draw."""
    import gymnasium as gym

    env_id = spec.env_id
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    try:
        env = spec.make(render_mode="rgb_array")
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
    force: bool = True,
) -> PlayResult:
    """Run ``episodes`` episodes of the saved policy, rendering each frame to ``video`` (MP4).

    Episodes are seeded ``seed, seed + 1, ...``; ``deterministic`` acts with ``a = mu``.
    Without ``video`` the episodes run without drawing (a quick look at the returns).  The
    video is written under a temporary name and renamed into place when complete; with
    ``force`` False an existing ``video`` is refused (``gaac play`` passes False unless
    ``--force``).
    """
    from gaac.io.runfolder import load_policy
    from gaac.limits import MAX_ENV_STEPS

    _check_play(episodes, seed, fps)
    if video is not None:
        video = output_file(video, "--video", (".mp4", ".gif"), force)
    cfg, spec, policy = load_policy(Path(run_dir))  # checked before anything is drawn
    if episodes * spec.max_episode_steps > MAX_ENV_STEPS:
        raise ConfigError(
            f"--episodes {episodes} x {spec.max_episode_steps} steps exceeds the limit of "
            f"{MAX_ENV_STEPS:.0e} environment steps"
        )
    tmp = writer = None
    if video is not None:  # first: a machine that cannot draw fails before any work
        env, writer, tmp = _video_writer(spec, video, fps)
    else:
        env = spec.make()
    try:
        returns, lengths, frames = _play_episodes(
            env, policy, episodes, seed, deterministic, writer
        )
    except BaseException:
        if writer is not None:
            with contextlib.suppress(Exception):
                writer.close()
            Path(tmp).unlink(missing_ok=True)
        raise
    finally:
        env.close()
    if writer is not None:
        try:
            writer.close()
            os.replace(tmp, video)  # the finished video, under its name at once
        finally:
            Path(tmp).unlink(missing_ok=True)
    return PlayResult(returns, lengths, frames, video)


def _check_play(episodes: int, seed: int, fps: int | None) -> None:
    """:func:`play`'s counts, refused with one line naming the value and what is accepted."""
    from gaac.limits import MAX_COUNT, MAX_SEED

    if not 1 <= episodes <= MAX_COUNT:
        raise ConfigError(
            f"--episodes {episodes!r} is invalid: at least 1 episode, at most {MAX_COUNT}"
        )
    if not 0 <= seed <= MAX_SEED - episodes:
        raise ConfigError(
            f"--seed {seed!r} is invalid: it must be in [0, {MAX_SEED - episodes}] (episodes "
            "are seeded seed, seed+1, ...)"
        )
    if fps is not None and not 1 <= fps <= MAX_FPS:
        raise ConfigError(f"--fps {fps!r} is invalid: it must be in [1, {MAX_FPS}]")


def _video_writer(spec, video: Path, fps: int | None):
    """A rendering env and a writer of ``video``'s frames under a temporary name beside it (the
    env's own frame rate unless ``fps``): (env, writer, temporary path)."""
    imageio = _need("imageio", "video")
    mp4 = video.suffix.lower() == ".mp4"
    if mp4:
        _need("imageio_ffmpeg", "video")
    env = _render_env(spec)
    fps = fps or int(env.metadata.get("render_fps", 30))
    extra = {"macro_block_size": 2} if mp4 else {}  # H.264 needs even sizes, no more
    tmp = video.parent / f".{video.name}.{os.getpid()}.tmp{video.suffix}"
    return env, imageio.get_writer(str(tmp), fps=fps, **extra), tmp


def _play_episodes(env, policy, episodes: int, seed: int, deterministic: bool, writer):
    """Episodes seeded ``seed, seed + 1, ...`` of ``policy`` (every frame to ``writer``, where
    given): their returns, lengths and the frames written."""
    gen = torch.Generator().manual_seed(seed)
    returns, lengths, frames = [], [], 0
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
    return returns, lengths, frames
