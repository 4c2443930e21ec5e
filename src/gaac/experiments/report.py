"""``gaac report DIR``: any folder of grid results -> one Markdown summary and one HTML page.

The HTML is self-contained (figures embedded as base64 PNG); the Markdown links the PNG files
written next to it.  Both are readable without running anything else.
"""

from __future__ import annotations

import base64
import html
from pathlib import Path
from typing import Any

from gaac.errors import ArtifactError
from gaac.experiments.ablate import ablation_table, episode_mix_table, sweep_table
from gaac.experiments.compare import comparison_table, learning_curves_figure
from gaac.experiments.figures import all_figures
from gaac.io.artifacts import read_json, write_output_text
from gaac.limits import array_bound, read_bounded


def load_results(folder: Path) -> dict[str, dict[str, Any]]:
    folder = Path(folder)
    if not folder.is_dir():
        raise ArtifactError(f"report folder {str(folder)!r} does not exist")
    results = {}
    for path in sorted(folder.rglob("result.json")):
        try:
            data = read_json(path)
        except ArtifactError:
            continue  # a damaged (or oversized) result is skipped, never trusted
        if isinstance(data, dict) and "env_id" in data:
            results[str(path.parent.relative_to(folder))] = data
    if not results:
        raise ArtifactError(f"no grid results (result.json) under {str(folder)!r}")
    return results


def build_report(folder: Path, out: Path | None = None, note: str = "") -> tuple[Path, Path]:
    """See :func:`_build`; a result.json that parses but lacks what a table reads is an
    :class:`ArtifactError` naming the folder, never an internal error."""
    try:
        return _build(folder, out, note)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        if isinstance(exc, ArtifactError):
            raise
        raise ArtifactError(
            f"a result.json under {str(folder)!r} does not hold what gaac's grids write "
            f"({type(exc).__name__}: {str(exc)[:120]}); remove it, or report the grid's own "
            "--out folder"
        ) from exc


def _build(folder: Path, out: Path | None = None, note: str = "") -> tuple[Path, Path]:
    """``report.md`` and a self-contained ``report.html`` of every result under ``folder``
    (written to ``out``, default ``folder``); ``note`` is a paragraph under the title, e.g.
    the command that produced the results."""
    results = load_results(folder)
    out = Path(out or folder)
    fig_dir = out / "figures"
    compare = {k: v for k, v in results.items() if "protocol" in v}
    intro = f"{note}\n\n" if note else ""
    sections = [f"# GAAC report\n\n{intro}Results: {len(results)} jobs under `{folder}`.\n"]
    for title, text in (
        ("Ablations", ablation_table(results)),
        ("Episode mix", episode_mix_table(results)),
        ("eta sweep", sweep_table(results)),
        (
            "Baseline comparison",
            comparison_table(compare, f"gaac report {folder}") if compare else "",
        ),
    ):
        if text.strip():
            sections.append(f"## {title}\n\n{text}\n")
    figures = all_figures(results, fig_dir)
    if compare:
        figures += learning_curves_figure(compare, fig_dir / "learning-curves")
    pngs = [p for p in figures if p.suffix == ".png"]
    md = "\n".join(sections)
    md += "\n## Figures\n\n" + "\n".join(f"![{p.stem}]({p.relative_to(out)})" for p in pngs) + "\n"
    md_path, html_path = out / "report.md", out / "report.html"
    write_output_text(md_path, md)
    write_output_text(html_path, _html(sections, pngs))
    return md_path, html_path


def _html(sections: list[str], pngs: list[Path]) -> str:
    body = []
    for section in sections:
        body.append(_markdown_to_html(section))
    for p in pngs:
        data = base64.b64encode(read_bounded(p, array_bound(), "figure", ArtifactError)).decode()
        body.append(
            f'<figure><img alt="{html.escape(p.stem)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(p.stem)}</figcaption></figure>"
        )
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
        "table{border-collapse:collapse;margin:1em 0;font-size:0.9em}"
        "td,th{border:1px solid #999;padding:3px 6px;text-align:right}"
        "img{max-width:100%}"
    )
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>GAAC report</title>"
        f"<style>{style}</style></head><body>{''.join(body)}</body></html>\n"
    )


def _markdown_to_html(text: str) -> str:
    """The small Markdown subset the tables use: headings, paragraphs, pipe tables, `code`."""
    out, table = [], []

    def inline(s: str) -> str:
        parts = html.escape(s).split("`")
        return "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))

    def flush() -> None:
        if not table:
            return
        rows = [r for r in table if not set(r.replace("|", "").strip()) <= {"-", " "}]
        cells = [[c.strip() for c in r.strip().strip("|").split("|")] for r in rows]
        head = "".join(f"<th>{inline(c)}</th>" for c in cells[0])
        rest = "".join(
            "<tr>" + "".join(f"<td>{inline(c)}</td>" for c in r) + "</tr>" for r in cells[1:]
        )
        out.append(f"<table><tr>{head}</tr>{rest}</table>")
        table.clear()

    for line in text.splitlines():
        if line.startswith("|"):
            table.append(line)
            continue
        flush()
        if line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            out.append(f"<h{level}>{inline(line.lstrip('#').strip())}</h{level}>")
        elif line.strip():
            out.append(f"<p>{inline(line)}</p>")
    flush()
    return "\n".join(out)
