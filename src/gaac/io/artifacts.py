"""Run folders: safetensors for arrays and weights, JSON for metadata, atomic writes.

Nothing here unpickles: arrays go through ``safetensors`` and metadata through ``json``.
Every file is written to a temporary name and renamed into place, so a run killed mid-write
never leaves a half-written artifact under the real name; the manifest records a SHA-256 of
each artifact so a corrupted one is detected, named, and never silently used.
"""

from __future__ import annotations

import contextvars
import errno
import hashlib
import json
import math
import os
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from gaac.errors import ArtifactError, NoSpaceError

FORMAT_VERSION = 2
"""Run-folder format; a folder written by a newer version is refused."""


TMP_MARK = "gaac-"
"""Marks the temporary files gaac writes (``.NAME.gaac-XXXX.tmp``): the only ones it deletes."""
LOCK = ".gaac.lock"
"""The lock file of a run folder: held by the one process that writes into it."""


def lock_folder(path: Path) -> int:
    """Hold ``path``'s lock (``LOCK``, an exclusive ``flock`` kept until the process ends or
    :func:`os.close` of the returned descriptor); refused where another process holds it."""
    import fcntl

    fd = os.open(Path(path) / LOCK, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise ArtifactError(
            f"run folder {str(path)!r} is in use by another gaac process; wait for it to end, "
            "or choose another --out (nothing was written)"
        ) from None
    return fd


def atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    """Call ``write(tmp)`` then rename ``tmp`` over ``path`` (same folder, so the rename is atomic)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{TMP_MARK}", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if out_of_space(exc):
            raise NoSpaceError(
                f"no space left writing {str(path)!r} ({str(exc)[:120]}): free disk space, or "
                "raise the quota or file-size limit; what was written before is kept"
            ) from exc
        raise


NO_SPACE = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)
_NO_SPACE_TEXT = ("No space left", "File too large", "Disk quota", "os error 28", "os error 27")


def out_of_space(exc: BaseException) -> bool:
    """Whether ``exc`` says the disk, a quota or the file-size limit is full (an OSError, or
    a library's own error carrying one's text: safetensors, torch)."""
    if isinstance(exc, OSError) and exc.errno in NO_SPACE:
        return True
    return not isinstance(exc, KeyboardInterrupt) and any(t in str(exc) for t in _NO_SPACE_TEXT)


LEDGER = ".gaac-written.json"
"""In a command's --out folder: the SHA-256 of each output file gaac wrote there."""
FORCE_OUTPUTS: contextvars.ContextVar[bool] = contextvars.ContextVar("force", default=False)
"""Set by a command's --force: replace output files gaac did not write."""


def write_output(path: Path, write: Callable[[Path], None]) -> None:
    """Write a command's output file (a table, a report, a figure) with ``write(tmp)``: never
    through a link, never over a file gaac did not write there (its ledger, ``LEDGER``, holds
    the digest of what gaac wrote) unless ``--force``; then the ledger records it."""
    path = Path(path)
    folder = path.parent
    for where in (folder, path):
        if where.is_symlink():
            raise ArtifactError(
                f"{str(where)!r} is a symbolic link (to {os.readlink(where)!r}); gaac writes its "
                "outputs only into plain folders (nothing was written)"
            )
    folder.mkdir(parents=True, exist_ok=True)
    ledger_path = folder / LEDGER
    try:
        ledger = read_json(ledger_path) if ledger_path.is_file() else {}
    except ArtifactError:
        ledger = {}
    ledger = ledger if isinstance(ledger, dict) else {}
    if (path.exists() or path.is_symlink()) and not FORCE_OUTPUTS.get():
        if not path.is_file() or ledger.get(path.name) != sha256(path):
            raise ArtifactError(
                f"{str(path)!r} exists and is not a file gaac wrote there (or it was edited "
                "since); pass --force to replace it, or choose another --out"
            )
    atomic_write(path, write)
    ledger[path.name] = sha256(path)
    atomic_write(ledger_path, lambda tmp: tmp.write_text(json.dumps(ledger, indent=1) + "\n"))


def write_output_text(path: Path, text: str) -> None:
    write_output(path, lambda tmp: tmp.write_text(text))


def write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda tmp: tmp.write_text(text))


def write_json(path: Path, obj: Any) -> None:
    """``obj`` as strict JSON: a non-finite number (an undefined metric) is written ``null``,
    never the bare ``NaN`` no other JSON reader takes."""
    text = json.dumps(finite_json(obj), indent=2, default=_json_default, allow_nan=False)
    write_text(path, text + "\n")


def finite_json(obj: Any) -> Any:
    """``obj`` with every NaN or infinity (float or numpy scalar) replaced by None."""
    if isinstance(obj, dict):
        return {k: finite_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return finite_json(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def read_json(path: Path, limit: int | None = None) -> Any:
    """Parse a JSON file, size-checked before it is read (``limits.MAX_JSON_BYTES``)."""
    from gaac import limits

    path = Path(path)
    raw = limits.read_bounded(path, limit or limits.MAX_JSON_BYTES, "file", ArtifactError)
    try:
        return json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:  # JSONDecodeError too
        why = "nested too deeply" if isinstance(exc, RecursionError) else str(exc)[:200]
        raise ArtifactError(f"file {str(path)!r} is not valid JSON: {why}") from exc


def save_arrays(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Save named numpy arrays as safetensors, atomically."""
    from safetensors.numpy import save_file

    clean = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
    atomic_write(path, lambda tmp: save_file(clean, str(tmp)))


def load_arrays(path: Path) -> dict[str, np.ndarray]:
    """Load a safetensors file's arrays (:func:`read_arrays`)."""
    return read_arrays(path)[0]


def read_arrays(path: Path, what: str = "file") -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """A safetensors file's arrays and its metadata; any failure is an :class:`ArtifactError`
    naming the file.

    It is read as every file gaac reads (``limits.read_bounded``: a regular file within the
    memory bound), and its header is checked before it is parsed: at most
    ``limits.MAX_HEADER_BYTES``, and inside the file."""
    from safetensors.numpy import load

    from gaac import limits

    path = Path(path)
    raw = limits.read_bounded(path, limits.array_bound(), what, ArtifactError)
    n = int.from_bytes(raw[:8], "little") if len(raw) >= 8 else 0
    if n > limits.MAX_HEADER_BYTES or n + 8 > len(raw):
        raise ArtifactError(
            f"{what} {str(path)!r} is not a valid safetensors file: its header claims {n} "
            f"bytes (file {len(raw)} bytes, limit {limits.MAX_HEADER_BYTES})"
        )
    try:
        meta = json.loads(raw[8 : 8 + n]).get("__metadata__") or {}
        if not isinstance(meta, dict):
            raise ValueError("its metadata is not a JSON object")
        return dict(load(raw)), meta
    except Exception as exc:  # safetensors raises several types for bad bytes
        raise ArtifactError(
            f"{what} {str(path)!r} is not a valid safetensors file: {str(exc)[:200]}"
        ) from exc


def check_finite(arrays: dict[str, np.ndarray], where: str) -> None:
    """Refuse float arrays holding NaN or infinity, naming the array and ``where``."""
    for name, value in arrays.items():
        if np.issubdtype(value.dtype, np.floating) and not np.isfinite(value).all():
            raise ArtifactError(
                f"{where}: {name!r} holds NaN or infinite values; it cannot be used "
                "(re-run the stage that wrote it)"
            )


def save_module(path: Path, module: Any) -> None:
    """Save a torch module's state dict (weights and buffers) as safetensors."""
    arrays = {k: v.detach().cpu().numpy() for k, v in module.state_dict().items()}
    save_arrays(path, arrays)


def load_module(path: Path, module: Any, infinite_ok: tuple[str, ...] = ()) -> Any:
    """Load weights saved by :func:`save_module` into ``module`` (shapes must match; the
    buffers named in ``infinite_ok`` may hold +-inf, never NaN)."""
    import torch

    arrays = load_arrays(path)
    expected = module.state_dict()
    if set(arrays) != set(expected):
        raise ArtifactError(
            f"weights {str(path)!r} hold {sorted(arrays)}, expected {sorted(expected)}"
        )
    for name, tensor in expected.items():
        if tuple(arrays[name].shape) != tuple(tensor.shape):
            raise ArtifactError(
                f"weights {str(path)!r}: {name!r} has shape {arrays[name].shape}, "
                f"expected {tuple(tensor.shape)}"
            )
    check_finite(
        {k: v for k, v in arrays.items() if k not in infinite_ok}, f"weights {str(path)!r}"
    )
    for name in infinite_ok:
        if name in arrays and np.isnan(arrays[name]).any():
            raise ArtifactError(f"weights {str(path)!r}: {name!r} holds NaN values")
    module.load_state_dict({k: torch.from_numpy(v.copy()) for k, v in arrays.items()})
    return module


def sha256(path: Path) -> str:
    """The file's digest, read in chunks (a regular file within the memory bound only)."""
    from gaac import limits

    limits.check_file(path, limits.array_bound(), "file", ArtifactError)
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def plain_name(name: Any) -> bool:
    """A file name of the run folder itself: no folder part, no ``..``, no NUL."""
    return (
        isinstance(name, str)
        and name not in ("", ".", "..")
        and not any(c in name for c in "/\\\0")
        and len(name) <= 255
    )


def inside(run_dir: Path, name: str) -> Path:
    """``run_dir / name``, checked to stay in the run folder: a plain name (no folder, no
    ``..``), and, where it exists, no symbolic link and resolving inside the folder."""
    if not plain_name(name):
        raise ArtifactError(f"artifact name {name!r} points outside the run folder")
    path = Path(run_dir) / name
    if path.is_symlink():
        raise ArtifactError(
            f"{str(path)!r} is a symbolic link (to {str(os.readlink(path))!r}); a run folder "
            "holds its own files: replace the link by the file or folder itself"
        )
    try:
        real, home = path.resolve(), Path(run_dir).resolve()
    except (OSError, RuntimeError) as exc:
        raise ArtifactError(f"cannot resolve {str(path)!r}: {exc}") from exc
    if real.parent != home:
        raise ArtifactError(f"{str(path)!r} resolves outside its run folder, to {str(real)!r}")
    return path


def verify(run_dir: Path, name: str, manifest: dict[str, Any]) -> Path:
    """Path of artifact ``name`` after checking it against the manifest's checksum (and that
    it is a regular file of the run folder itself, no larger than the memory bound)."""
    from gaac import limits

    path = inside(run_dir, name)
    expected = manifest.get("artifacts", {}).get(name)
    if expected is None:
        raise ArtifactError(f"run folder {str(run_dir)!r} records no artifact {name!r}")
    if not path.is_file():
        raise ArtifactError(f"artifact {str(path)!r} is missing (or not a regular file)")
    limits.check_array_bytes(path.stat().st_size, f"artifact {str(path)!r}")
    if sha256(path) != expected:
        raise ArtifactError(f"artifact {str(path)!r} is corrupted: its checksum does not match")
    return path


def git_revision() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).parent,
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def versions() -> dict[str, str]:
    import platform

    import gymnasium
    import torch

    from gaac._version import __version__

    return {
        "gaac": __version__,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        "numpy": np.__version__,
    }


def read_manifest(run_dir: Path) -> dict[str, Any]:
    """Read and check a run folder's manifest (exists, our format, not from a newer version)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ArtifactError(f"run folder {str(run_dir)!r} does not exist")
    from gaac import limits

    manifest = read_json(inside(run_dir, "manifest.json"), limits.MAX_MANIFEST_BYTES)
    if not isinstance(manifest, dict) or "format_version" not in manifest:
        raise ArtifactError(f"{str(run_dir / 'manifest.json')!r} is not a gaac manifest")
    version = manifest["format_version"]
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise ArtifactError(f"{str(run_dir / 'manifest.json')!r}: bad format_version {version!r}")
    if version > FORMAT_VERSION:
        raise ArtifactError(
            f"run folder {str(run_dir)!r} has format version {version!r}; this gaac reads "
            f"version {FORMAT_VERSION}: upgrade gaac"
        )
    if version < FORMAT_VERSION:
        raise ArtifactError(
            f"run folder {str(run_dir)!r} has format version {version!r}, written by an older "
            f"gaac (its config's fields have changed); this gaac reads version "
            f"{FORMAT_VERSION}: run it again"
        )
    _check_schema(run_dir, manifest)
    return manifest


STAGE_ORDER = ("stage1", "stage2", "stage3", "evaluation")
"""The stages of a run, in the order a manifest records them done."""

_MANIFEST_TYPES: dict[str, type | tuple[type, ...]] = {
    "env_id": str,
    "seed": int,
    "stages_done": list,
    "timings": dict,
    "artifacts": dict,
    "env_steps": int,
}


def _check_schema(run_dir: Path, manifest: dict[str, Any]) -> None:
    where = str(Path(run_dir) / "manifest.json")
    for key, kind in _MANIFEST_TYPES.items():
        if not isinstance(manifest.get(key), kind) or isinstance(manifest.get(key), bool):
            raise ArtifactError(f"{where!r}: field {key!r} is missing or not a {kind.__name__}")
    done = manifest["stages_done"]
    if done != list(STAGE_ORDER[: len(done)]):
        raise ArtifactError(
            f"{where!r}: 'stages_done' must list stage names in order, a beginning of "
            f"{', '.join(STAGE_ORDER)}"
        )
    from gaac.limits import MAX_ARTIFACTS

    if len(manifest["artifacts"]) > MAX_ARTIFACTS:
        raise ArtifactError(
            f"{where!r} records {len(manifest['artifacts'])} artifacts; the limit is "
            f"{MAX_ARTIFACTS}"
        )
    if not all(isinstance(k, str) and isinstance(v, str) for k, v in manifest["artifacts"].items()):
        raise ArtifactError(f"{where!r}: 'artifacts' must map file names to checksums")
    outside = [k for k in manifest["artifacts"] if not plain_name(k)]
    if outside:
        raise ArtifactError(
            f"{where!r}: artifact name {outside[0][:100]!r} points outside the run folder"
        )
    if not all(isinstance(v, int | float) for v in manifest["timings"].values()):
        raise ArtifactError(f"{where!r}: 'timings' must map stages to seconds")
    for key in ("scaler_steps", "stage1_steps"):
        if key in manifest and (not isinstance(manifest[key], int) or manifest[key] < 0):
            raise ArtifactError(f"{where!r}: field {key!r} must be a non-negative integer")
    failed = manifest.get("failed_rounds", {})
    if not isinstance(failed, dict) or not all(
        isinstance(k, str) and k.isdigit() and isinstance(v, str) for k, v in failed.items()
    ):
        raise ArtifactError(f"{where!r}: 'failed_rounds' must map round numbers to reasons")
