"""``gaac export`` and ``gaac play``: a run's artifacts outside GAAC.

gaac export RUN_DIR [--onnx policy.onnx] [--minari] [--minari-prefix P] [--minari-root DIR]
gaac play RUN_DIR [--episodes N] [--video out.mp4] [--stochastic] [--seed S]
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro
from rich.console import Console

from gaac.cli.parse import parse
from gaac.errors import ConfigError


@dataclass(frozen=True)
class ExportArgs:
    """Export a finished run: the policy as ONNX and/or D_o, D_1, W_2 as Minari datasets."""

    run_dir: Annotated[Path, tyro.conf.Positional]
    """A run folder written by 'gaac run'."""
    onnx: Path | None = None
    """Write the final policy (state scaler included) to this .onnx file: raw state -> mu, sigma."""
    minari: bool = False
    """Write D_o, D_1 and W_2 as Minari datasets (theta and delta in each step's infos)."""
    minari_prefix: str | None = None
    """Dataset id prefix; ids are PREFIX-do-v0, PREFIX-d1-v0, PREFIX-w2-v0 (default gaac/ENV/RUN)."""
    minari_root: Path | None = None
    """Folder of Minari datasets (default: MINARI_DATASETS_PATH or ~/.minari/datasets)."""
    force: bool = False
    """Replace an existing --onnx file (without it an existing file is refused)."""


@dataclass(frozen=True)
class PlayArgs:
    """Run episodes of a saved policy and render them headlessly to a video file."""

    run_dir: Annotated[Path, tyro.conf.Positional]
    """A run folder written by 'gaac run'."""
    episodes: int = 1
    """Episodes to play (seeded seed, seed+1, ...)."""
    video: Path | None = None
    """Write the frames to this .mp4 (or .gif); without it the episodes run undrawn."""
    stochastic: bool = False
    """Act with a ~ N(mu, sigma) instead of a = mu."""
    seed: int = 0
    """Seed of the first episode."""
    fps: int | None = None
    """Frames per second of the video (default: the environment's render_fps), 1 to 240."""
    force: bool = False
    """Replace an existing --video file (without it an existing file is refused)."""


def cmd_export(argv: Sequence[str], console: Console) -> int:
    args = parse(ExportArgs, argv, prog="gaac export", description=ExportArgs.__doc__)
    if args.onnx is None and not args.minari:
        raise ConfigError("gaac export needs --onnx FILE and/or --minari (nothing to export)")
    if args.onnx is not None:
        from gaac.io.deploy import export_onnx

        path = export_onnx(args.run_dir, args.onnx, force=args.force)
        console.print(f"ONNX policy (raw state -> mu, sigma): {path}")
    if args.minari:
        from gaac.io.minari import export_run

        ids = export_run(args.run_dir, args.minari_prefix, args.minari_root)
        for kind, dataset_id in ids.items():
            console.print(f"Minari dataset {kind.upper()}: {dataset_id}")
    return 0


def cmd_play(argv: Sequence[str], console: Console) -> int:
    from gaac.io.deploy import play

    args = parse(PlayArgs, argv, prog="gaac play", description=PlayArgs.__doc__)
    result = play(
        args.run_dir,
        episodes=args.episodes,
        video=args.video,
        deterministic=not args.stochastic,
        seed=args.seed,
        fps=args.fps,
        force=args.force,
    )
    for k, (ret, n) in enumerate(zip(result.returns, result.lengths, strict=True)):
        console.print(f"episode {k} (seed {args.seed + k}): return {ret:.2f}, {n} steps")
    if result.video is not None:
        console.print(f"video: {result.video} ({result.frames} frames)")
    return 0
