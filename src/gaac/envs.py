"""Environments: make and validate them, the state scaler, the success test, seeds.

SPEC "Stage 1": states are standardised by a scaler fitted once per run on a seeded
random-action rollout; its steps count in the sample budget.
"""

from __future__ import annotations

import contextlib
import copy
import difflib
import importlib
import json
import math
import os
import re
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from gaac import streams
from gaac.errors import ConfigError, EnvironmentFault, GaacError
from gaac.observations import ObsKind, flat_env, observation_kind


@dataclass(frozen=True)
class EnvSpec:
    """What the pipeline needs to know about an environment."""

    env_id: str
    obs_dim: int
    act_dim: int
    act_low: np.ndarray
    act_high: np.ndarray
    max_episode_steps: int
    has_success: bool
    """True where 'terminated' means the task was solved (MountainCar: goal reached)."""
    obs_low: np.ndarray | None = None
    """The observation box (inf where unbounded)."""
    obs_high: np.ndarray | None = None
    goal_return: float | None = None
    """The return at or above which an episode reached the goal (None: the task has none)."""
    env_kwargs: str = "{}"
    """The keyword arguments of gym.make (a JSON object)."""
    observation: ObsKind = "box"
    """How the observation is made flat (:mod:`gaac.observations`)."""

    def kwargs(self) -> dict[str, Any]:
        """The keyword arguments of gym.make, as a dict."""
        return json.loads(self.env_kwargs)

    def make(self, **extra: Any) -> gym.Env:
        """A new env of this spec (its time limit and kwargs), e.g. ``make(render_mode=...)``."""
        return make_env(self.env_id, self.max_episode_steps, self.kwargs(), **extra)


@dataclass(frozen=True)
class TaskFacts:
    """What gaac knows of a task beyond its spaces (:data:`TASKS`)."""

    success_on_termination: bool = False
    """'terminated' means the task was solved."""
    goal_return: float | None = None
    """Every episode that reaches the goal earns at least this, every other one less."""


TASKS = {
    # the goal pays 100, the energy spent at most 99.9 of it; an episode without it earns <= 0
    "MountainCarContinuous": TaskFacts(success_on_termination=True, goal_return=0.0),
}
"""Environment family (id without version) -> its facts; any other task: TaskFacts()."""


def _family(env_id: str) -> str:
    return env_id.split(":")[-1].split("/")[-1].split("-v")[0]


IN_PROCESS = "in-process/"
"""Id prefix of an env that :func:`register` made from a Python object of this process."""
IMPORTED = "import/"
"""Id prefix under which a 'module:factory' env is registered once its module is imported."""
_IN_PROCESS: dict[str, str] = {}
"""In-process id -> what it was made from (for messages)."""


def _short(exc: BaseException) -> str:
    """The exception in a few words: its type and text, or (a bare ``assert`` in the env's
    code says nothing) its type and where the env's code raised it."""
    text = " ".join(str(exc).split())
    if text:
        return f"{type(exc).__name__}: {text[:200]}"
    frames = traceback.extract_tb(exc.__traceback__)
    if not frames:
        return type(exc).__name__
    last = frames[-1]
    return f"{type(exc).__name__} at {Path(last.filename).name}:{last.lineno} in {last.name}()"


def resolve(env_id: str) -> str:
    """The registered Gymnasium id that ``env_id`` names.

    'module.path:EnvId-vN' imports the module (which registers the id), as ``gym.make`` does;
    'module.path:factory' imports it and registers the callable ``factory`` (a function or a
    class returning the env) under ``import/module.path.factory``.  Unknown ids are refused.
    """
    if ":" not in env_id:
        if env_id not in gym.registry:
            _unknown(env_id)
        return env_id
    module_name, name = env_id.split(":", 1)
    try:
        module = _import(module_name)
    except (Exception, SystemExit) as exc:  # the user's module may raise anything as it loads
        hint = ""
        if isinstance(exc, ModuleNotFoundError):
            hint = "; install its package, run gaac from the folder holding it, or set PYTHONPATH"
        raise ConfigError(
            f"environment {env_id!r}: module {module_name!r} cannot be imported "
            f"({_short(exc)}){hint}"
        ) from None
    if name in gym.registry:
        return name
    target = _attribute(module, name)
    if not callable(target):
        raise ConfigError(
            f"environment {env_id!r}: module {module_name!r} registers no environment {name!r} and "
            f"has no function or class {name!r} that makes one"
        )
    registered = f"{IMPORTED}{module_name}.{name}"
    if registered not in gym.registry:
        gym.register(id=registered, entry_point=target)
    return registered


def _import(module_name: str) -> Any:
    """Import ``module_name`` from the installed packages, else from the current folder (as
    ``python -m`` would: a user's own package beside the run)."""
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        top = module_name.split(".")[0]
        if exc.name != top or not (Path(top).is_dir() or Path(f"{top}.py").is_file()):
            raise
    sys.path.append(os.getcwd())
    try:
        return importlib.import_module(module_name)
    finally:
        sys.path.remove(os.getcwd())


def _unknown(env_id: str) -> None:
    if env_id.startswith(IN_PROCESS):
        raise ConfigError(
            f"environment {env_id!r} was made from a Python object of the process that trained "
            "this run; only that process can make it again (gaac.load(run).evaluate() there). "
            "Train with an id or an importable 'module:factory' for a folder usable anywhere"
        )
    close = difflib.get_close_matches(env_id, list(gym.registry), n=3)
    hint = f"; did you mean {', '.join(map(repr, close))}?" if close else ""
    raise ConfigError(
        f"unknown environment id {env_id!r}{hint} (accepted: a registered Gymnasium id with a "
        "continuous Box action space, 'module.path:EnvId-vN' or 'module.path:factory')"
    )


def register(env: Any) -> str:
    """The ``env_id`` of what a user brought to :func:`gaac.fit`: an id as it is; a factory
    importable as 'module:name' by that name (any process can make it); any other factory (a
    lambda, a function of ``__main__``) or an env instance under an in-process id (this process
    only; an instance is deep-copied for every env gaac makes, never stepped itself)."""
    if isinstance(env, str):
        return env
    if isinstance(env, gym.Env):
        spec = env.spec
        if spec is not None and spec.id in gym.registry and not spec.additional_wrappers:
            known = gym.registry[spec.id]  # made by gym.make(id) alone: the id makes it again
            if isinstance(known.entry_point, str) and (spec.kwargs, spec.max_episode_steps) == (
                known.kwargs,
                known.max_episode_steps,
            ):
                return spec.id
        instance = env
        made_from = f"an instance of {type(env.unwrapped).__name__}"

        def factory(**kwargs: Any) -> gym.Env:
            if kwargs:
                raise ConfigError("an env instance takes no env_kwargs; pass a factory instead")
            return copy.deepcopy(instance)

        name = type(env.unwrapped).__name__
    elif callable(env):
        module, qual = getattr(env, "__module__", None), getattr(env, "__qualname__", "")
        if module and module != "__main__" and "<" not in qual:
            with contextlib.suppress(ConfigError):
                if resolve(f"{module}:{qual}") and _attribute(_import(module), qual) is env:
                    return f"{module}:{qual}"
        factory, name, made_from = env, qual or "factory", f"the factory {qual or env!r}"
    else:
        raise ConfigError(
            f"an environment is an id, a gymnasium.Env or a function returning one; got "
            f"{type(env).__name__}"
        )
    safe = re.sub(r"[^\w.-]", "_", name)[:60] or "env"
    env_id = f"{IN_PROCESS}{safe}-v{len(_IN_PROCESS)}"
    gym.register(id=env_id, entry_point=factory)
    _IN_PROCESS[env_id] = made_from
    return env_id


def _attribute(module: Any, qual: str) -> Any:
    """``module.a.b`` for ``qual`` 'a.b' (None where a part is missing)."""
    target = module
    for part in qual.split("."):
        target = getattr(target, part, None)
    return target


def made_in_process(env_id: str) -> str | None:
    """What an in-process env was made from ('an instance of Foo'); None where any process
    can make ``env_id`` again."""
    if not env_id.startswith(IN_PROCESS):
        return None
    return _IN_PROCESS.get(env_id, "a Python object of another process")


def raw_observation_space(spec: EnvSpec) -> gym.Space:
    """The observation space of ``spec``'s env before it is made flat."""
    env = gym.make(resolve(spec.env_id), disable_env_checker=True, **spec.kwargs())
    try:
        return env.observation_space
    finally:
        env.close()


def make_env(
    env_id: str,
    max_episode_steps: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    **extra: Any,
) -> gym.Env:
    """``gym.make`` of ``env_id`` (see :func:`resolve`) with our time-limit override, the user's
    keyword arguments, no passive checker, and a structured observation made flat
    (:mod:`gaac.observations`)."""
    kwargs = {**(env_kwargs or {}), **extra}
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = max_episode_steps
    env = gym.make(resolve(env_id), disable_env_checker=True, **kwargs)
    return Checked(flat_env(env, observation_kind(env.observation_space, env_id)), env_id)


class Checked(gym.Wrapper):
    """Every env gaac makes: an exception of the env's own code becomes an
    :class:`EnvironmentFault` saying so (with its message and the step), and so does a
    non-finite reward -- never a NaN result, never "a bug in gaac"."""

    def __init__(self, env: gym.Env, env_id: str):
        super().__init__(env)
        self.env_id, self.t = env_id, 0

    def _fault(self, what: str) -> EnvironmentFault:
        return EnvironmentFault(f"the environment {self.env_id!r} {what}"[:400])

    def reset(self, **kwargs: Any):
        self.t = 0
        try:
            return self.env.reset(**kwargs)
        except GaacError:
            raise
        except Exception as exc:
            raise self._fault(f"raised {_short(exc)} in reset()") from exc

    def step(self, action: Any):
        self.t += 1
        try:
            obs, reward, terminated, truncated, info = self.env.step(action)
        except GaacError:
            raise
        except Exception as exc:
            raise self._fault(f"raised {_short(exc)} at step {self.t} of an episode") from exc
        try:
            finite = math.isfinite(reward)  # per step: the cheap scalar test
        except TypeError:
            finite = False
        if not finite:
            raise self._fault(
                f"returned reward {reward!r} at step {self.t} of an episode; gaac needs a "
                "finite reward at every step"
            )
        return obs, reward, terminated, truncated, info


def _time_limit(env: gym.Env) -> int | None:
    """The episode limit of ``env``: its spec's, else a TimeLimit wrapper's inside it."""
    if env.spec is not None and env.spec.max_episode_steps is not None:
        return int(env.spec.max_episode_steps)
    while isinstance(env, gym.Wrapper):
        if isinstance(env, gym.wrappers.TimeLimit):
            return int(env._max_episode_steps)
        env = env.env
    return None


def env_spec(cfg: Any) -> EnvSpec:
    """:func:`check_env_id` of a run config: its env, time limit and env kwargs."""
    return check_env_id(cfg.env_id, cfg.collect.max_episode_steps, cfg.env_kwargs)


def check_env_id(
    env_id: str, max_episode_steps: int | None = None, env_kwargs: str = "{}"
) -> EnvSpec:
    """Validate ``env_id`` before any work: it must exist, with Box actions and an observation
    space that is a flat Box or has a flat form (:mod:`gaac.observations`)."""
    registered = resolve(env_id)
    kwargs = json.loads(env_kwargs)
    shown = f" with env_kwargs {env_kwargs}" if kwargs else ""
    try:
        raw = gym.make(registered, disable_env_checker=True, **kwargs)
    except ConfigError:
        raise
    except Exception as exc:  # a missing dependency, a wrong keyword argument, the env's bug
        raise ConfigError(
            f"environment {env_id!r} cannot be created{shown}: {_short(exc)}"
        ) from None
    try:
        kind = observation_kind(raw.observation_space, env_id)
        env = flat_env(raw, kind)
        act, obs = env.action_space, env.observation_space
        if not isinstance(act, gym.spaces.Box):
            raise ConfigError(
                f"environment {env_id!r} has a {type(act).__name__} action space; GAAC's "
                "Gaussian policy needs a continuous Box action space"
            )
        if not (np.all(np.isfinite(act.low)) and np.all(np.isfinite(act.high))):
            raise ConfigError(f"environment {env_id!r} has an unbounded action box {act}")
        limit = max_episode_steps or _time_limit(raw)
        if limit is None:
            raise ConfigError(
                f"environment {env_id!r} has no time limit; set collect.max_episode_steps"
            )
        facts = TASKS.get(_family(env_id), TaskFacts())
        return EnvSpec(
            env_id=env_id,
            obs_dim=int(obs.shape[0]),
            act_dim=int(np.prod(act.shape)),
            act_low=act.low.astype(np.float32).reshape(-1),
            act_high=act.high.astype(np.float32).reshape(-1),
            max_episode_steps=int(limit),
            has_success=facts.success_on_termination,
            obs_low=obs.low.astype(np.float32).reshape(-1),
            obs_high=obs.high.astype(np.float32).reshape(-1),
            goal_return=facts.goal_return,
            env_kwargs=env_kwargs,
            observation=kind,
        )
    finally:
        raw.close()


@dataclass(frozen=True)
class StateScaler:
    """Standardises states: (s - mean) / std."""

    mean: np.ndarray
    std: np.ndarray

    def __call__(self, states: np.ndarray) -> np.ndarray:
        return ((states - self.mean) / self.std).astype(np.float32)

    @staticmethod
    def identity(obs_dim: int) -> StateScaler:
        return StateScaler(np.zeros(obs_dim, np.float32), np.ones(obs_dim, np.float32))


def fit_scaler(spec: EnvSpec, steps: int, seed: int) -> tuple[StateScaler, int]:
    """Fit the scaler on a seeded random-action rollout; return it and the env steps used."""
    if steps < 1:
        raise ConfigError(
            f"collect.scaler_steps={steps}: this stage needs a scaler rollout of at least one "
            "step (0, the scaler of stage 1's states, is for a learner collector's runs)"
        )
    env = spec.make()
    rng = streams.SCALER_ACTIONS.numpy(seed)
    states = []
    obs, _ = env.reset(seed=streams.SCALER_RESET.seed(seed))
    env.action_space.seed(streams.SCALER_SPACE.seed(seed))
    for _ in range(steps):
        states.append(obs)
        action = rng.uniform(spec.act_low, spec.act_high).astype(np.float32)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset(seed=int(rng.integers(2**31)))
    env.close()
    return scaler_of(np.asarray(states)), steps


def scaler_of(states: np.ndarray) -> StateScaler:
    """The scaler of a set of states [N, S]: their mean and std (a constant feature's std 1)."""
    data = np.asarray(states, dtype=np.float64)
    std = data.std(axis=0)
    std = np.where(std < 1e-6, 1.0, std)  # a constant feature stays unscaled, never divided by 0
    return StateScaler(data.mean(axis=0).astype(np.float32), std.astype(np.float32))
