"""``report.html`` of one run folder: ``gaac run`` writes it, ``gaac report RUN_DIR`` rebuilds it.

One self-contained page (figures embedded as base64 PNG): stage 1's episode returns by round
with D_1 marked, the PFM's cross-validation curve, the GA's fitness per generation and the
share of D' it improved, the stage-3 loss, the evaluation returns per acting mode (and the
random policy's), a few evaluation episodes in the environment's own coordinates, and the
key numbers of ``summary.json``.  Everything is read from the run folder (artifacts checked
against the manifest, ``logs/*.csv`` read bounded; the figures: :mod:`report_figures`); only
the environment's picture is recomputed, by replaying the saved policy on the run's first
evaluation seeds.  A figure whose file is missing, or that cannot be drawn, becomes a one-line
note saying why.

Every number of the key-numbers table is a cell ``<td data-key="a/b/c">`` holding the value
of ``summary["a"]["b"]["c"]`` written by :func:`fmt` (``n/a`` for None, ``yes``/``no``
for booleans, integers whole, floats with six significant digits), so a reader (or a test)
can check each one against ``summary.json``.
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gaac.errors import ArtifactError
from gaac.experiments.report_figures import (
    REPLAYED_EPISODES,
    Omitted,
    env_figure,
    evaluation_figure,
    ga_figure,
    model_figure,
    pfm_figure,
    pyplot,
    stage1_figure,
    stage3_figure,
)
from gaac.io import artifacts
from gaac.io.sources import collector_name

REPORT = "report.html"
"""The report's file name (in the run folder, or in ``out``)."""


@dataclass(frozen=True)
class Figure:
    """One figure of the report: its PNG, or the one-line note that replaces it."""

    key: str
    title: str
    caption: str
    png: bytes | None = None


def is_run_folder(path: Path) -> bool:
    """True where ``path`` holds a finished run (``manifest.json`` and ``summary.json``)."""
    path = Path(path)
    return (path / "manifest.json").is_file() and (path / "summary.json").is_file()


def build_run_report(
    run_dir: Path, out: Path | None = None, note: str = "", replay: int = REPLAYED_EPISODES
) -> Path:
    """Write ``report.html`` of the finished run in ``run_dir`` into ``out`` (default
    ``run_dir``) and return its path; ``note`` is a paragraph under the title, ``replay``
    the evaluation episodes replayed for the environment's picture."""
    from gaac.io.runfolder import load_config

    run_dir = Path(run_dir)
    manifest, cfg = load_config(run_dir)
    if "evaluation" not in manifest.get("stages_done", []):
        raise ArtifactError(
            f"run folder {str(run_dir)!r} is not finished (no evaluation yet); continue it "
            f"with 'gaac run --resume {run_dir}'"
        )
    summary = artifacts.read_json(artifacts.verify(run_dir, "summary.json", manifest))
    if not isinstance(summary, dict):
        raise ArtifactError(f"{str(run_dir / 'summary.json')!r} is not a gaac run summary")
    by = collector_name(str(summary.get("collector", "ac")))
    drawers: list[tuple[str, str, Callable[[], tuple[Any, str]]]] = [
        (
            "stage1-returns",
            f"Stage 1 ({by}): episode returns by round",
            lambda: stage1_figure(run_dir),
        ),
    ]
    if summary.get("stage2_route") == "model":  # no PFM on this route
        drawers += [
            (
                "ga",
                "Stage 2: the GA over policies in the learned model",
                lambda: ga_figure(run_dir, summary),
            ),
            (
                "model-search",
                "Stage 2: the search's start and kept returns in the learned model",
                lambda: model_figure(summary),
            ),
        ]
    else:
        drawers += [
            ("pfm-cv", "Stage 2: the PFM's cross-validation curve", lambda: pfm_figure(run_dir)),
            ("ga", "Stage 2: the GA per generation", lambda: ga_figure(run_dir, summary)),
        ]
    drawers += [
        ("stage3-loss", "Stage 3: the policy's training loss", lambda: stage3_figure(run_dir)),
        ("evaluation-returns", "Evaluation returns", lambda: evaluation_figure(run_dir)),
        (
            "environment",
            "Evaluation episodes in the environment",
            lambda: env_figure(run_dir, replay),
        ),
    ]
    figures = [draw(key, title, make) for key, title, make in drawers]
    path = Path(out or run_dir) / REPORT
    artifacts.write_output_text(path, render(run_dir, manifest, summary, figures, note))
    return path


def draw(key: str, title: str, make: Callable[[], tuple[Any, str]]) -> Figure:
    """The figure ``make()`` draws (a matplotlib figure and its caption) as PNG; a note
    in its place where it cannot be drawn."""
    buf = io.BytesIO()
    try:
        fig, caption = make()
        try:
            fig.savefig(buf, format="png", dpi=100)
        finally:
            pyplot().close(fig)
    except Omitted as exc:
        return Figure(key, title, f"omitted: {exc}")
    except Exception as exc:  # noqa: BLE001 - a figure that fails is a note, never the report
        return Figure(key, title, f"omitted: it could not be drawn ({_error(exc)})")
    return Figure(key, title, caption, buf.getvalue())


# ---------------------------------------------------------------- the page


def fmt(value: Any) -> str:
    """A number of the key-numbers table, in the one format the page writes."""
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def _cell(summary: dict[str, Any], *path: str) -> str:
    value: Any = summary
    for key in path:
        value = value[key]
    return f'<td data-key="{html.escape("/".join(path))}">{html.escape(fmt(value))}</td>'


def _rows(rows: Iterable[tuple[str, str]]) -> str:
    return "".join(f"<tr><th>{html.escape(label)}</th>{cell}</tr>" for label, cell in rows)


EVAL_COLUMNS = ("episodes", "mean", "std", "min", "max", "failures", "mean_length")


def results_table(summary: dict[str, Any]) -> str:
    """The result per acting mode, the random policy's, and the collector's own policy's."""
    head = "".join(f"<th>{c.replace('_', ' ')}</th>" for c in ("acting mode", *EVAL_COLUMNS))
    body = []

    def row(label: str, *path: str) -> None:
        block: dict[str, Any] = summary
        for key in path:
            block = block[key]
        cells = "".join(_cell(summary, *path, c) for c in EVAL_COLUMNS if c in block)
        body.append(f"<tr><th>{html.escape(label)}</th>{cells}</tr>")

    primary = summary.get("primary_mode")
    for mode in summary.get("evaluation", {}):
        row(f"{mode}{' (the result)' if mode == primary else ''}", "evaluation", mode)
    if isinstance(summary.get("random_policy"), dict):
        row("random policy", "random_policy")
    for mode in summary.get("collector_evaluation") or {}:
        row(
            f"{summary.get('collector')} collector's own policy, {mode}",
            "collector_evaluation",
            mode,
        )
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def key_numbers(summary: dict[str, Any]) -> list[tuple[str, str]]:
    """(label, value cell) of every key number of the run besides the evaluation table."""
    s = summary
    rows = [
        ("seed", _cell(s, "seed")),
        ("stage-1 episodes", _cell(s, "episodes")),
        ("episodes selected (D_1)", _cell(s, "best_episodes")),
    ]
    if s.get("successful_best_episodes") is not None:
        rows.append(("selected episodes that succeeded", _cell(s, "successful_best_episodes")))
    rows += [("|D_o| (rows)", _cell(s, "d_o")), ("|D_1| (rows)", _cell(s, "d_1"))]
    rows += model_numbers(s) if s.get("stage2_route") == "model" else pfm_numbers(s)
    rows += [
        ("env steps in all", _cell(s, "env_steps")),
        ("env steps of the scaler rollout", _cell(s, "scaler_steps")),
        ("env steps of stage 1", _cell(s, "stage1_steps")),
    ]
    if s.get("budget_rule"):
        rows.append(("budget rule", _cell(s, "budget_rule")))
    if isinstance(s.get("versus_random"), dict):
        v = s["versus_random"]
        rows += [
            (
                f"{v.get('mode')} minus random policy (paired)",
                _cell(s, "versus_random", "difference"),
            ),
            ("its standard error", _cell(s, "versus_random", "difference_se")),
            (
                "learned (difference above two standard errors)",
                _cell(s, "versus_random", "learned"),
            ),
        ]
    for stage in s.get("seconds", {}):
        rows.append((f"seconds: {stage}", _cell(s, "seconds", stage)))
    for r in s.get("failed_rounds") or {}:
        rows.append((f"failed round {r}", _cell(s, "failed_rounds", r)))
    return rows


def pfm_numbers(s: dict[str, Any]) -> list[tuple[str, str]]:
    """The paper route's stage-2 numbers: the PFM's cross-validation, what the GA changed."""
    return [
        ("|D'| (rows the GA optimised)", _cell(s, "d_prime")),
        ("PFM cross-validated R2", _cell(s, "pfm_cv_r2")),
        ("PFM cross-validated MSE", _cell(s, "pfm_cv_mse")),
        ("PFM epochs", _cell(s, "pfm_epochs")),
        ("GA: rows improved", _cell(s, "ga_improved")),
        ("GA: share of D' improved", _cell(s, "ga_improved_share")),
        ("GA: generations per row (mean)", _cell(s, "ga_generations_mean")),
    ]


def model_numbers(s: dict[str, Any]) -> list[tuple[str, str]]:
    """The model route's stage-2 numbers: the model's held-out errors, the search's start and
    kept model returns, the GA runs kept, the guards and the real check."""
    rows = [
        ("model: one-step RMSE of the state (stds)", _cell(s, "model_one_step_error", "state")),
        ("model: one-step RMSE of the reward (stds)", _cell(s, "model_one_step_error", "reward")),
    ]
    for h in s.get("model_horizon_error") or {}:
        rows.append(
            (f"model: open-loop RMSE after {h[1:]} steps", _cell(s, "model_horizon_error", h))
        )
    rows += [
        ("search: start's model return (held-out starts)", _cell(s, "search_start_return")),
        ("search: kept policy's model return", _cell(s, "search_kept_return")),
        ("search: GA runs kept", _cell(s, "search_runs_kept")),
        ("search: GA runs", _cell(s, "search_runs")),
    ]
    m = s.get("model") or {}
    for guard in ("success_guard", "real_check"):
        for key, value in (m.get(guard) or {}).items():
            if isinstance(value, bool | int | float):
                rows.append((f"{guard.replace('_', ' ')}: {key}", _cell(s, "model", guard, key)))
    return rows


STYLE = (
    "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
    "table{border-collapse:collapse;margin:1em 0;font-size:0.9em}"
    "td,th{border:1px solid #999;padding:3px 6px;text-align:right}"
    "th{font-weight:normal;text-align:left}img{max-width:100%}"
    "p.omitted{color:#833}figcaption{font-size:0.9em}"
)


def render(
    run_dir: Path,
    manifest: dict[str, Any],
    summary: dict[str, Any],
    figures: list[Figure],
    note: str = "",
) -> str:
    """The HTML page of the report: nothing on it changes between rebuilds (no build date, no
    absolute path), so a rebuild of the same folder is identical."""
    e = html.escape
    title = (
        f"GAAC run: {summary.get('env_id')} ({summary.get('preset')}, seed {summary.get('seed')})"
    )
    about = (
        f"Run folder <code>{e(Path(run_dir).name)}</code>, created {e(str(manifest.get('created')))}"
        f", gaac {e(str(manifest.get('versions', {}).get('gaac')))}, git revision "
        f"<code>{e(str(manifest.get('git_revision')))}</code>; stage 1 by the "
        f"{e(str(summary.get('collector')))} collector. Rebuild this page with "
        f"<code>gaac report RUN_DIR</code>."
    )
    body = [f"<h1>{e(title)}</h1>", f"<p>{about}</p>"]
    if note:
        body.append(f"<p>{e(note)}</p>")
    body += [
        "<h2>Result</h2>",
        results_table(summary),
        "<h2>Key numbers</h2>",
        f"<table>{_rows(key_numbers(summary))}</table>",
        "<h2>Figures</h2>",
    ]
    for f in figures:
        if f.png is None:
            body.append(f'<p class="omitted" id="fig-{e(f.key)}">{e(f.title)}: {e(f.caption)}</p>')
            continue
        data = base64.b64encode(f.png).decode()
        body.append(
            f'<figure id="fig-{e(f.key)}"><h3>{e(f.title)}</h3>'
            f'<img alt="{e(f.key)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{e(f.caption)}</figcaption></figure>"
        )
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>{e(title)}</title>"
        f"<style>{STYLE}</style></head><body>{''.join(body)}</body></html>\n"
    )


def _error(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {str(exc)[:200]}"
