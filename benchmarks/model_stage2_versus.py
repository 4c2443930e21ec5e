"""Two arms of benchmarks/model_stage2.py paired by seed, read from its stored results.

    python benchmarks/model_stage2_versus.py --a s30 --b auto-loss [--seeds 100-109]
                                             [--tree benchmarks/runs/model-stage2-avx2]
                                             [--weak 174,229 --weak-share 13/400]

model_stage2.py pairs each variant with its own no-GA job; this pairs two variants' whole
runs (stage 1 to evaluation), e.g. a variant that collects its own way against mcc-model as
it is.  Nothing is run: each arm's result.json is read from the tree.  Where arm b's own job
is missing on a seed, a stored run that equals it to the bit stands in (``STAND_INS``): for
``auto-loss`` (mcc-model from 2026-12-20 to 2026-12-22), ``succ`` where that run's model fit did not stop
at once (so 'auto' would not have refitted), and ``scale-rho012`` where moreover its stage 1
had at least 5 successful best episodes (so top-5 and top-5-successful select the same D_1).
The table names the run that stood in.  ``--weak`` splits the seeds into two strata, the
weak ones named and the rest, and adds each arm's expected return and failed episodes a seed
over seeds drawn like the tuning seeds: ``share`` x its mean over the weak seeds + (1 - share)
x its mean over the others, ``--weak-share`` being the weak seeds' share of all seeds (a
fraction, e.g. 13/400 from a scan that counted them).  Writes benchmarks/results/<--name>.md
and .json.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from gaac.artifacts import read_json, write_json, write_text
from gaac.dynamics import stopped_at_once
from gaac.experiments.bench import base_parser, parse_args
from gaac.experiments.grid import parse_seeds
from gaac.presets import make_preset

ROOT = Path(__file__).parent
_MCC_MODEL = make_preset("mcc-model", "MountainCarContinuous-v0")
PATIENCE, TOP_K = _MCC_MODEL.model.patience, _MCC_MODEL.select.top_k


def _fit_trained_on(r: dict[str, Any]) -> bool:
    return not stopped_at_once(np.asarray(r["model"]["epochs"]), PATIENCE)


STAND_INS: dict[str, list[tuple[str, Any]]] = {
    "auto-loss": [
        ("succ", _fit_trained_on),
        ("scale-rho012", lambda r: _fit_trained_on(r) and r["successful_best_episodes"] >= TOP_K),
    ]
}
"""Per variant: (stored variant, when its run equals this variant's) in order of preference."""


def _read(tree: Path, v: str, s: int) -> dict[str, Any] | None:
    path = tree / "mcc" / v / f"seed{s}" / "result.json"
    if not path.is_file():
        return None
    data = read_json(path)
    data.pop("_job", None)
    return data


def arm(tree: Path, v: str, s: int) -> tuple[str, dict[str, Any]] | None:
    """Variant ``v``'s stored run on seed ``s`` (or a run that equals it), and which it is."""
    own = _read(tree, v, s)
    if own is not None:
        return v, own
    for other, same in STAND_INS.get(v, []):
        r = _read(tree, other, s)
        if r is not None and same(r):
            return other, r
    return None


def _shown(path: Path) -> str:
    """``path`` as a reader of the repository would type it (relative where it can be)."""
    try:
        return path.resolve().relative_to(Path.cwd()).as_posix()
    except ValueError:
        return path.as_posix()


def _det(r: dict[str, Any]) -> tuple[float, int]:
    e = r["evaluation"]["deterministic"]
    return float(e["mean"]), int(e["failures"] or 0)


def share(text: str) -> float:
    """``'13/400'`` or ``'0.0325'`` -> a fraction in [0, 1]."""
    try:
        num, _, den = text.partition("/")
        value = float(num) / float(den) if den else float(num)
    except (ValueError, ZeroDivisionError):
        raise ValueError(f"--weak-share {text!r}: give a fraction, like 13/400 or 0.0325") from None
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"--weak-share {text!r} is {value}: a share lies in [0, 1]")
    return value


def stratified(rows: list[dict[str, Any]], weak: set[int], w: float) -> dict[str, Any]:
    """Per arm the expected return and failed episodes a seed, the strata weighted ``w`` (the
    seeds in ``weak``) and ``1 - w`` (the others); a stratum without a seed has no estimate."""
    strata = {
        "weak": [r for r in rows if r["seed"] in weak],
        "ordinary": [r for r in rows if r["seed"] not in weak],
    }
    if not strata["weak"] or not strata["ordinary"]:
        raise ValueError(
            f"--weak: both strata need a seed with both arms (weak {len(strata['weak'])}, "
            f"ordinary {len(strata['ordinary'])})"
        )
    out: dict[str, Any] = {"share": w}
    for name, rs in strata.items():
        out[name] = {
            "seeds": [r["seed"] for r in rs],
            **{k: float(np.mean([r[k] for r in rs])) for k in ("a", "b", "a_failed", "b_failed")},
        }
    for k in ("a", "b", "a_failed", "b_failed"):
        out[f"expected_{k}"] = w * out["weak"][k] + (1 - w) * out["ordinary"][k]
    return out


def _stratified_lines(st: dict[str, Any], a: str, b: str) -> list[str]:
    lines = [
        "",
        f"## Stratified: weak seeds weighted {st['share']:.4f}, the others {1 - st['share']:.4f}",
        "",
        f"| stratum | seeds | {a} | {b} | {a}: failed a seed | {b}: failed a seed |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name in ("weak", "ordinary"):
        s = st[name]
        lines.append(
            f"| {name} | {len(s['seeds'])} | {s['a']:.2f} | {s['b']:.2f} | {s['a_failed']:.2f} |"
            f" {s['b_failed']:.2f} |"
        )
    lines.append(
        f"| **expected a seed** | | **{st['expected_a']:.2f}** | **{st['expected_b']:.2f}** |"
        f" **{st['expected_a_failed']:.2f}** | **{st['expected_b_failed']:.2f}** |"
    )
    return lines


def table(
    tree: Path,
    a: str,
    b: str,
    seeds: list[int],
    cmd: str,
    weak: set[int] | None = None,
    weak_share: float = 0.0,
) -> tuple[str, dict[str, Any]]:
    lines = [
        f"# `{a}` against `{b}` on MountainCarContinuous-v0, whole runs paired by seed",
        "",
        f"Produced by: `{cmd}`",
        "",
        f"From the stored runs of `{_shown(tree)}`; a = μ on 100 fresh episodes (failed in"
        " brackets).  'run' names the stored variant that stands for the arm where it is not the"
        " arm's own (it equals it to the bit; see the script).  Seeds without both arms are left out.",
        "",
        f"| seed | {a} | {b} | {b}: run | {a} − {b} |",
        "| --- | --- | --- | --- | --- |",
    ]
    rows = []
    for s in seeds:
        ra, rb = arm(tree, a, s), arm(tree, b, s)
        if ra is None or rb is None:
            continue
        (ma, fa), (mb, fb) = _det(ra[1]), _det(rb[1])
        rows.append({"seed": s, "a": ma, "a_failed": fa, "b": mb, "b_failed": fb, "b_run": rb[0]})
        lines.append(f"| {s} | {ma:.2f} ({fa}) | {mb:.2f} ({fb}) | {rb[0]} | {ma - mb:+.2f} |")
    if not rows:
        return "\n".join([*lines, "", "No seed has both arms."]) + "\n", {"rows": []}
    da = np.array([r["a"] - r["b"] for r in rows])
    summary = {
        "seeds": len(rows),
        "a_mean": float(np.mean([r["a"] for r in rows])),
        "b_mean": float(np.mean([r["b"] for r in rows])),
        "a_failed": sum(r["a_failed"] for r in rows),
        "b_failed": sum(r["b_failed"] for r in rows),
        "a_better": int((da > 0).sum()),
        "worst": float(da.min()),
        "rows": rows,
    }
    lines += [
        "",
        f"Over {summary['seeds']} seeds: `{a}` {summary['a_mean']:.2f} ({summary['a_failed']} failed"
        f" episodes), `{b}` {summary['b_mean']:.2f} ({summary['b_failed']} failed); `{a}` better on"
        f" {summary['a_better']}, worst {summary['worst']:+.2f}.",
    ]
    if weak is not None:
        summary["stratified"] = stratified(rows, weak, weak_share)
        lines += _stratified_lines(summary["stratified"], a, b)
    return "\n".join(lines) + "\n", summary


def main() -> None:
    ap = base_parser(__doc__, seeds="0-9")
    ap.add_argument("--a", required=True, help="the variant under test")
    ap.add_argument("--b", required=True, help="the variant it is paired with")
    ap.add_argument("--tree", type=Path, default=ROOT / "runs/model-stage2-avx2")
    ap.add_argument("--results", type=Path, default=ROOT / "results/model-stage2-avx2")
    ap.add_argument("--name", default=None, help="file name (default: versus-A-B-seedsS)")
    ap.add_argument("--weak", default=None, help="seeds of the weak stratum (of --seeds)")
    ap.add_argument("--weak-share", default=None, help="the weak seeds' share of all seeds: 13/400")
    args = parse_args(ap)
    seeds = parse_seeds(args.seeds)
    if (args.weak is None) != (args.weak_share is None):
        ap.error("--weak and --weak-share go together")
    weak, w = None, 0.0
    if args.weak is not None:
        weak = set(parse_seeds(args.weak))
        if not weak <= set(seeds):
            ap.error(f"--weak {args.weak}: seeds {sorted(weak - set(seeds))} are not in --seeds")
        try:
            w = share(args.weak_share)
        except ValueError as e:
            ap.error(str(e))
    cmd = f"python benchmarks/model_stage2_versus.py --a {args.a} --b {args.b} --seeds {args.seeds}"
    if args.tree != ap.get_default("tree"):
        cmd += f" --tree {_shown(args.tree)}"
    if args.name:
        cmd += f" --name {args.name}"
    if weak is not None:
        cmd += f" --weak {args.weak} --weak-share {args.weak_share}"
    try:
        text, summary = table(args.tree, args.a, args.b, seeds, cmd, weak, w)
    except ValueError as e:
        ap.error(str(e))
    name = args.name or f"versus-{args.a}-{args.b}-seeds{args.seeds}"
    write_text(args.results / f"{name}.md", text)
    write_json(args.results / f"{name}.json", summary)
    print(text)


if __name__ == "__main__":
    main()
