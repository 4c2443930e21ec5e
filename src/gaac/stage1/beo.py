"""Best episode only (paper Sec. III-A, SPEC "Stage 1"): D_o -> D_1.

In each round keep the episode with the highest total reward
``e_m = argmax_{e in round m} r^e``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gaac.dataset import Transitions


@dataclass(frozen=True)
class BestEpisodes:
    """The BEO selection: a row mask over D_o and the chosen episode of each round."""

    mask: np.ndarray
    """[len(D_o)] True for the rows of D_1."""
    rounds: np.ndarray
    """[K] round index of each kept episode."""
    episodes: np.ndarray
    """[K] episode index (within its round) of each kept episode."""
    returns: np.ndarray
    """[K] total reward of each kept episode."""
    successes: np.ndarray
    """[K] whether each kept episode was successful (terminated; MountainCar: goal reached)."""


def best_episode_only(data: Transitions) -> BestEpisodes:
    """Select the highest-return episode of every round present in ``data`` (ties: the first)."""
    summaries = data.episodes()
    best: dict[int, tuple[float, int, bool]] = {}
    for s in summaries:  # one entry per episode, not per step
        if s.round not in best or s.ret > best[s.round][0]:
            best[s.round] = (s.ret, s.episode, s.terminated)
    rounds = np.array(sorted(best), np.int64)
    episodes = np.array([best[r][1] for r in rounds], np.int64)
    width = int(data.episode.max(initial=0)) + 1
    mask = np.isin(data.round * width + data.episode, rounds * width + episodes)
    return BestEpisodes(
        mask=mask,
        rounds=rounds,
        episodes=episodes,
        returns=np.array([best[r][0] for r in rounds]),
        successes=np.array([best[r][2] for r in rounds], bool),
    )


def select_episodes(data: Transitions, cfg) -> BestEpisodes:
    """D_o -> D_1 by ``cfg.mode`` (:class:`gaac.config.SelectConfig`); 'per-round' is the paper's BEO.

    'successful' keeps every episode that terminated (reached the goal) from any round, and
    only those; where no episode succeeded it falls back to BEO.  'top-k' keeps the k
    highest-return episodes across all rounds; 'top-k-successful' the k highest-return
    episodes that succeeded (all of them where fewer did; 'top-k' where none did: then D_1
    equals top-k's wherever top-k's episodes all succeeded); 'all' keeps D_o whole.
    """
    if cfg.mode == "per-round":
        return best_episode_only(data)
    summaries = data.episodes()
    if cfg.mode == "all":
        chosen = list(summaries)
    elif cfg.mode == "successful":
        chosen = [s for s in summaries if s.terminated]
        if not chosen:  # no episode succeeded: BEO is the best there is
            return best_episode_only(data)
    else:
        ranked = sorted(summaries, key=lambda s: -s.ret)
        if cfg.mode == "top-k-successful":
            ranked = [s for s in ranked if s.terminated] or ranked
        chosen = ranked[: cfg.top_k]
    chosen.sort(key=lambda s: (s.round, s.episode))
    rounds = np.array([s.round for s in chosen], np.int64)
    episodes = np.array([s.episode for s in chosen], np.int64)
    width = int(data.episode.max(initial=0)) + 1
    return BestEpisodes(
        mask=np.isin(data.round * width + data.episode, rounds * width + episodes),
        rounds=rounds,
        episodes=episodes,
        returns=np.array([s.ret for s in chosen]),
        successes=np.array([s.terminated for s in chosen], bool),
    )
