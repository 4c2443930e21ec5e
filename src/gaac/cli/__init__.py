"""The ``gaac`` command: thin, parses options, calls the pipeline, prints.

    gaac run [--env ID] [--preset NAME] [--config FILE] [--seed N] [--out DIR] [--device D]
             [--collect.rounds M] [--ga.eta 0.15] ...   (every config value, see --help)
    gaac run --resume RUN_DIR [--quiet]
    gaac run --stage1-from RUN_DIR [--model.route off] ...   (stages 2-3 on that run's stage 1)
    gaac eval RUN_DIR [--episodes N] [--device D]
    gaac benchmark [--env ID] [--algos gaac,sac,...] [--seeds 0-4] [--protocol budget,paper] ...
    gaac ablate [--env ID] [--preset P] [--seeds 0-4] [--out DIR]
    gaac sweep-eta [--env ID] [--etas 0.05,...,1.0] [--repeats 5] [--out DIR]
    gaac report DIR                                          (these four: gaac.cli.grid)
    gaac export RUN_DIR [--onnx policy.onnx] [--minari]      (gaac.cli.tools)
    gaac play RUN_DIR [--episodes N] [--video out.mp4]

Precedence of settings: preset < YAML file (--config) < command-line flags.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro
from rich.console import Console
from rich.markup import escape as rich_escape
from rich.table import Table

from gaac.cli.grid import cmd_ablate, cmd_benchmark, cmd_report, cmd_sweep
from gaac.cli.parse import parse
from gaac.cli.tools import cmd_export, cmd_play
from gaac.config import (
    DEFAULT_ENV,
    EvalConfig,
    RunConfig,
    apply_overrides,
    canonical_env_kwargs,
    check_device_name,
    load_yaml,
    to_dict,
)
from gaac.errors import ConfigError, GaacError
from gaac.presets import PRESETS, describe, make_preset, preset_for_env, why_preset

COMMANDS = ("run", "eval", "benchmark", "ablate", "sweep-eta", "report", "export", "play")


@dataclass(frozen=True)
class RunArgs:
    """Run GAAC end to end: stage 1 actor-critic + BEO, stage 2 PFM + GA, stage 3 policy, evaluation."""

    run: Annotated[RunConfig, tyro.conf.arg(name="")]
    """The run's configuration (its flags unprefixed: --env, --seed, --ga.eta, ...)."""
    config: Path | None = None
    """YAML file of overrides nested by stage, e.g. 'ga: {eta: 0.15}' (applied over the preset)."""
    out: Path | None = None
    """Run folder to write; default runs/ENV-PRESET-seedN-TIME."""
    tensorboard: bool = False
    """Also write the learning curves to TensorBoard (needs gaac[tensorboard])."""
    quiet: bool = False
    """No progress bars."""
    resume: Path | None = None
    """Continue the run in this folder from its last complete stage (an SB3 collector's stage 1 from its last checkpoint), with its saved config."""
    stage1_from: Path | None = None
    """Take stage 1 (D_o, its record, the collector's actor) from this run folder, copied, and run stages 2-3 with this run's settings; its env, --env-kwargs, seed and --collect.* settings must be this run's."""
    from_minari: str | None = None
    """Take D_o from this local Minari dataset (infos with theta, delta; see 'gaac export --minari') and run stages 2-3 on it; --env defaults to the dataset's."""
    minari_root: Path | None = None
    """Folder of Minari datasets (default: MINARI_DATASETS_PATH or ~/.minari/datasets)."""
    dry_run: bool = False
    """Print the resolved config (YAML, the form --config reads) and the env steps the run will use, then stop: nothing is run or written."""


@dataclass(frozen=True)
class EvalArgs:
    """Re-evaluate the saved policy of a run folder on fresh seeded episodes."""

    run_dir: Annotated[Path, tyro.conf.Positional]
    """A run folder written by 'gaac run'."""
    episodes: int | None = None
    """Episodes per acting mode; default: the run's own evaluation setting."""
    device: str = "cpu"
    """Torch device."""
    quiet: bool = False
    """No progress bars."""


def resolve_run_config(argv: Sequence[str]) -> tuple[RunConfig, RunArgs]:
    """Preset (from --preset or --env) < --config YAML < flags -> the RunConfig of a run."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--env", default=None)  # None: the preset's own env (Swimmer for swimmer-*)
    pre.add_argument("--preset", default=None)
    pre.add_argument("--config", default=None)
    pre.add_argument("--from-minari", default=None)
    pre.add_argument("--minari-root", default=None)
    pre.add_argument("--collect.max-episode-steps", "--collect.max_episode_steps", default=None)
    pre.add_argument("--env-kwargs", "--env_kwargs", default="{}")
    known, _ = pre.parse_known_args(list(argv))
    steps = getattr(known, "collect.max_episode_steps")
    if known.from_minari and not any(a == "--env" or a.startswith("--env=") for a in argv):
        from gaac.io.minari import dataset_env_id

        root = Path(known.minari_root) if known.minari_root else None
        known.env = dataset_env_id(known.from_minari, root)
    preset = known.preset or preset_for_env(known.env or DEFAULT_ENV)
    base = make_preset(
        preset,
        known.env,
        max_episode_steps=_steps_flag(steps),
        env_kwargs=canonical_env_kwargs(known.env_kwargs, "--env-kwargs"),
    )
    if known.config:
        base = apply_overrides(base, load_yaml(Path(known.config)))
    args = parse(
        RunArgs,
        argv,
        default=RunArgs(base, Path(known.config) if known.config else None),
        prog="gaac run",
        description=f"{RunArgs.__doc__} Presets: {', '.join(PRESETS)}.",
    )
    return args.run, args


def _steps_flag(text: str | None) -> int | None:
    """``--collect.max-episode-steps`` read early (``auto`` sizes its budget with it); a value
    that is no small positive integer is left to the config's own check, which names it."""
    if text is None or not text.isdigit() or len(text) > 12 or int(text) == 0:
        return None
    return int(text)


RESUME_FLAGS = {"--quiet", "--tensorboard", "--no-quiet", "--no-tensorboard"}


def shared_cores():
    """The run's share of the cores (:mod:`gaac.cores`); a thread count the user set with
    OMP_NUM_THREADS stays as it is (the run still counts for the others)."""
    from gaac import cores

    return cores.Share(adapt="OMP_NUM_THREADS" not in os.environ)


def cmd_resume(argv: Sequence[str], console: Console) -> int:
    from gaac.pipeline import run

    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--resume")
    known, rest = pre.parse_known_args(list(argv))
    extra = [a for a in rest if a not in RESUME_FLAGS]
    if extra:
        raise ConfigError(
            f"--resume continues a run with its saved config; these options are not accepted "
            f"with it: {' '.join(extra)} (accepted: --quiet, --tensorboard)"
        )
    out = Path(known.resume or "")
    if not known.resume:
        raise ConfigError("--resume needs the run folder to continue: --resume RUN_DIR")
    from gaac.io.runfolder import RunFolder

    RunFolder.open(out, readonly=True)  # checked before anything is written
    console.print(f"[bold]gaac run --resume[/] {rich_escape(str(out))}")
    with shared_cores():
        result = run(
            None,
            out_dir=out,
            progress="--quiet" not in rest,
            tensorboard="--tensorboard" in rest,
            resume=True,
        )
    print_summary(result.summary(), console)
    console.print(f"run folder: {out}")
    write_report(out, console)
    return 0


def write_report(out: Path, console: Console) -> None:
    """Write the run's report.html and print its path; a report that fails is a warning,
    never a failed run (the run folder is complete: 'gaac report DIR' rebuilds it)."""
    try:
        from gaac.experiments.run_report import build_run_report

        path = build_run_report(out)
    except Exception as exc:  # noqa: BLE001 - the run's results are saved whatever happens here
        console.print(
            f"[yellow]warning:[/] the report was not written ({type(exc).__name__}: "
            f"{rich_escape(str(exc)[:300])}); the run folder is complete, and "
            f"'gaac report {rich_escape(str(out))}' builds the report again",
            soft_wrap=True,
            highlight=False,
        )
        return
    console.print(f"report: {path}", soft_wrap=True, highlight=False)


def cmd_run(argv: Sequence[str], console: Console) -> int:
    from gaac.pipeline import run

    if any(a == "--resume" or a.startswith("--resume=") for a in argv) and "--help" not in argv:
        return cmd_resume(argv, console)
    cfg, args = resolve_run_config(argv)  # sizes, device and env: checked by run() itself
    named = any(a == "--preset" or a.startswith("--preset=") for a in argv)
    why = why_preset(cfg.preset, cfg.env_id, named)
    if args.dry_run:
        return dry_run(cfg, console, why, args.stage1_from)
    out = args.out
    if out is None:
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        name = re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{cfg.env_id}-{cfg.preset}-seed{cfg.seed}")
        out = Path("runs") / f"{name}-{stamp}"
    console.print(
        f"[bold]gaac run[/] {rich_escape(cfg.env_id)} preset={rich_escape(cfg.preset)} "
        f"seed={cfg.seed} -> {rich_escape(str(out))}"
    )
    console.print(why, markup=False, highlight=False, soft_wrap=True)
    with shared_cores():
        result = run(
            cfg,
            out_dir=out,
            progress=not args.quiet,
            tensorboard=args.tensorboard,
            stage1_from=args.stage1_from,
            from_minari=args.from_minari,
            minari_root=args.minari_root,
        )
    print_summary(result.summary(), console, why)
    console.print(f"run folder: {out}")
    write_report(out, console)
    return 0


def planned_steps(cfg: RunConfig, spec) -> str:
    """The env steps a run will take: exact with a step budget, else at most M x N x T."""
    c = cfg.collect
    T = c.episode_steps(spec.max_episode_steps, spec.env_id)
    if c.steps is not None:
        total = c.scaler_steps + c.rounds * c.steps
        scaler = f"scaler rollout {c.scaler_steps}" if c.scaler_steps else "no scaler rollout"
        return (
            f"{total} env steps ({scaler} + stage 1 {c.rounds} x "
            f"{c.steps}; PPO/TRPO finish the rollout that crosses it)"
        )
    stage1 = c.rounds * c.episodes_per_round * T
    return (
        f"at most {c.scaler_steps + stage1} env steps (scaler rollout {c.scaler_steps} + stage 1 "
        f"{c.rounds} x {c.episodes_per_round} episodes of at most {T} steps)"
    )


def dry_run(
    cfg: RunConfig, console: Console, why: str = "", stage1_from: Path | None = None
) -> int:
    """``gaac run --dry-run``: the config a run would use and its env steps (a stage 1 to reuse
    checked as the run would check it); nothing runs."""
    import yaml

    from gaac.envs import env_spec
    from gaac.io.sources import stage1_source
    from gaac.limits import check_run

    spec = env_spec(cfg)
    check_run(cfg, spec)
    if stage1_from is not None:
        stage1_source(stage1_from, cfg)
    text = yaml.safe_dump(to_dict(cfg), sort_keys=False, default_flow_style=None)
    console.print(text, end="", markup=False, highlight=False, soft_wrap=True)
    steps = (
        planned_steps(cfg, spec)
        if stage1_from is None
        else f"stage 1 from {stage1_from}: no env step collected"
    )
    console.print(f"# {steps}", markup=False, highlight=False, soft_wrap=True)
    if why:
        console.print(f"# {why}", markup=False, highlight=False, soft_wrap=True)
    return 0


def cmd_eval(argv: Sequence[str], console: Console) -> int:
    import dataclasses

    from gaac.evaluate import evaluate_policy
    from gaac.io.runfolder import load_policy
    from gaac.limits import check_evaluation
    from gaac.nets import check_device
    from gaac.progress import Reporter

    args = parse(EvalArgs, argv, prog="gaac eval", description=EvalArgs.__doc__)
    check_device_name(args.device)
    check_device(args.device)  # as 'gaac run' does: no GPU, a clean refusal
    if args.episodes is not None:
        EvalConfig(episodes=args.episodes)  # the config's own range check, before any load
    cfg, spec, policy = load_policy(args.run_dir, args.device)
    if args.episodes is not None:
        cfg = dataclasses.replace(
            cfg, evaluation=dataclasses.replace(cfg.evaluation, episodes=args.episodes)
        )
    cfg = dataclasses.replace(cfg, device=args.device)
    check_evaluation(cfg, spec)
    evaluation = evaluate_policy(policy, spec, cfg, Reporter(not args.quiet))
    print_evaluation({m: e.summary() for m, e in evaluation.items()}, console)
    return 0


def print_evaluation(evaluation: dict, console: Console) -> None:
    table = Table(title="evaluation (fresh seeded episodes)")
    for col in ("mode", "episodes", "mean", "std", "min", "max", "failures"):
        table.add_column(col, justify="right")
    for mode, s in evaluation.items():
        fails = "n/a" if s["failures"] is None else str(s["failures"])
        table.add_row(
            mode,
            str(s["episodes"]),
            f"{s['mean']:.2f}",
            f"{s['std']:.2f}",
            f"{s['min']:.2f}",
            f"{s['max']:.2f}",
            fails,
        )
    console.print(table)


def print_summary(s: dict, console: Console, why: str = "") -> None:
    table = Table(
        title=f"GAAC on {s['env_id']} ({s['preset']}, seed {s['seed']})", show_header=False
    )
    table.add_column("what")
    table.add_column("value", justify="right")
    succ = s["successful_best_episodes"]
    table.add_row(
        "successful best episodes", "n/a" if succ is None else f"{succ} of {s['best_episodes']}"
    )
    if s.get("stage2_route") == "model":
        stage2_rows(table, s)
    else:
        table.add_row("|D_o| / |D_1| / |D'|", f"{s['d_o']} / {s['d_1']} / {s['d_prime']}")
        table.add_row(
            "PFM CV R2 (MSE), epochs",
            f"{s['pfm_cv_r2']:.3f} ({s['pfm_cv_mse']:.3g}), {s['pfm_epochs']}",
        )
        table.add_row(
            "GA improved share of D'",
            f"{s['ga_improved_share']:.1%} ({s['ga_improved']}), "
            f"{s['ga_generations_mean']:.1f} generations",
        )
    check = s.get("stage2_steps")
    table.add_row(
        "env steps (scaler + stage 1" + (" + stage 2's real check)" if check else ")"),
        f"{s['env_steps']} ({s['scaler_steps']} + {s['stage1_steps']}"
        + (f" + {check})" if check else ")"),
    )
    if s.get("budget_rule"):
        table.add_row("budget rule (auto preset)", s["budget_rule"])
    secs = s["seconds"]
    table.add_row("seconds per stage", ", ".join(f"{k} {v:.1f}" for k, v in secs.items()))
    if s["failed_rounds"]:
        table.add_row("failed rounds", "; ".join(s["failed_rounds"].values()))
    console.print(table)
    console.print(f"preset {describe(s['preset'])}", soft_wrap=True, highlight=False)
    if why:
        console.print(why, markup=False, soft_wrap=True, highlight=False)
    print_evaluation(s["evaluation"], console)
    if s.get("collector_evaluation"):
        console.print(f"the {s['collector']} collector's own last policy:")
        print_evaluation(s["collector_evaluation"], console)
    primary = s["evaluation"][s["primary_mode"]]
    console.print(
        f"result ({s['primary_mode']} acting, the preset's mode): {primary['mean']:.2f}"
        f" ± {primary['std']:.2f}",
        soft_wrap=True,
    )
    if s.get("versus_random"):
        console.print(random_line(s), soft_wrap=True, highlight=False)


def stage2_rows(table: Table, s: dict) -> None:
    """The model route's rows: the model's held-out errors, the search's start -> kept model
    return, the GA runs kept, and what the guards and the real check said."""
    m = s["model"]
    table.add_row("|D_o| / |D_1|", f"{s['d_o']} / {s['d_1']}")
    one, far = s["model_one_step_error"], s["model_horizon_error"]
    table.add_row(
        "model held-out RMSE (stds): one step; H steps",
        f"state {one['state']:.3g}, reward {one['reward']:.3g}; "
        + ", ".join(f"{h} {_error(v)}" for h, v in far.items())
        + (" (refitted under Huber)" if m.get("refitted") else ""),
    )
    table.add_row(
        "search: model return start -> kept",
        f"{s['search_start_return']:.2f} -> {s['search_kept_return']:.2f} "
        f"({s['search_runs_kept']} of {s['search_runs']} GA runs kept)",
    )
    work, seconds = m.get("search_work"), s.get("seconds", {}).get("stage2.search")
    if work:  # what the search's seconds bought
        rate = f", {work['rollout_steps'] / seconds / 1e6:.2f} M/s" if seconds else ""
        table.add_row(
            "search work: generations, candidates, model member steps",
            f"{work['generations']}, {work['candidates']:,}, "
            f"{work['rollout_steps'] / 1e6:.1f} M{rate}",
        )
        if work.get("diverged"):  # the model's rollouts left what it knows
            table.add_row(
                "search: member rollouts that diverged",
                f"{work['diverged']:.1%} (a prediction overflowed; they earn the floor "
                "reward from then on)",
            )
    guard = m.get("success_guard")
    if guard is not None:
        verdict = "kept" if guard["deployed"] else "the start deployed instead"
        table.add_row(
            "success guard", f"model return {guard['final']:.2f} of the search's policy: {verdict}"
        )
    check = m.get("real_check")
    if check is not None:
        verdict = "kept" if check["kept"] else "the start kept"
        table.add_row(
            "real check",
            f"start {check['start']:.2f}, search {check['final']:.2f} over "
            f"{check['episodes']} episodes: {verdict}",
        )


def random_line(s: dict) -> str:
    """The summary's line comparing the result to a random policy on the same episodes."""
    v, rnd = s["versus_random"], s["random_policy"]
    verdict = (
        "it learned (the difference is above two standard errors)"
        if v["learned"]
        else "[yellow]it did NOT learn: no better than a random policy[/]"
    )
    return (
        f"random policy on the same {rnd['episodes']} episodes: {rnd['mean']:.2f} ± "
        f"{rnd['std']:.2f}; {v['mode']} - random = {v['difference']:+.2f} "
        f"(s.e. {v['difference_se']:.2f}): {verdict}"
    )


def main(argv: Sequence[str] | None = None) -> int:
    """The ``gaac`` command; returns the exit code: 0 done, 2 refused (one line on what to
    change: a value, a path, a file), 1 an internal error (a bug: ``--debug`` shows where)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    console = Console()
    if argv and argv[0] in ("--version", "-V"):
        from gaac._version import __version__

        console.print(f"gaac {__version__}", highlight=False)
        return 0
    if not argv or argv[0] in ("-h", "--help"):
        console.print(
            "usage: gaac {run,eval,benchmark,ablate,sweep-eta,report,export,play} [options]"
            "   (gaac COMMAND --help for options; --debug: show the traceback of an error;"
            " --version)\n"
            "  run        run GAAC end to end and write a run folder (or --resume one)\n"
            "  eval       re-evaluate the saved policy of a run folder\n"
            "  benchmark  GAAC vs SAC, TD3, PPO, TRPO at equal env budgets\n"
            "  ablate     the paper's ablations: AC, AC+GA, AC+BEO, GAAC\n"
            "  sweep-eta  the eta sweep (GA fraction), stage 1 shared per repeat\n"
            "  report     a run folder -> its report.html; a folder of results -> report.md +"
            " report.html\n"
            "  export     a run's policy as ONNX, its datasets as Minari datasets\n"
            "  play       render episodes of a saved policy to a video file"
        )
        return 0 if argv else 2
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        console.print(
            f"[red]error:[/] unknown command {rich_escape(_short(command))}; accepted: "
            f"{', '.join(COMMANDS)}",
            highlight=False,
        )
        return 2
    commands = {
        "run": cmd_run,
        "eval": cmd_eval,
        "benchmark": cmd_benchmark,
        "ablate": cmd_ablate,
        "sweep-eta": cmd_sweep,
        "report": cmd_report,
        "export": cmd_export,
        "play": cmd_play,
    }
    try:
        return commands[command](rest, console)
    except SystemExit as exc:  # tyro's --help and its own parse errors (already printed)
        return exc.code if isinstance(exc.code, int) else 2
    except KeyboardInterrupt:
        _fail(console, debug, "interrupted (a run folder resumes with 'gaac run --resume DIR')")
        return 130
    except BaseException as exc:  # noqa: BLE001 - the one place every error is reported
        try:
            message, code = explain(exc)
        except BaseException:  # noqa: BLE001 - an exception whose str() itself fails
            message, code = f"internal error {type(exc).__name__} (a bug in gaac)", 1
        _fail(console, debug, message, getattr(exc, "__notes__", ()))
        return code


def explain(exc: BaseException) -> tuple[str, int]:
    """One line for the user, and the exit code, of any error a command raised."""
    from gaac.io.artifacts import out_of_space

    if isinstance(exc, GaacError):
        return str(exc), 2
    if isinstance(exc, MemoryError):
        return (
            "out of memory: the run's sizes do not fit this machine; lower the sizes "
            "(rounds, episodes, hidden widths, population) or use a larger machine"
        ), 2
    if out_of_space(exc):
        name = getattr(exc, "filename", None)
        return f"no space left writing {str(name or 'a file')!r}: {exc}; free disk space", 2
    if isinstance(exc, OSError):
        where = " -> ".join(repr(str(f)) for f in (exc.filename, exc.filename2) if f)
        what = exc.strerror or str(exc) or type(exc).__name__
        return (
            f"{where + ': ' if where else ''}{what} ({type(exc).__name__}); check the path "
            "and its permissions, or free disk space"
        ), 2
    if isinstance(exc, RecursionError):
        return "input nested too deeply to be read (a file or value of absurd depth)", 2
    text = str(exc)
    if isinstance(exc, RuntimeError | AssertionError) and re.search(r"CUDA|cuda|MPS", text):
        return f"device error: {text[:300]}; use --device cpu or check the GPU", 2  # torch's
    return (
        f"internal error {type(exc).__name__}: {text[:300]} (a bug in gaac; rerun with "
        "--debug for the traceback and report it)"
    ), 1


def _error(value: float | None) -> str:
    """A held-out H-step error: 'n/a' where no episode is that long (NaN, or null in JSON),
    'diverged' where the model's states overflowed."""
    if value is None or value != value:
        return "n/a"
    return "diverged" if value == float("inf") else f"{value:.3g}"


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 100 else text[:97] + "..."


MAX_ERROR = 400
"""Longest error line, in characters (a message quoting a huge value is cut)."""


def printable(text: str, limit: int = MAX_ERROR) -> str:
    """``text`` safe to echo: control characters (terminal escapes, newlines) written as
    ``\\xNN``, at most ``limit`` characters."""
    text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(text)[: 4 * limit])
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _fail(console: Console, debug: bool, message: str, hints: Sequence[str] = ()) -> None:
    """Print the one error line (then a line for each of the error's ``hints``: what of the
    run is kept); this never raises (a closed or full stdout, a terminal that cannot show the
    characters: the line goes to stderr as ASCII, else nowhere)."""
    try:
        if debug:
            import traceback

            traceback.print_exc()
        line = printable(message)
        console.print(f"[red]error:[/] {rich_escape(line)}", soft_wrap=True, highlight=False)
        for hint in hints:
            console.print(rich_escape(printable(hint)), soft_wrap=True, highlight=False)
    except BaseException:  # noqa: BLE001 - the reporter of errors must not fail itself
        try:
            sys.stderr.write(f"error: {printable(message)}\n".encode("ascii", "replace").decode())
            sys.stderr.flush()
        except BaseException:  # noqa: BLE001, S110
            pass
