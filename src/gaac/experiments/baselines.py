"""Baselines from stable-baselines3 (SAC, TD3, PPO) and sb3-contrib (TRPO, CrossQ, TQC; and ARS), paper Table II.

Never re-implemented: the SB3 adapter (:mod:`gaac.stage1.sb3`) builds the library's own classes
with either the library defaults (the paper's setting) or the RL Baselines3 Zoo's tuned values
(:mod:`gaac.stage1.zoo`); here we train them (resumably, :mod:`gaac.stage1.sb3_resume`), and the
grid evaluates the frozen policy with the same seeded episodes as GAAC
(:func:`gaac.evaluate.evaluate`).

Budget accounting: the off-policy learners with their defaults (train_freq 1) take exactly the budget's
env steps.  Settings that collect in chunks -- PPO/TRPO rollouts of ``n_steps * n_envs``, the
zoo's SAC ``train_freq: 32`` -- finish the chunk that crosses the budget, so they may use up
to one chunk more (never fewer; the choice that favours the baseline); the table reports the
steps each really used.  A budget smaller than one rollout shrinks ``n_steps`` to fit it.
ARS checks its budget between iterations (2 * n_delta episodes), so it too finishes the
iteration that crosses it.
"""

from __future__ import annotations

import time
from pathlib import Path

from gaac.envs import EnvSpec
from gaac.stage1 import sb3_resume
from gaac.stage1.sb3 import EpisodeLog, StopTraining, build

CHECKPOINT_EVERY = sb3_resume.CHECKPOINT_EVERY


def train(
    spec: EnvSpec,
    algo: str,
    hp: str,
    seed: int,
    steps: int,
    stop_after_episodes: int | None = None,
    checkpoint: Path | None = None,
    checkpoint_every: int | None = None,
    handoff: Path | None = None,
    warm_start: Path | None = None,
):
    """Train for ``steps`` env steps (or until ``stop_after_episodes`` episodes ended).

    With ``checkpoint`` (a file path), the off-policy learners save an exact checkpoint there every
    ``checkpoint_every`` env steps (default :data:`CHECKPOINT_EVERY`) and a later call with the
    same arguments continues from it, bit for bit (:mod:`gaac.stage1.sb3_resume`); the
    file is removed when training ends.  ``seconds`` then counts the training time of every
    sitting.

    ``handoff`` (off-policy learners, with ``checkpoint``): also save the state of the last rollout there,
    so that a longer run of the same algorithm, settings and seed can start from it
    (``warm_start``) instead of retaking these steps: the paper protocol's learning curve
    continues the budget protocol's run (same rollouts, same gradient steps -- the paper run
    would take exactly them), which saves it GAAC's budget of env steps.  A ``warm_start``
    that does not fit (other arguments, or it already holds ``stop_after_episodes`` episodes,
    so this run would have stopped inside it) is ignored and the run starts from step 0.
    """
    from stable_baselines3.common.callbacks import CallbackList

    model, vecnorm = build(spec, algo, hp, seed, steps)
    log = EpisodeLog(stop_after_episodes)
    callbacks, ck, prior, left = [log.callback], None, 0.0, steps
    clock = time.perf_counter()
    if checkpoint is not None and sb3_resume.supports(model):
        run = {"algo": algo, "hp": hp, "seed": seed, "steps": steps}
        files = (checkpoint, checkpoint_every or CHECKPOINT_EVERY, handoff, warm_start)
        ck, prior, left = _checkpointer(model, spec, run, stop_after_episodes, log, files)
        callbacks.append(ck.callback)
    try:
        model.learn(
            total_timesteps=left,
            callback=CallbackList(callbacks),
            progress_bar=False,
            reset_num_timesteps=ck is None or ck.resumed is None,
        )
    except StopTraining:  # ARS: its callback asked to stop (after stop_after_episodes)
        pass
    seconds = prior + time.perf_counter() - clock
    if ck is not None:
        ck.finish()
    if vecnorm is not None:
        vecnorm.training = False
    return model, vecnorm, log, seconds


def _checkpointer(model, spec: EnvSpec, run: dict, stop_after_episodes, log, files):
    """:func:`train`'s checkpointer, the seconds of earlier sittings and the env steps left;
    a resumed checkpoint's episode log restored into ``log``, a fitting ``warm_start`` adopted
    first.  ``run``: algo, hp, seed and steps; ``files``: (checkpoint, env steps between saves,
    handoff, warm_start)."""
    checkpoint, every, handoff, warm_start = files
    steps = run["steps"]
    prefix = {
        "env_id": spec.env_id,
        "max_episode_steps": spec.max_episode_steps,
        "algo": run["algo"],
        "hp": run["hp"],
        "seed": run["seed"],
        "versions": sb3_resume.versions(),
    }
    identity = {**prefix, "steps": steps, "stop_after_episodes": stop_after_episodes}
    # the shared prefix holds only where the length of the run changes nothing before
    # its end: constant learning rates (a schedule reads the progress through the run)
    constant_lr = not callable(model.learning_rate)
    if warm_start is not None and constant_lr:
        sb3_resume.adopt(
            warm_start,
            prefix,
            checkpoint,
            identity,
            lambda st: (
                int(st.meta["algo"]["num_timesteps"]["value"]) < steps
                and len(st.meta["extra"]["returns"]) < (stop_after_episodes or 1 << 62)
            ),
        )
    to = (handoff, prefix) if handoff is not None and constant_lr else None
    ck = sb3_resume.Checkpointer(
        model,
        checkpoint,
        identity,
        every,
        steps,
        lambda: {"returns": log.returns, "lengths": log.lengths},
        to,
    )
    if ck.resumed is not None:
        saved = ck.resumed.meta["extra"]
        log.returns, log.lengths = list(saved["returns"]), list(saved["lengths"])
    return ck, ck.earlier, ck.prepare(model)
