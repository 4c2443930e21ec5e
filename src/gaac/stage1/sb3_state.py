"""The complete state of an SB3 off-policy run, captured and restored exactly.

Used by :mod:`gaac.stage1.sb3_resume` (see there for what a checkpoint holds).  A
:class:`State` is named arrays (saved as safetensors) plus JSON values (saved as the same
file's metadata); nothing is unpickled, and a restore only sets attributes that already exist,
to values of the kind that was saved.
"""

from __future__ import annotations

import json
import random
from collections import deque
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from gaac.errors import ArtifactError
from gaac.io.artifacts import atomic_write, read_arrays

_PLAIN = (bool, int, float, str, type(None))


def _plain(value: Any) -> bool:
    """JSON round-trips it unchanged (no tuples: they would come back as lists)."""
    if isinstance(value, _PLAIN) and not isinstance(value, np.generic):
        return not (isinstance(value, float) and not np.isfinite(value))
    if isinstance(value, list):
        return all(_plain(v) for v in value)
    if isinstance(value, dict):
        return all(isinstance(k, str) and _plain(v) for k, v in value.items())
    return False


def _same_kind(now: Any, saved: Any) -> bool:
    """A restore may replace a value only by one of its kind (None stands for any)."""
    if now is None or saved is None or type(now) is type(saved):
        return True
    return isinstance(now, (int, float)) and isinstance(saved, (int, float))


class State:
    """Arrays (for safetensors) and JSON values under dotted names."""

    def __init__(self, arrays: dict[str, np.ndarray] | None = None, meta: dict | None = None):
        self.arrays = arrays if arrays is not None else {}
        self.meta = meta if meta is not None else {}

    # --- generic objects: their plain attributes, arrays, tensors and random generators ---
    def capture(self, prefix: str, obj: Any, skip: tuple[str, ...] = ()) -> None:
        fields: dict[str, Any] = {}
        for name, value in vars(obj).items():
            if name in skip:
                continue
            key = f"{prefix}.{name}"
            if isinstance(value, np.random.Generator):
                fields[name] = {"generator": value.bit_generator.state}
            elif isinstance(value, np.ndarray) and value.dtype != object:
                self.arrays[key] = np.ascontiguousarray(value)
                fields[name] = {"array": key}
            elif isinstance(value, torch.Tensor):
                self.arrays[key] = value.detach().cpu().numpy().copy()
                fields[name] = {"tensor": key}
            elif isinstance(value, gym.spaces.Space):
                rng = getattr(value, "_np_random", None)
                if isinstance(rng, np.random.Generator):
                    fields[name] = {"space_rng": rng.bit_generator.state}
            elif _plain(value):
                fields[name] = {"value": value}
        self.meta[prefix] = fields

    def restore(self, prefix: str, obj: Any) -> None:
        current = vars(obj)
        for name, field in self.meta.get(prefix, {}).items():
            if name not in current:  # set later by the object itself (a vec env's actions)
                continue
            now = current[name]
            if "generator" in field and isinstance(now, np.random.Generator):
                now.bit_generator.state = field["generator"]
            elif "space_rng" in field and isinstance(now, gym.spaces.Space):
                now.np_random.bit_generator.state = field["space_rng"]
            elif "array" in field:
                setattr(obj, name, self._array(field["array"], now))
            elif "tensor" in field:
                like = now.detach().cpu().numpy() if isinstance(now, torch.Tensor) else None
                setattr(obj, name, torch.as_tensor(self._array(field["tensor"], like)))
            elif "value" in field and _same_kind(now, field["value"]):
                setattr(obj, name, field["value"])

    def _array(self, key: str, like: Any) -> np.ndarray:
        if key not in self.arrays:
            raise ArtifactError(f"checkpoint lacks array {key!r}")
        arr = self.arrays[key]
        if isinstance(like, np.ndarray) and like.ndim == 0 and arr.shape == (1,):
            arr = arr.reshape(())  # a scalar (batch renorm's step count) reads back as [1]
        if isinstance(like, np.ndarray) and arr.shape != like.shape:  # dtypes may change
            raise ArtifactError(
                f"checkpoint array {key!r} has shape {list(arr.shape)}, expected {list(like.shape)}"
            )
        return arr.copy()


def _env_layers(env: gym.Env) -> list[Any]:
    layers = [env]
    while isinstance(layers[-1], gym.Wrapper):
        layers.append(layers[-1].env)
    return layers


def vec_layers(venv: Any) -> list[Any]:
    layers = [venv]
    while hasattr(layers[-1], "venv"):
        layers.append(layers[-1].venv)
    return layers


def _mujoco_data(env: Any):
    data = getattr(env, "data", None)
    if type(data).__name__ == "MjData":
        import mujoco

        return mujoco, env.model, data
    return None


def _optimisers(model: Any) -> dict[str, torch.optim.Optimizer]:
    opts = {"actor": model.actor.optimizer, "critic": model.critic.optimizer}
    if getattr(model, "ent_coef_optimizer", None) is not None:
        opts["ent_coef"] = model.ent_coef_optimizer
    return opts


_ALGO_FIELDS = (
    "num_timesteps",
    "_n_updates",
    "_episode_num",
    "_current_progress_remaining",
    "_last_obs",
    "_last_episode_starts",
    "_last_original_obs",
)
_BUFFER_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def capture(model: Any, extra: dict[str, Any]) -> State:
    """Everything the next step of ``model.learn`` depends on (see the module docstring)."""
    st = State(meta={"extra": extra})
    for k, v in model.policy.state_dict().items():
        st.arrays[f"policy.{k}"] = v.detach().cpu().numpy().copy()
    if getattr(model, "log_ent_coef", None) is not None:
        st.arrays["log_ent_coef"] = model.log_ent_coef.detach().cpu().numpy().copy()
    st.meta["optimisers"] = _optimiser_states(model, st)
    algo = {}
    for name in _ALGO_FIELDS:
        value = getattr(model, name)
        if isinstance(value, np.ndarray):
            st.arrays[f"algo.{name}"] = np.ascontiguousarray(value)
            algo[name] = {"array": f"algo.{name}"}
        else:
            algo[name] = {"value": value}
    st.meta["algo"] = algo
    st.meta["ep_info_buffer"] = [dict(e) for e in (model.ep_info_buffer or [])]
    st.meta["ep_success_buffer"] = [bool(e) for e in (model.ep_success_buffer or [])]
    st.meta["buffer"] = _buffer_arrays(model, st)
    if model.action_noise is not None:
        st.capture("noise", model.action_noise)
    dist = getattr(model.actor, "action_dist", None)
    if getattr(model, "use_sde", False) and dist is not None:
        st.capture("sde", dist, skip=("weights_dist",))
    torch_rng = torch.get_rng_state().numpy().copy()
    st.arrays["rng.torch"] = torch_rng
    _, keys, pos, has_gauss, gauss = np.random.get_state()
    st.arrays["rng.numpy"] = keys
    st.meta["rng"] = {"numpy": [int(pos), int(has_gauss), float(gauss)], "python": _py_state()}
    st.capture("action_space", model, skip=tuple(set(vars(model)) - {"action_space"}))
    _capture_envs(model, st)
    return st


def _py_state() -> list:
    version, internal, gauss = random.getstate()
    return [version, list(internal), gauss]


def _base_envs(model: Any) -> list[gym.Env]:
    return vec_layers(model.env)[-1].envs


def restore(model: Any, st: State) -> None:
    """Put ``model`` (freshly built with the same arguments) into the captured state."""
    sd = model.policy.state_dict()
    missing = [k for k in sd if f"policy.{k}" not in st.arrays]
    if missing:
        raise ArtifactError(f"checkpoint lacks policy weights {missing[:3]}")
    model.policy.load_state_dict(
        {
            k: torch.as_tensor(st._array(f"policy.{k}", v.detach().cpu().numpy()))
            for k, v in sd.items()
        }
    )
    if getattr(model, "log_ent_coef", None) is not None:
        with torch.no_grad():
            model.log_ent_coef.copy_(
                torch.as_tensor(
                    st._array("log_ent_coef", model.log_ent_coef.detach().cpu().numpy())
                )
            )
    _load_optimisers(model, st)
    for name, field in st.meta["algo"].items():
        if name not in _ALGO_FIELDS:
            raise ArtifactError(f"checkpoint names unknown algorithm field {name!r}")
        setattr(
            model, name, st.arrays[field["array"]].copy() if "array" in field else field["value"]
        )
    model.ep_info_buffer = deque(st.meta["ep_info_buffer"], maxlen=model._stats_window_size)
    model.ep_success_buffer = deque(st.meta["ep_success_buffer"], maxlen=model._stats_window_size)
    _load_buffer(model, st)
    if model.action_noise is not None and "noise" in st.meta:
        st.restore("noise", model.action_noise)  # after learn's own reset of it
    if "sde" in st.meta:
        st.restore("sde", model.actor.action_dist)
    torch.set_rng_state(torch.as_tensor(st._array("rng.torch", torch.get_rng_state().numpy())))
    pos, has_gauss, gauss = st.meta["rng"]["numpy"]
    np.random.set_state(
        ("MT19937", st._array("rng.numpy", np.random.get_state()[1]), pos, has_gauss, gauss)
    )
    version, internal, gauss_next = st.meta["rng"]["python"]
    random.setstate((version, tuple(internal), gauss_next))
    st.restore("action_space", model)
    _restore_envs(model, st)


def _optimiser_states(model: Any, st: State) -> dict:
    """Every optimiser's state: its tensors into ``st``'s arrays, the rest as JSON."""
    opt_meta = {}
    for name, opt in _optimisers(model).items():
        sd = opt.state_dict()
        state = {}
        for idx, slots in sd["state"].items():
            state[str(idx)] = {}
            for slot, value in slots.items():
                if isinstance(value, torch.Tensor):
                    key = f"opt.{name}.{idx}.{slot}"
                    st.arrays[key] = value.detach().cpu().numpy().copy()
                    state[str(idx)][slot] = {"tensor": key}
                else:
                    state[str(idx)][slot] = {"value": value}
        groups = [
            {k: list(v) if isinstance(v, tuple) else v for k, v in g.items()}
            for g in sd["param_groups"]
        ]
        opt_meta[name] = {"state": state, "param_groups": groups}
    return opt_meta


def _load_optimisers(model: Any, st: State) -> None:
    """:func:`_optimiser_states`' states back into ``model``'s optimisers."""
    for name, opt in _optimisers(model).items():
        saved = st.meta["optimisers"][name]
        state = {}
        for idx, slots in saved["state"].items():
            state[int(idx)] = {
                slot: torch.as_tensor(st.arrays[f["tensor"]].copy())
                if "tensor" in f
                else f["value"]
                for slot, f in slots.items()
            }
        groups = [
            {k: tuple(v) if k == "betas" else v for k, v in g.items()}
            for g in saved["param_groups"]
        ]
        opt.load_state_dict({"state": state, "param_groups": groups})


def _buffer_arrays(model: Any, st: State) -> dict:
    """The replay buffer's filled rows into ``st``'s arrays; its position as JSON."""
    rb = model.replay_buffer
    n = rb.buffer_size if rb.full else rb.pos
    for name in _BUFFER_FIELDS:
        arr = getattr(rb, name, None)
        if isinstance(arr, np.ndarray):
            st.arrays[f"buffer.{name}"] = np.ascontiguousarray(arr[:n])
    return {"pos": rb.pos, "full": rb.full, "n": n}


def _load_buffer(model: Any, st: State) -> None:
    """:func:`_buffer_arrays`' rows and position back into ``model``'s replay buffer."""
    rb, meta = model.replay_buffer, st.meta["buffer"]
    n = int(meta["n"])
    for name in _BUFFER_FIELDS:
        arr = getattr(rb, name, None)
        if isinstance(arr, np.ndarray):
            arr[:n] = st._array(f"buffer.{name}", arr[:n])
    rb.pos, rb.full = int(meta["pos"]), bool(meta["full"])


def _capture_envs(model: Any, st: State) -> None:
    """The vector env's layers (VecNormalize's statistics) and every base env's wrappers and
    MuJoCo integration state."""
    for i, layer in enumerate(vec_layers(model.env)):
        st.capture(f"vec{i}", layer, skip=("envs", "venv", "buf_obs", "buf_infos"))
        for stat in ("obs_rms", "ret_rms"):
            if hasattr(layer, stat) and hasattr(getattr(layer, stat), "mean"):
                st.capture(f"vec{i}.{stat}", getattr(layer, stat))
    for e, env in enumerate(_base_envs(model)):
        for j, layer in enumerate(_env_layers(env)):
            st.capture(f"env{e}.{j}", layer, skip=("env",))
        mj = _mujoco_data(env.unwrapped)
        if mj is not None:
            mujoco, m, d = mj
            spec = mujoco.mjtState.mjSTATE_INTEGRATION
            arr = np.empty(mujoco.mj_stateSize(m, spec), dtype=np.float64)
            mujoco.mj_getState(m, d, arr, spec)
            st.arrays[f"env{e}.mujoco"] = arr


def _restore_envs(model: Any, st: State) -> None:
    """:func:`_capture_envs`' layers and MuJoCo states back into ``model``'s envs."""
    for i, layer in enumerate(vec_layers(model.env)):
        st.restore(f"vec{i}", layer)
        for stat in ("obs_rms", "ret_rms"):
            if f"vec{i}.{stat}" in st.meta:
                st.restore(f"vec{i}.{stat}", getattr(layer, stat))
    for e, env in enumerate(_base_envs(model)):
        for j, layer in enumerate(_env_layers(env)):
            st.restore(f"env{e}.{j}", layer)
        mj = _mujoco_data(env.unwrapped)
        if mj is not None:
            mujoco, m, d = mj
            spec = mujoco.mjtState.mjSTATE_INTEGRATION
            like = np.empty(mujoco.mj_stateSize(m, spec), dtype=np.float64)
            mujoco.mj_setState(m, d, st._array(f"env{e}.mujoco", like), spec)
            mujoco.mj_forward(m, d)


def save(path: Path, st: State) -> None:
    from safetensors.numpy import save_file

    arrays = {k: np.ascontiguousarray(v) for k, v in st.arrays.items()}
    text = json.dumps(st.meta)
    atomic_write(path, lambda tmp: save_file(arrays, str(tmp), metadata={"state": text}))


def load(path: Path) -> State:
    arrays, meta = read_arrays(path, "checkpoint")  # read as every file gaac reads
    try:
        return State(arrays, json.loads(meta["state"]))
    except (KeyError, ValueError) as exc:
        raise ArtifactError(f"checkpoint {str(path)!r} cannot be read: {exc}") from exc
