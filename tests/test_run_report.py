"""The report of one run: ``gaac run`` writes report.html with every figure embedded and every
number equal to summary.json's; ``gaac report RUN_DIR`` rebuilds it; a missing log becomes a
note, a report that fails a warning (the run still succeeds)."""

from __future__ import annotations

import base64
import contextlib
import io
import json
import math
import shutil
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import pytest

from gaac.cli import main

PNG = b"\x89PNG\r\n\x1a\n"
FIGURES = {"stage1-returns", "pfm-cv", "ga", "stage3-loss", "evaluation-returns", "environment"}
"""The figures of a MountainCar run of the ordinary (PFM + GA) stage 2."""


class Page(HTMLParser):
    """What a report shows: its images, its number cells and the notes of omitted figures."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.images: dict[str, str] = {}
        self.cells: list[tuple[str | None, str]] = []
        self.omitted: dict[str, str] = {}
        self._cell: list[Any] | None = None
        self._note: list[Any] | None = None
        self.feed(text)

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if tag == "img":
            self.images[a["alt"] or ""] = a["src"] or ""
        elif tag == "td":
            self._cell = [a.get("data-key"), ""]
        elif tag == "p" and a.get("class") == "omitted":
            self._note = [(a["id"] or "").removeprefix("fig-"), ""]

    def handle_data(self, data: str) -> None:
        for part in (self._cell, self._note):
            if part is not None:
                part[1] += data

    def handle_endtag(self, tag: str) -> None:
        if tag == "td" and self._cell is not None:
            self.cells.append((self._cell[0], self._cell[1]))
            self._cell = None
        elif tag == "p" and self._note is not None:
            self.omitted[self._note[0]] = self._note[1]
            self._note = None


def gaac(*argv: str) -> tuple[int, str]:
    """``gaac ARGV``: its exit code and what it printed."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(list(argv))
    return code, out.getvalue()


def page(run_dir: Path) -> Page:
    return Page((run_dir / "report.html").read_text())


def summary_value(summary: dict[str, Any], key: str) -> Any:
    value: Any = summary
    for part in key.split("/"):
        value = value[part]
    return value


def shown_as(text: str, value: Any) -> bool:
    """Whether the cell text ``text`` is the summary value ``value`` (floats: 6 digits)."""
    if value is None:
        return text == "n/a"
    if isinstance(value, bool):
        return text == ("yes" if value else "no")
    if isinstance(value, int):
        return int(text) == value
    if isinstance(value, float):
        if math.isnan(value):
            return text == "nan"
        return math.isclose(float(text), value, rel_tol=1e-5, abs_tol=1e-12)
    return text == str(value)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("report") / "run"
    code, printed = gaac("run", "--preset", "smoke", "--out", str(out), "--quiet", "--seed", "2")
    assert code == 0, printed
    return out, printed


def test_run_writes_report_html_and_prints_its_path(smoke_run):
    out, printed = smoke_run
    assert (out / "report.html").is_file()
    assert f"report: {out / 'report.html'}" in printed
    assert printed.index("run folder:") < printed.index("report:")


def test_every_figure_is_embedded_as_png(smoke_run):
    shown = page(smoke_run[0])
    assert shown.omitted == {}
    assert set(shown.images) == FIGURES
    for name, src in shown.images.items():
        head, _, data = src.partition(",")
        assert head == "data:image/png;base64", name
        assert base64.b64decode(data, validate=True).startswith(PNG), name


def test_every_number_shown_equals_summary_json(smoke_run):
    summary = json.loads((smoke_run[0] / "summary.json").read_text())
    cells = page(smoke_run[0]).cells
    assert cells and all(key for key, _ in cells), "every table cell names its summary value"
    wrong = {k: t for k, t in cells if not shown_as(t.strip(), summary_value(summary, k))}
    assert wrong == {}
    keys = {k for k, _ in cells}
    for mode, block in summary["evaluation"].items():
        assert {f"evaluation/{mode}/{c}" for c in block} <= keys, mode
    assert {f"random_policy/{c}" for c in summary["random_policy"]} <= keys
    assert {f"seconds/{stage}" for stage in summary["seconds"]} <= keys
    assert {"versus_random/difference", "env_steps", "d_o", "d_1", "d_prime"} <= keys


def test_gaac_report_rebuilds_the_run_report_identically(smoke_run):
    out = smoke_run[0]
    before = (out / "report.html").read_bytes()
    code, printed = gaac("report", str(out))
    assert code == 0, printed
    assert f"report: {out / 'report.html'}" in printed
    assert (out / "report.html").read_bytes() == before


@pytest.mark.parametrize(
    ("log", "figure"), [("pfm_cv", "pfm-cv"), ("stage1_episodes", "stage1-returns")]
)
def test_a_deleted_log_gives_a_note_instead_of_its_figure(smoke_run, tmp_path, log, figure):
    run_dir = tmp_path / "run"
    shutil.copytree(smoke_run[0], run_dir)
    (run_dir / "logs" / f"{log}.csv").unlink()
    code, printed = gaac("report", str(run_dir))
    assert code == 0, printed
    shown = page(run_dir)
    assert set(shown.images) == FIGURES - {figure}
    assert f"logs/{log}.csv is missing" in shown.omitted[figure]
    assert set(shown.omitted) == {figure}


def test_a_failing_report_is_a_warning_and_the_run_still_exits_0(smoke_run, tmp_path, monkeypatch):
    import gaac.experiments.run_report as run_report

    def broken(*args, **kwargs):
        raise RuntimeError("the report broke")

    run_dir = tmp_path / "run"
    shutil.copytree(smoke_run[0], run_dir)
    (run_dir / "report.html").unlink()
    monkeypatch.setattr(run_report, "build_run_report", broken)
    code, printed = gaac("run", "--resume", str(run_dir), "--quiet")
    assert code == 0, printed
    assert "warning:" in printed and "RuntimeError: the report broke" in printed
    assert f"run folder: {run_dir}" in printed and "report:" not in printed
    assert not (run_dir / "report.html").exists()
    assert (run_dir / "summary.json").is_file()


def test_an_unfinished_run_folder_is_refused_by_name(smoke_run, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(smoke_run[0], run_dir)
    (run_dir / "summary.json").unlink()
    code, printed = gaac("report", str(run_dir))
    assert code == 2
    assert "is not finished" in printed and "--resume" in printed


def test_an_env_without_a_picture_says_why(tmp_path):
    out = tmp_path / "pendulum"
    code, printed = gaac(
        "run", "--preset", "smoke", "--env", "Pendulum-v1", "--out", str(out), "--quiet"
    )
    assert code == 0, printed
    shown = page(out)
    assert set(shown.images) == FIGURES - {"environment"}
    assert "Pendulum-v1 has no picture here" in shown.omitted["environment"]
