"""The bounds of every input: value ranges, file sizes, and the memory and work a run may ask for.

Three kinds of limit, each named in its refusal with the value and the bound:

* **value ranges** (checked in the config's ``__post_init__``): a seed fits the generators
  (``[0, MAX_SEED]``), a count (episodes, rounds, epochs, population, ...) is at most
  ``MAX_COUNT``, an episode length or rollout at most ``MAX_STEPS``, a layer at most
  ``MAX_WIDTH`` wide and a network at most ``MAX_LAYERS`` deep; every float is finite;
* **file sizes** (checked before a file is read): JSON ``MAX_JSON_BYTES`` (a manifest or
  config ``MAX_MANIFEST_BYTES``), YAML
  ``MAX_YAML_BYTES`` with at most ``MAX_YAML_NODES`` nodes after alias expansion and
  ``MAX_YAML_DEPTH`` levels, a safetensors header ``MAX_HEADER_BYTES``;
* **memory and work** (:func:`check_run`, once the environment's sizes are known): a
  simple, documented upper estimate of the bytes each stage holds at once
  (:func:`estimate_bytes`) must stay under :func:`memory_bound` (the machine's physical
  memory, or the process's address-space limit where lower), and the environment steps of
  stage 1 and of the evaluation under ``MAX_ENV_STEPS``.
"""

from __future__ import annotations

import math
import os
import resource
import stat
from pathlib import Path
from typing import Any

from gaac.errors import ArtifactError, ConfigError, GaacError

MAX_SEED = 2**63 - 1
"""Largest run seed: the int64 range every generator (numpy, torch) and file format holds."""
MAX_COUNT = 10**6
"""Largest count: episodes, rounds, epochs, generations, population, members, batch size, ..."""
MAX_STEPS = 10**7
"""Largest episode time limit and scaler rollout, in environment steps."""
MAX_WIDTH = 2**16
"""Widest hidden layer."""
MAX_LAYERS = 64
"""Most hidden layers of one network."""
MAX_ENV_STEPS = 10**9
"""Most environment steps one stage (stage 1, or the evaluation) may plan."""
MAX_JSON_BYTES = 32 * 2**20
"""Largest JSON file read (metrics, evaluations)."""
MAX_MANIFEST_BYTES = 2**20
"""Largest manifest.json or config.json read (a real one holds a few KiB)."""
MAX_ARTIFACTS = 1000
"""Most artifacts a manifest may record."""
MAX_YAML_BYTES = 2**20
"""Largest YAML override file read."""
MAX_YAML_NODES = 100_000
"""Most YAML nodes of a config file, counted with every alias expanded."""
MAX_YAML_DEPTH = 64
"""Deepest YAML nesting of a config file."""
MAX_HEADER_BYTES = 100 * 2**20
"""Largest safetensors header (its JSON table of tensors)."""
MEMORY_SHARE = 0.75
"""Share of :func:`memory_bound` a run's estimate may use."""


def check_file(
    path: Path, limit: int, what: str, error: type[GaacError] = ConfigError, *, link: bool = True
) -> None:
    """Refuse ``path`` unless it is a regular file of at most ``limit`` bytes (no FIFO or
    device, which a read could block on; with ``link`` False, no symbolic link either),
    checked without opening it.  A missing file raises FileNotFoundError."""
    path = Path(path)
    info = os.stat(path) if link else os.lstat(path)
    if not stat.S_ISREG(info.st_mode):
        raise error(f"{what} {str(path)!r} is not a regular file; gaac reads none")
    if info.st_size > limit:
        raise error(
            f"{what} {str(path)!r} is {fmt_bytes(info.st_size)}, larger than the limit of "
            f"{fmt_bytes(limit)}"
        )


def read_bounded(path: Path, limit: int, what: str, error: type[GaacError] = ConfigError) -> bytes:
    """The bytes of the regular file ``path``, refused (``error`` naming the file and the
    size) where it is larger than ``limit``: checked before it is read (:func:`check_file`),
    and never more than ``limit + 1`` bytes read (a file that grows while read is refused)."""
    path = Path(path)
    try:
        check_file(path, limit, what, error)
        with open(path, "rb") as f:
            data = f.read(limit + 1)
    except FileNotFoundError as exc:
        raise error(f"missing {what} {str(path)!r}") from exc
    except OSError as exc:
        raise error(f"cannot read {what} {str(path)!r}: {exc.strerror or exc}") from exc
    if len(data) > limit:
        raise error(f"{what} {str(path)!r} is larger than the limit of {fmt_bytes(limit)}")
    return data


def fmt_bytes(n: float) -> str:
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{int(n)} B"


def memory_bound() -> int:
    """Bytes a run may plan for: physical memory, or the address-space / data rlimit if lower."""
    bounds = []
    try:
        bounds.append(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - non-POSIX
        pass
    for limit in (resource.RLIMIT_AS, resource.RLIMIT_DATA):
        soft = resource.getrlimit(limit)[0]
        if soft != resource.RLIM_INFINITY and soft > 0:
            bounds.append(soft)
    return int(min(bounds)) if bounds else 2**40


def _mlp_params(sizes: list[int]) -> int:
    return sum(a * b + b for a, b in zip(sizes[:-1], sizes[1:], strict=False))


def estimate_bytes(cfg: Any, spec: Any, d_o_rows: int | None = None) -> dict[str, int]:
    """An upper estimate of the bytes each part of a run holds at once (float32 = 4 bytes).

    * ``stage 1``: the buffers of all M rounds (run as one batched learner), each
      ``N * T`` steps of ``obs, next_obs [S], theta [2A], action [A], noise [A]`` (float32)
      plus delta, reward (float32), episode, step (int64), two flags (bool), kept twice
      (buffers and the concatenated D_o), and the actor and critic of every round with
      gradients and two Adam moments (4 copies); the scaler rollout's ``scaler_steps * S``
      float64 states;
    * ``stage 2``: the PFM ensemble (folds + 1 members, 4 copies) and its training rows; the GA
      population ``|D'| * J * (S + 2A)`` with the fitness model's widest activation per
      candidate, three copies (population, children, fitness), where ``|D'| <= eta * |D_o|``;
      route 'policy': the dynamics ensemble (4 copies) and its rollouts;
    * ``stage 3``: W_2 and the policy network (4 copies);
    * ``evaluation``: the per-episode arrays of every mode (three 8-byte values).

    ``d_o_rows``: the size of D_o where it is known (a Minari dataset), else ``M * N * T``.
    """
    S, A, T = int(spec.obs_dim), int(spec.act_dim), int(spec.max_episode_steps)
    c = cfg.collect
    M, N = int(c.rounds), int(c.episodes_per_round)
    step = 4 * (2 * S + 2 * A + 2 * A + 2) + 8 * 2 + 2
    planned = M * (int(c.steps) if getattr(c, "steps", None) is not None else N * T)
    rows = int(d_o_rows) if d_o_rows is not None else planned
    actor = _mlp_params([S, *c.actor_hidden, 2 * A])
    critic = _mlp_params([S, *c.critic_hidden, 1])
    parts = {}
    if d_o_rows is None:
        parts["stage 1"] = 2 * rows * step + M * 16 * (actor + critic) + 8 * S * c.scaler_steps
    f, g = cfg.fitness, cfg.ga
    members = f.folds + 1
    pfm = members * 16 * _mlp_params([S + 2 * A, *f.hidden, 1])
    pfm_rows = rows * 4 * (S + 2 * A + 2) * 3
    d_prime = math.ceil(g.eta * rows) if g.enabled else 0
    width = S + 2 * A + max(f.hidden)
    ga = d_prime * g.population * width * 4 * 3
    parts["stage 2"] = pfm + pfm_rows + ga
    m = cfg.model
    if m.route != "off":
        e, se = m.ensemble, m.search
        dyn = e.members * 16 * _mlp_params([S + A, *e.hidden, S + 2])
        rollouts = se.ga.population * e.members * max(se.starts, se.validation_starts)
        parts["stage 2"] = dyn + rollouts * 4 * (S + A + max(e.hidden)) * 3
    if getattr(c, "collector", None) == "ars":  # every learner's 2 n_delta perturbed policies
        parts["stage 1"] = parts.get("stage 1", 0) + c.ars.learners * 2 * c.ars.n_delta * S * A * 8
    policy = 16 * _mlp_params([S, *cfg.distill.hidden, 2 * A])
    parts["stage 3"] = rows * step + policy
    parts["evaluation"] = cfg.evaluation.episodes * len(cfg.evaluation.modes) * 24
    return {k: int(v) for k, v in parts.items()}


MAX_WORK = 10**14
"""Most rows one part of a run may push through its networks (about a day of compute)."""


def estimate_work(cfg: Any, spec: Any, d_o_rows: int | None = None) -> dict[str, tuple[int, str]]:
    """An upper estimate of the rows each training loop pushes through a network, with the
    settings that size it: every epoch, generation, iteration and start counted at its limit
    (early stops only make it less)."""
    T = int(spec.max_episode_steps)
    c, f, g, d, m = cfg.collect, cfg.fitness, cfg.ga, cfg.distill, cfg.model
    planned = c.rounds * (c.steps if c.steps is not None else c.episodes_per_round * T)
    rows = int(d_o_rows) if d_o_rows is not None else planned
    d_prime = math.ceil(g.eta * rows) if g.enabled else 0
    work = {
        "the PFM": ((f.folds + 1) * f.max_epochs * rows, "fitness.folds x max_epochs x |D_o|"),
        "the GA": (
            d_prime * g.population * g.generations,
            "ga.eta x |D_o| x ga.population x ga.generations",
        ),
        "stage 3": (d.epochs * rows, "distill.epochs x |D_o|"),
    }
    if m.route != "off":
        e, se = m.ensemble, m.search
        starts = se.starts + se.validation_starts
        work["the dynamics model"] = (
            e.members * e.max_epochs * rows,
            "model.ensemble.members x max_epochs x |D_o|",
        )
        work["the model search"] = (
            se.iterations * se.ga.generations * se.ga.population * e.members * starts * T,
            "model.search.iterations x ga.generations x ga.population x ensemble.members x "
            "(starts + validation_starts) x episode steps",
        )
    return work


def planned_env_steps(cfg: Any, spec: Any) -> dict[str, int]:
    """The environment steps each part of a run plans at most: the scaler rollout, stage 1,
    the model route's real check, the evaluation (every mode, and the random policy's)."""
    c, e, guards = cfg.collect, cfg.evaluation, cfg.model.guards
    T = int(spec.max_episode_steps)
    stage1 = c.rounds * (c.steps if c.steps is not None else c.episodes_per_round * T)
    real = guards.real_check * min(T, guards.real_check_steps) if cfg.model.route != "off" else 0
    modes = len(e.modes) + int(e.random)
    return {
        "scaler": c.scaler_steps,
        "stage 1": stage1,
        "real check": real,
        "evaluation": e.episodes * modes * T,
    }


def check_work(cfg: Any, spec: Any, d_o_rows: int | None = None) -> None:
    """Refuse a run one of whose loops plans more than MAX_WORK rows, naming its settings."""
    for part, (rows, sizes) in estimate_work(cfg, spec, d_o_rows).items():
        if rows > MAX_WORK:
            raise ConfigError(
                f"{part} plans about {rows:.2g} rows through its networks ({sizes}); the limit "
                f"is {MAX_WORK:.0e}: lower one of them"
            )
    real = planned_env_steps(cfg, spec)["real check"]
    if real > MAX_ENV_STEPS:
        raise ConfigError(
            f"the real check plans {real:.3g} environment steps (model.guards.real_check x "
            f"real_check_steps); the limit is {MAX_ENV_STEPS:.0e}"
        )


def check_run(cfg: Any, spec: Any, d_o_rows: int | None = None) -> None:
    """Refuse a run whose planned work or memory exceeds the bounds, before anything is
    allocated or written: the message names the setting, the estimate and the bound.

    ``d_o_rows``: the size of D_o where it is imported (a Minari dataset), else ``None``
    (stage 1 collects ``M * N`` episodes of up to ``T`` steps)."""
    c = cfg.collect
    T = _episode_length(spec)
    if getattr(c, "collector", None) == "ars":
        c.ars_training_episodes(T, spec.env_id)  # refuses checks that leave too few
    T = c.episode_steps(T, spec.env_id)  # ARS's own episodes may be shorter
    if d_o_rows is None and getattr(c, "steps", None) is not None:
        if c.rounds * c.steps > MAX_ENV_STEPS:
            raise ConfigError(
                f"stage 1 plans {c.rounds * c.steps:.3g} environment steps (collect.rounds="
                f"{c.rounds} x collect.steps={c.steps}); the limit is {MAX_ENV_STEPS:.0e}"
            )
    elif d_o_rows is None:
        steps = c.rounds * c.episodes_per_round * T
        if steps > MAX_ENV_STEPS:
            raise ConfigError(
                f"stage 1 plans {steps:.3g} environment steps (collect.rounds={c.rounds} x "
                f"collect.episodes_per_round={c.episodes_per_round} x {T} steps per episode); "
                f"the limit is {MAX_ENV_STEPS:.0e}: lower collect.rounds or episodes_per_round"
            )
    check_evaluation(cfg, spec)
    check_work(cfg, spec, d_o_rows)
    check_memory(estimate_bytes(cfg, spec, d_o_rows))


def _episode_length(spec: Any) -> int:
    T = int(spec.max_episode_steps)
    if T > MAX_STEPS:
        raise ConfigError(
            f"episode length {T} (collect.max_episode_steps or the environment's limit) "
            f"exceeds the limit of {MAX_STEPS} steps"
        )
    return T


def check_evaluation(cfg: Any, spec: Any) -> None:
    """Refuse an evaluation (``cfg.evaluation``) that plans more than MAX_ENV_STEPS steps."""
    e, T = cfg.evaluation, _episode_length(spec)
    steps = e.episodes * len(e.modes) * T
    if steps > MAX_ENV_STEPS:
        raise ConfigError(
            f"the evaluation plans {steps:.3g} environment steps (evaluation.episodes="
            f"{e.episodes} x {len(e.modes)} modes x {T} steps per episode); the limit is "
            f"{MAX_ENV_STEPS:.0e}: lower evaluation.episodes (--episodes)"
        )


def check_memory(parts: dict[str, int], what: str = "this run") -> None:
    """Refuse where the largest part of ``parts`` exceeds ``MEMORY_SHARE`` of the memory bound."""
    bound = int(memory_bound() * MEMORY_SHARE)
    stage, need = max(parts.items(), key=lambda kv: kv[1])
    if need > bound:
        raise ConfigError(
            f"{what} would need about {fmt_bytes(need)} of memory in {stage} (estimate), "
            f"more than the bound of {fmt_bytes(bound)} ({MEMORY_SHARE:.0%} of this machine's "
            f"memory): lower the sizes of {stage} (rounds, episodes, hidden widths, "
            "population, eta)"
        )


def array_bound() -> int:
    """The most bytes of arrays one load may hold: a share of :func:`memory_bound`."""
    return int(memory_bound() * MEMORY_SHARE)


def check_array_bytes(nbytes: int, where: str) -> None:
    """Refuse to load ``nbytes`` of arrays where they would not fit the memory bound."""
    bound = array_bound()
    if nbytes > bound:
        raise ArtifactError(
            f"{where} would need {fmt_bytes(nbytes)} of memory to load, more than the bound "
            f"of {fmt_bytes(bound)}"
        )
