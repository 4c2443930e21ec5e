"""GAAC datasets in the ecosystem's format: Minari export and import.

``export_run`` writes a run's ``D_o`` (stage 1), ``D_1`` (the selected episodes) and ``W_2``
(``D_1`` with the GA-improved policy parameters, paper Sec. III-B) as three Minari datasets,
so offline-RL methods can train on GAAC-optimised data.  Each step's ``infos`` carry:

* ``theta`` -- ``[mu, sigma]`` of the policy at ``s_t`` (W_2: after the GA), ``[2A]``;
* ``delta`` -- the one-step TD error ``delta_t`` of stage 1;
* ``round``, ``episode``, ``step`` -- where the step came from in stage 1;
* ``improved`` -- W_2 only: the GA changed this step's theta (D_1 / D_o: all false).

Minari stores one info row per observation (the reset info first), so step ``t``'s values sit
at info row ``t + 1`` -- Gymnasium's convention that ``env.step(a_t)`` returns the info of
transition ``t``; row 0 (the reset) holds NaN / -1.  The run's state scaler and config are in
the dataset metadata (``gaac_scaler_mean``, ``gaac_scaler_std``, ``gaac_config``).

``load_transitions`` reads such a dataset back into :class:`Transitions`, which
``gaac run --from-minari ID`` feeds to stages 2-3 (:func:`gaac.pipeline.run`).
"""

from __future__ import annotations

import functools
import json
import os
import re
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gaac.dataset import Transitions
from gaac.envs import StateScaler
from gaac.errors import ArtifactError, ConfigError, GaacError
from gaac.io.artifacts import check_finite, read_json

KINDS = ("d_o", "d_1", "w_2")
_ID_PART = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_-]*")
MAX_ID = 200
"""Longest dataset id (or prefix) accepted."""
INFO_KEYS = ("theta", "delta", "round", "episode", "step", "improved")


def _minari():
    try:
        import minari
    except ImportError as exc:
        raise ConfigError("Minari datasets need the package: pip install 'gaac[datasets]'") from exc
    return minari


@contextmanager
def _root(root: Path | None):
    """Point Minari at ``root`` (MINARI_DATASETS_PATH) for the duration of a call."""
    if root is None:
        yield
        return
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(Path(root).resolve())
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def local_dataset(base: Path, dataset_id: str) -> bool:
    """Whether the datasets root ``base`` holds ``dataset_id``: its ``data/metadata.json`` is
    checked -- a regular file of at most ``MAX_MANIFEST_BYTES``, no FIFO, device or link --
    before Minari reads it; no other dataset's files are read (Minari's own listing opens
    every sibling's metadata, however large or blocking)."""
    from gaac.limits import MAX_MANIFEST_BYTES, check_file

    meta = Path(base) / dataset_id / "data" / "metadata.json"
    try:
        check_file(meta, MAX_MANIFEST_BYTES, "Minari metadata", ArtifactError, link=False)
        _check_data_files(meta.parent)
    except FileNotFoundError:
        return False
    except OSError as exc:
        raise ArtifactError(f"cannot read {str(meta)!r}: {exc.strerror or exc}") from exc
    return True


def _check_data_files(data: Path) -> None:
    """Every file of a dataset's ``data`` folder is checked as every file gaac reads, before
    Minari opens one: a regular file (no FIFO, device or link), all of them within the memory
    bound."""
    from gaac.limits import array_bound, check_file

    bound, total = array_bound(), 0
    for folder, dirs, files in os.walk(data):  # never into a linked folder
        for name in dirs:
            if os.path.islink(os.path.join(folder, name)):
                raise ArtifactError(
                    f"Minari data {os.path.join(folder, name)!r} is a link; gaac reads none"
                )
        for name in files:
            path = Path(folder) / name
            check_file(path, bound, "Minari data", ArtifactError, link=False)
            total += path.lstat().st_size
    if total > bound:
        raise ArtifactError(f"Minari data {str(data)!r} is larger than the memory bound")


def check_dataset_id(dataset_id: str, flag: str = "--from-minari", version: bool = True) -> str:
    """Refuse a Minari id (or, ``version`` False, an id prefix) outside the grammar
    ``NAMESPACE/.../NAME-vN``: '/'-separated parts of letters, digits, '_' and '-', none empty
    or '..', so every id names a folder inside the datasets root."""
    text = dataset_id if isinstance(dataset_id, str) else ""
    body = re.sub(r"-v[0-9]+$", "", text) if version else text
    parts = body.split("/")
    if (
        not text
        or len(text) > MAX_ID
        or (version and body == text)
        or len(parts) > 8
        or any(_ID_PART.fullmatch(p) is None for p in parts)
    ):
        shape = "NAMESPACE/NAME-vN" if version else "NAMESPACE/NAME"
        raise ConfigError(
            f"{flag} {dataset_id!r} is invalid: give {shape}, '/'-separated parts of letters, "
            f"digits, '_' and '-' (at most {MAX_ID} characters), e.g. gaac/mountaincar/run1"
        )
    return dataset_id


def _datasets_root(root: Path | None) -> Path:
    """The datasets folder (``root`` or Minari's default), checked to be a folder or creatable."""
    base = Path(root) if root is not None else None
    if base is None:
        env = os.environ.get("MINARI_DATASETS_PATH")
        base = Path(env) if env else Path.home() / ".minari" / "datasets"
    try:
        if base.exists() and not base.is_dir():
            raise ConfigError(f"--minari-root {str(base)!r} is not a folder")
        base.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ArtifactError(
            f"Minari datasets folder {str(base)!r} cannot be used: {exc.strerror or exc}"
        ) from exc
    return base


def _first_missing(base: Path, dataset_id: str) -> Path | None:
    """The outermost folder of ``base / dataset_id`` that does not exist yet (made by us)."""
    path = base
    for part in dataset_id.split("/"):
        path = path / part
        if not path.exists():
            return path
    return None


def default_prefix(env_id: str, run_dir: Path) -> str:
    """``gaac/<env family>/<run folder name>``, in the characters Minari ids accept."""
    family = env_id.split("/")[-1].split("-v")[0].lower()
    name = re.sub(r"[^A-Za-z0-9_]+", "_", Path(run_dir).resolve().name).strip("_") or "run"
    return f"gaac/{family}/{name}"


def _episode_buffers(data: Transitions, improved: np.ndarray):
    from minari.data_collector.episode_buffer import EpisodeBuffer

    keys = data.episode_keys()
    out = []
    for i, key in enumerate(np.unique(keys)):  # one vectorised slice per episode
        rows = np.nonzero(keys == key)[0]
        rows = rows[np.argsort(data.step[rows])]
        A2 = data.theta.shape[1]
        infos = {
            "theta": np.vstack([np.full((1, A2), np.nan, np.float32), data.theta[rows]]),
            "delta": np.concatenate([[np.nan], data.delta[rows]]).astype(np.float32),
            "round": np.concatenate([[-1], data.round[rows]]).astype(np.int64),
            "episode": np.concatenate([[-1], data.episode[rows]]).astype(np.int64),
            "step": np.concatenate([[-1], data.step[rows]]).astype(np.int64),
            "improved": np.concatenate([[False], improved[rows]]).astype(bool),
        }
        out.append(
            EpisodeBuffer(
                id=i,
                observations=np.vstack([data.obs[rows], data.next_obs[rows[-1]][None]]),
                actions=data.action[rows],
                rewards=data.reward[rows].astype(np.float64).tolist(),
                terminations=data.terminated[rows].tolist(),
                truncations=data.truncated[rows].tolist(),
                infos=infos,
            )
        )
    return out


def export_run(
    run_dir: Path,
    prefix: str | None = None,
    root: Path | None = None,
    kinds: tuple[str, ...] = KINDS,
) -> dict[str, str]:
    """Write ``kinds`` of the finished run ``run_dir`` as Minari datasets; return kind -> id.

    Ids are ``PREFIX-do-v0``, ``PREFIX-d1-v0``, ``PREFIX-w2-v0``; an existing id is an error
    (nothing is overwritten).  ``root`` overrides ``MINARI_DATASETS_PATH``.
    """
    from gaac.envs import env_spec
    from gaac.io.runfolder import RunFolder

    minari = _minari()
    if prefix is not None:  # before anything is read or written
        check_dataset_id(prefix, "--minari-prefix", version=False)
    bad = [k for k in kinds if k not in KINDS]
    if bad:
        raise ConfigError(f"unknown dataset kinds {bad}; accepted: {', '.join(KINDS)}")
    folder = RunFolder.open(Path(run_dir), readonly=True)
    cfg = folder.config
    if "stage2" not in folder.stages_done:
        raise ArtifactError(f"run folder {str(run_dir)!r} has no finished stage 2 (W_2) yet")
    sets, scaler = _run_sets(folder, env_spec(cfg))
    if prefix is None:
        prefix = default_prefix(cfg.env_id, run_dir)
    check_dataset_id(prefix, "--minari-prefix", version=False)
    ids = {k: f"{prefix}-{k.replace('_', '')}-v0" for k in kinds}
    meta = {
        "gaac_scaler_mean": [float(v) for v in scaler.mean],
        "gaac_scaler_std": [float(v) for v in scaler.std],
        "gaac_config": json.dumps(read_json(folder._file("config.json"))),
        "gaac_run_dir": str(Path(run_dir).resolve()),
    }
    base = _datasets_root(root)
    made: list[Path] = []
    with _root(base), _removed_on_failure(made):
        taken = [i for i in ids.values() if (base / i).exists() or (base / i).is_symlink()]
        if taken:
            raise ArtifactError(
                f"Minari dataset(s) {taken} already exist; choose another --minari-prefix "
                "(nothing was overwritten)"
            )
        for kind, dataset_id in ids.items():
            first = _first_missing(base, dataset_id)
            if first is not None:
                made.append(first)
            ds = _created(
                minari, dataset_id, *sets[kind], cfg, f"{kind.upper()} of run {Path(run_dir).name}"
            )
            ds.storage.update_metadata({**meta, "gaac_kind": kind})
    return ids


def _run_sets(folder, spec) -> tuple[dict[str, tuple], StateScaler]:
    """A finished run's D_o, D_1 and W_2, each with its rows' ``improved`` flags (W_2's: the
    rows the GA changed), and the run's state scaler."""
    cfg = folder.config
    s1 = folder.load_stage1(spec, cfg)
    stage2 = folder.load_stage2(cfg, spec)
    d_o = s1.result.data
    d1 = d_o.select(folder.load_d1_mask())
    sets = {
        "d_o": (d_o, np.zeros(len(d_o), bool)),
        "d_1": (d1, np.zeros(len(d1), bool)),
        "w_2": (stage2.w2, stage2.improved_rows(d1)),
    }
    return sets, s1.scaler


def _created(minari, dataset_id: str, data, improved, cfg, what: str):
    """Minari dataset ``dataset_id`` of ``data``'s episodes (HDF5), described as GAAC's ``what``."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # author/e-mail advice
        return minari.create_dataset_from_buffers(
            dataset_id,
            _episode_buffers(data, improved),
            env=cfg.env_id,
            algorithm_name=f"gaac ({cfg.preset}, collector {cfg.collect.collector})",
            author="gaac",
            author_email="gaac@users.noreply.github.com",
            code_permalink="https://github.com/gaac/gaac",
            description=f"GAAC {what} (seed {cfg.seed}); infos carry theta=[mu, sigma], "
            "delta, round, episode, step, improved",
            data_format="hdf5",
        )


@contextmanager
def _removed_on_failure(made: list[Path]):
    """On any failure, remove the folders in ``made`` (ours: they did not exist before), so a
    failed export never leaves a half-written dataset that breaks later imports."""
    import shutil

    try:
        yield
    except BaseException:
        for path in reversed(made):
            shutil.rmtree(path, ignore_errors=True)
        raise


def _info(infos: dict, key: str, T: int, default: np.ndarray) -> np.ndarray:
    """Step ``t``'s value of an info key (row ``t + 1``), or ``default``; as int64."""
    value = np.asarray(infos[key])[1 : T + 1] if key in infos else default
    return value.astype(np.int64)


@dataclass(frozen=True)
class MinariImport:
    data: Transitions
    env_id: str
    scaler: StateScaler | None
    """The exporting run's scaler, where the metadata carries one."""
    kind: str | None


def _malformed_dataset(read):
    """A dataset whose files parse but hold something else than Minari (or gaac) writes is an
    :class:`ArtifactError` naming it -- never an internal error."""

    @functools.wraps(read)
    def checked(dataset_id: str, *args, **kwargs):
        try:
            return read(dataset_id, *args, **kwargs)
        except GaacError:
            raise
        except (
            KeyError,
            TypeError,
            ValueError,
            AttributeError,
            IndexError,
            OSError,
            AssertionError,
        ) as exc:  # Minari checks its files with assert
            raise ArtifactError(
                f"Minari dataset {str(dataset_id)[:200]!r} cannot be read: {type(exc).__name__}: "
                f"{str(exc)[:200]} (its files were edited or written by another program)"
            ) from exc

    return checked


@_malformed_dataset
def load_transitions(dataset_id: str, root: Path | None = None) -> MinariImport:
    """Read a Minari dataset whose infos carry ``theta`` and ``delta`` into :class:`Transitions`.

    Episodes without ``round``/``episode`` infos become one round each.
    """
    minari = _minari()
    check_dataset_id(dataset_id)
    base = _datasets_root(root)
    with _root(base):
        if not local_dataset(base, dataset_id):
            raise ArtifactError(
                f"no local Minari dataset {dataset_id!r} under {str(base)!r} (it holds "
                f"{dataset_id}/data/metadata.json where it is there)"
            )
        ds = minari.load_dataset(dataset_id)
        meta = ds.storage.metadata
        env_spec = ds.spec.env_spec
        _check_dataset_size(ds, dataset_id)
        steps, limit_steps = 0, int(ds.total_steps)
        parts = []
        for n, ep in enumerate(ds.iterate_episodes()):
            parts.append(_episode(ep, n, dataset_id))  # refused first where infos are missing
            steps += len(ep.rewards)
            if steps > limit_steps:  # the metadata's total_steps was wrong: stop reading
                raise ArtifactError(
                    f"Minari dataset {dataset_id!r} holds more steps than its metadata's "
                    f"total_steps ({int(ds.total_steps)}); it cannot be trusted"
                )
    if not parts:
        raise ArtifactError(f"Minari dataset {dataset_id!r} holds no episodes")
    fields = Transitions.__dataclass_fields__
    data = Transitions(**{f: np.concatenate([getattr(p, f) for p in parts]) for f in fields})
    floats = ("obs", "next_obs", "action", "theta", "reward")
    floats += ("delta",) if data.has_td_errors else ()  # NaN throughout: not computed
    check_finite({f: getattr(data, f) for f in floats}, f"Minari dataset {dataset_id!r}")
    if data.theta.shape[1] != 2 * data.action.shape[1]:
        raise ArtifactError(
            f"Minari dataset {dataset_id!r}: theta has width {data.theta.shape[1]}, expected "
            f"2 x action width {data.action.shape[1]} ([mu, sigma])"
        )
    scaler = None
    if "gaac_scaler_mean" in meta and "gaac_scaler_std" in meta:
        scaler = StateScaler(
            np.asarray(meta["gaac_scaler_mean"], np.float32),
            np.asarray(meta["gaac_scaler_std"], np.float32),
        )
    env_id = env_spec.id if env_spec is not None else None
    if env_id is None:
        raise ArtifactError(f"Minari dataset {dataset_id!r} names no environment")
    return MinariImport(data, env_id, scaler, meta.get("gaac_kind"))


def _episode(ep, n: int, dataset_id: str) -> Transitions:
    """Minari episode ``ep`` (the dataset's ``n``-th) as transitions, its theta and delta from
    the step infos (refused where they are missing); without round/episode infos, round n."""
    infos = ep.infos or {}
    missing = [k for k in ("theta", "delta") if k not in infos]
    if missing:
        raise ArtifactError(
            f"Minari dataset {dataset_id!r} lacks {missing} in its step infos; stages "
            "2-3 need theta=[mu, sigma] and delta per step (export one with gaac export)"
        )
    T = len(ep.rewards)
    obs = np.asarray(ep.observations, np.float32)
    return Transitions(
        obs=obs[:T],
        theta=np.asarray(infos["theta"], np.float32)[1 : T + 1],
        delta=np.asarray(infos["delta"], np.float32)[1 : T + 1],
        action=np.asarray(ep.actions, np.float32).reshape(T, -1),
        reward=np.asarray(ep.rewards, np.float32),
        next_obs=obs[1 : T + 1],
        terminated=np.asarray(ep.terminations, bool),
        truncated=np.asarray(ep.truncations, bool),
        round=_info(infos, "round", T, np.full(T, n)),
        episode=_info(infos, "episode", T, np.zeros(T)),
        step=_info(infos, "step", T, np.arange(T)),
    )


def _check_dataset_size(ds, dataset_id: str) -> None:
    """Refuse a dataset whose transitions would not fit the memory bound, before reading them
    (float32 obs and next_obs, theta, action; the per-step scalars; a copy while joined)."""
    from gaac.limits import check_array_bytes

    try:
        steps = int(ds.total_steps)
        obs = int(np.prod(ds.observation_space.shape or (1,)))
        act = int(np.prod(ds.action_space.shape or (1,)))
    except (AttributeError, TypeError, ValueError) as exc:
        raise ArtifactError(f"Minari dataset {dataset_id!r} has no readable sizes: {exc}") from exc
    per_step = 4 * (2 * obs + 3 * act + 2) + 3 * 8 + 2
    check_array_bytes(2 * steps * per_step, f"Minari dataset {dataset_id!r}")


def as_stage1(imported: MinariImport):
    """An imported dataset as a stage-1 result (D_o), with its state scaler.

    Rounds are the ``round`` infos; per-episode arrays are ``[rounds, max episodes]``, NaN /
    0 where a round has fewer episodes.  No environment steps are taken here
    (``env_steps = 0``).  Without a saved scaler, one is fitted on the dataset's states.
    """
    from gaac.stage1.collect import Stage1Result

    data = imported.data
    stage1 = Stage1Result.from_data(data)
    scaler = imported.scaler
    if scaler is None:
        std = data.obs.std(0)
        scaler = StateScaler(data.obs.mean(0), np.where(std > 1e-8, std, 1.0).astype(np.float32))
    return scaler, stage1


@_malformed_dataset
def dataset_env_id(dataset_id: str, root: Path | None = None) -> str:
    """The environment id a local Minari dataset names (without reading its episodes)."""
    minari = _minari()
    check_dataset_id(dataset_id)
    base = _datasets_root(root)
    with _root(base):
        if not local_dataset(base, dataset_id):
            raise ArtifactError(f"no local Minari dataset {dataset_id!r} under {str(base)!r}")
        spec = minari.load_dataset(dataset_id).spec.env_spec
    if spec is None:
        raise ArtifactError(f"Minari dataset {dataset_id!r} names no environment")
    return spec.id
