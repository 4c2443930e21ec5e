"""The one table writer: a study's JSON of per-seed rows -> its Markdown page.

The page is rendered from the JSON alone, so ``run.py STUDY --tables-only`` rewrites it byte
for byte; a reader checks any cell against the rows.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

COMMON = ("seed", "env", "arm", "mode", "return", "failed", "episodes", "env_steps", "seconds")
TEXT = ("group", "mix")
"""Extra columns that name a group of rows rather than a number to average."""


def write_json(path: Path, doc: dict[str, Any]) -> None:
    """The study's JSON: its header fields, then one row a line (small diffs, easy to read)."""
    head = {k: v for k, v in doc.items() if k != "rows"}
    rows = ",\n".join("  " + json.dumps(r, sort_keys=False) for r in doc["rows"])
    text = json.dumps(head, indent=1)[:-2] + ',\n "rows": [\n' + rows + "\n ]\n}\n"
    path.write_text(text)


def _num(x: Any, digits: int = 2) -> str:
    return "—" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:,.{digits}f}"


def _groups(rows: list[dict[str, Any]], extra: list[str]) -> dict[tuple, list[dict[str, Any]]]:
    out: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        key = (r["env"], r["arm"], r["mode"], *(r.get(t) for t in TEXT if t in extra))
        out.setdefault(key, []).append(r)
    return out


def _cells(g: list[dict[str, Any]], numeric: list[str]) -> list[str]:
    """seeds | return | worst | failed | env steps | seconds | extras | per seed."""
    if g[0]["seed"] is None:  # a stored aggregate (its per-seed rows were never kept)
        r = g[0]
        ret = _num(r["return"]) + (f" ± {_num(r['std'])}" if r.get("std") is not None else "")
        seeds, worst, per = str(r.get("n", "—")), _num(r.get("min")), "—"
    elif all(r["return"] is None for r in g):  # a timing row: no return measured
        seeds, ret, worst, per = str(len(g)), "—", "—", "—"
    else:
        x = np.array([r["return"] for r in g], float)
        ret = f"{_num(x.mean())} ± {_num(x.std())}"
        seeds, worst = str(len(g)), _num(x.min())
        per = ", ".join(
            f"{r['seed']}: {r['return']:.1f}" for r in sorted(g, key=lambda r: r["seed"])
        )
    fails = [r.get("failed") for r in g]
    failed = "—" if None in fails else f"{sum(fails)}/{sum(r['episodes'] for r in g)}"
    steps = [r["env_steps"] for r in g if r.get("env_steps") is not None]
    secs = [r["seconds"] for r in g if r.get("seconds") is not None]
    out = [
        seeds,
        ret,
        worst,
        failed,
        _num(np.mean(steps), 0) if steps else "—",
        _num(np.mean(secs), 1) if secs else "—",
    ]
    for c in numeric:
        v = [r[c] for r in g if isinstance(r.get(c), (int, float))]
        whole = all(isinstance(x, int) for x in v)  # counts print as counts
        out.append(_num(float(np.mean(v)), 0 if whole else 2) if v else "—")
    return [*out, per]


def render(doc: dict[str, Any]) -> str:
    """The Markdown page of a study's JSON."""
    extra = list(doc.get("extra", []))
    numeric = [c for c in extra if c not in TEXT]
    head = [
        "env",
        "arm",
        "mode",
        *(t for t in TEXT if t in extra),
        "seeds",
        "return mean ± std",
        "worst seed",
        "failed",
        "env steps",
        "seconds",
        *numeric,
        "per seed",
    ]
    lines = [
        f"# {doc['title']}",
        "",
        doc["about"],
        "",
        f"Rows: `{doc['study']}.json` ({len(doc['rows'])}). Made by: {doc['source']}",
        "",
        "| " + " | ".join(head) + " |",
        "|" + " --- |" * len(head),
    ]
    for key, g in _groups(doc["rows"], extra).items():
        cells = [*map(str, key), *_cells(g, numeric)]
        lines.append("| " + " | ".join(c if c != "None" else "—" for c in cells) + " |")
    notes = doc.get("notes", [])
    return "\n".join(lines + ([""] + [f"- {n}" for n in notes] if notes else [])) + "\n"


def write_study(results: Path, doc: dict[str, Any]) -> tuple[Path, Path]:
    """Write STUDY.json and its page STUDY.md under ``results``."""
    results.mkdir(parents=True, exist_ok=True)
    js, md = results / f"{doc['study']}.json", results / f"{doc['study']}.md"
    write_json(js, doc)
    md.write_text(render(json.loads(js.read_text())))
    return js, md


def rewrite_page(results: Path, study: str) -> Path:
    """--tables-only: the page of a stored JSON, nothing run."""
    md = results / f"{study}.md"
    md.write_text(render(json.loads((results / f"{study}.json").read_text())))
    return md
