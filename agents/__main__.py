"""Command line of the agents package: ``python -m agents <command> [<subcommand>] [options]``.

Commands live in one registry, ``COMMANDS``, keyed by the words that select them
(``("train", "e3t")``, ``("bench", "train")``, ...). Each entry says how to add its options to an
argparse parser and how to run. Only the selected command's ``configure`` is called, so a command
may import torch (or anything heavy) inside its own functions without slowing the others down.

To add a command, write two functions and register them:

    def _configure_evaluate(parser: argparse.ArgumentParser) -> None: ...
    def _run_evaluate(args: argparse.Namespace) -> int: ...
    COMMANDS[("evaluate",)] = Command(help="...", configure=_configure_evaluate, run=_run_evaluate)
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import sys
import textwrap
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class Command:
    """One entry of the command registry."""

    help: str
    """One line shown in ``python -m agents --help``."""
    configure: Callable[[argparse.ArgumentParser], None]
    """Adds the command's options to its parser."""
    run: Callable[[argparse.Namespace], int]
    """Runs the command with the parsed options; returns the exit status."""


COMMANDS: dict[tuple[str, ...], Command] = {}


# ----------------------------------------------------------------------------------------------
# Helpers for commands whose options are a config dataclass.


def field_docs(cls: type) -> dict[str, str]:
    """The docstring written under each field of a dataclass (the CleanRL/tyro convention)."""
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    body = ast.parse(source).body[0]
    docs: dict[str, str] = {}
    if not isinstance(body, ast.ClassDef):
        return docs
    for stmt, nxt in zip(body.body, body.body[1:], strict=False):
        if (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name)
                and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)):
            docs[stmt.target.id] = " ".join(nxt.value.value.split())
    return docs


def _parse_number(kind: type) -> Callable[[str], Any]:
    def parse(text: str) -> Any:
        if kind is int:
            value = float(text)  # accepts 5e6
            if value != int(value):
                raise argparse.ArgumentTypeError(f"{text!r} is not an integer")
            return int(value)
        return kind(text)

    return parse


DEFAULTS_ATTRIBUTE = "dataclass_option_defaults"


def add_dataclass_arguments(parser: argparse.ArgumentParser, cls: type, *, skip: Sequence[str] = (),
                            defaults: dict[str, Any] | None = None) -> None:
    """One ``--option`` per field of a config dataclass, with the field's docstring as help.

    Booleans get ``--name/--no-name``; ints accept scientific notation (``--steps 5e6``). Options
    stay out of the namespace unless given (their help still shows the default), so the caller can
    tell a value asked for from a default, as ``--resume`` must: it keeps the run's own values.
    """
    docs = field_docs(cls)
    defaults = defaults or {}
    hints = {f.name: f for f in dataclasses.fields(cls)}
    recorded = parser.__dict__.setdefault(DEFAULTS_ATTRIBUTE, {})
    for name, f in hints.items():
        if name in skip:
            continue
        default = defaults.get(name, f.default)
        recorded[name] = default
        flag = "--" + name.replace("_", "-")
        help_text = docs.get(name, "") + f" (default: {default})"
        kind = type(default)
        if kind is bool:
            parser.add_argument(flag, dest=name, action=argparse.BooleanOptionalAction, default=argparse.SUPPRESS,
                                help=help_text)
        elif kind in (int, float):
            parser.add_argument(flag, dest=name, type=_parse_number(kind), default=argparse.SUPPRESS, help=help_text)
        else:
            parser.add_argument(flag, dest=name, type=str, default=argparse.SUPPRESS, help=help_text)


def option_defaults(parser: argparse.ArgumentParser) -> dict[str, Any]:
    """The defaults of the options ``add_dataclass_arguments`` added to ``parser`` (not in its namespace)."""
    return dict(parser.__dict__.get(DEFAULTS_ATTRIBUTE, {}))


def dataclass_from_args(cls: type, args: argparse.Namespace, base: dict[str, Any] | None = None) -> Any:
    """``cls`` from the parsed options, over ``base`` (values for the options not given)."""
    names = {f.name for f in dataclasses.fields(cls)}
    return cls(**{**(base or {}), **{k: v for k, v in vars(args).items() if k in names}})


# ----------------------------------------------------------------------------------------------
# train e3t / train sp


def _configure_train(algorithm: str) -> Callable[[argparse.ArgumentParser], None]:
    def configure(parser: argparse.ArgumentParser) -> None:
        from agents.e3t import TrainConfig, algorithm_defaults

        add_dataclass_arguments(parser, TrainConfig, skip=("algorithm",),
                                defaults=algorithm_defaults(algorithm))
        parser.add_argument("--steps", dest="total_steps", type=_parse_number(int), default=argparse.SUPPRESS,
                            help="alias of --total-steps")
        parser.add_argument("--out", type=Path, required=True,
                            help="run folder (created; refused if it exists unless --resume)")
        parser.add_argument("--resume", action="store_true",
                            help="continue the run in --out where it stopped")
        parser.add_argument("--no-progress", action="store_true", help="no tqdm bar (for logs)")

    return configure


def _run_train(algorithm: str) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        from agents.e3t import TrainConfig, algorithm_defaults, train
        from agents.run_folder import RunConfigError, RunFolderError, saved_settings

        # an option left out takes the algorithm's default, or on --resume the run's own value
        base = {**algorithm_defaults(algorithm), **(saved_settings(args.out, TrainConfig) if args.resume else {})}
        config = dataclasses.replace(dataclass_from_args(TrainConfig, args, base), algorithm=algorithm)
        try:
            result = train(config, out=args.out, resume=args.resume, progress=not args.no_progress)
        except (RunFolderError, RunConfigError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(f"final checkpoint: {result.checkpoint}")
        for key, value in result.metrics.items():
            print(f"  {key}: {value}")
        return 0

    return run


COMMANDS[("train", "e3t")] = Command(help="train E3T (mixture partner + partner-prediction module) with PPO",
                                     configure=_configure_train("e3t"), run=_run_train("e3t"))
COMMANDS[("train", "sp")] = Command(help="train PPO self-play (eps 0, no partner-prediction module)",
                                    configure=_configure_train("sp"), run=_run_train("sp"))


# ----------------------------------------------------------------------------------------------
# bench train


def _configure_bench_train(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--layout", default="cramped_room")
    parser.add_argument("--updates", type=int, default=2,
                        help="PPO updates timed per algorithm (after one warm-up)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--algorithms", default="sp,e3t", help="comma-separated: sp, e3t")
    parser.add_argument("--precision", default="float32",
                        help="comma-separated conv precisions to time, e.g. float32,bfloat16 (each later one "
                             "is also given as a ratio to float32)")
    parser.add_argument("--target-steps", type=_parse_number(int), default=5_000_000,
                        help="run length the wall time is projected for")


def _run_bench_train(args: argparse.Namespace) -> int:
    from agents.e3t import bench_train

    bench_train(layout=args.layout, updates=args.updates, threads=args.threads,
                algorithms=tuple(a.strip() for a in args.algorithms.split(",") if a.strip()),
                precisions=tuple(p.strip() for p in args.precision.split(",") if p.strip()),
                target_steps=args.target_steps)
    return 0


COMMANDS[("bench", "train")] = Command(help="whole-loop training throughput of SP and E3T, with a breakdown",
                                       configure=_configure_bench_train, run=_run_bench_train)


# ----------------------------------------------------------------------------------------------
# plot


def _configure_plot(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("runs", nargs="+", type=Path, help="run folders (each with metrics.csv)")
    parser.add_argument("--out", type=Path, required=True, help="PNG to write")


def _run_plot(args: argparse.Namespace) -> int:
    from agents.e3t import plot_runs

    plot_runs(args.runs, out=args.out)
    print(f"wrote {args.out}")
    return 0


def _configure_ship(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", type=Path, help="run folder of any train command (e3t, sp, mep, fcp, pbt)")
    parser.add_argument("--name", required=True, help="e.g. e3t_cramped_room_s0")


def _run_ship(args: argparse.Namespace) -> int:
    from agents.e3t import ship_run

    print(f"shipped {ship_run(args.run, name=args.name)}")
    return 0


COMMANDS[("ship",)] = Command(help="copy a run's checkpoint to agents/checkpoints/ with a manifest entry "
                                   "(unfinished runs: resumable state to partial/)",
                              configure=_configure_ship, run=_run_ship)


def _configure_adopt(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", type=Path,
                        help="folder an experiment sweep shipped to, e.g. agents/experiments/fc_tau1")
    parser.add_argument("names", nargs="+",
                        help="agents listed in its manifest.json, e.g. e3t_forced_coordination_eps0_s0")
    parser.add_argument("--into", type=Path, default=None, metavar="DIR",
                        help="the folder to adopt them into (default: agents/checkpoints, what the study loads)")
    parser.add_argument("--keep-replaced", type=Path, default=None, metavar="DIR",
                        help="first copy the agents these replace (file, curves, manifest entry) to DIR, "
                             "e.g. agents/experiments/fc_constant_entropy")
    parser.add_argument("--retire", nargs="+", default=(), metavar="NAME",
                        help="agents the adopted ones supersede under other names (another eps): kept in "
                             "--keep-replaced's DIR like the replaced ones, then removed from --into's folder")


def _run_adopt(args: argparse.Namespace) -> int:
    from agents.e3t import SHIPPED_DIR, adopt_agents

    try:
        dests = adopt_agents(args.source, args.names, directory=args.into or SHIPPED_DIR,
                             keep_replaced=args.keep_replaced, retire=args.retire)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for dest in dests:
        kept = args.keep_replaced / dest.name if args.keep_replaced is not None else None
        print(f"adopted {dest}" + (f" (the agent it replaced is kept in {kept})" if kept and kept.is_file() else ""))
    for name in args.retire:
        print(f"retired {name} (kept in {args.keep_replaced / (name + '.safetensors')})")
    return 0


COMMANDS[("adopt",)] = Command(help="copy an experiment's finished agents (file, curves, manifest entry) "
                                    "into agents/checkpoints/, replacing those of the same names",
                               configure=_configure_adopt, run=_run_adopt)
COMMANDS[("plot",)] = Command(help="PNG of sparse return and partner-prediction accuracy against steps",
                              configure=_configure_plot, run=_run_plot)


# ----------------------------------------------------------------------------------------------
# train bc / evaluate: options and handlers live in agents.bc and agents.evaluate.


def _configure_train_bc(parser: argparse.ArgumentParser) -> None:
    from agents.bc import add_train_bc_arguments

    add_train_bc_arguments(parser)


def _run_train_bc(args: argparse.Namespace) -> int:
    from agents.bc import run_train_bc

    return run_train_bc(args)


def _configure_evaluate(parser: argparse.ArgumentParser) -> None:
    from agents.evaluate import add_arguments

    add_arguments(parser)


def _run_evaluate(args: argparse.Namespace) -> int:
    from agents.evaluate import run

    return run(args)


COMMANDS[("train", "bc")] = Command(help="behaviour-clone the 2019 human trials (H_proxy: --split test)",
                                    configure=_configure_train_bc, run=_run_train_bc)
COMMANDS[("evaluate",)] = Command(help="play agents with partners in both seats; CSV, Table 2, figures",
                                  configure=_configure_evaluate, run=_run_evaluate)


def _configure_matrix(parser: argparse.ArgumentParser) -> None:
    from agents.matrix import add_matrix_arguments

    add_matrix_arguments(parser)


def _run_matrix(args: argparse.Namespace) -> int:
    from agents.matrix import run_matrix

    return run_matrix(args)


COMMANDS[("matrix",)] = Command(help="the 100 x 100 matrix game: SP, MEP, E3T cross-play and eps sweep (Fig. 3a, 7b)",
                                configure=_configure_matrix, run=_run_matrix)


# ----------------------------------------------------------------------------------------------
# train mep / fcp / pbt and bench methods: options and handlers live in their modules.


def _lazy(target: str) -> Callable[[Any], Any]:
    """``module:function``, imported only when the command runs."""
    def call(arg: Any) -> Any:
        import importlib

        module, name = target.split(":")
        return getattr(importlib.import_module(module), name)(arg)

    return call


for _method, _help in (("mep", "train MEP: a population with the entropy bonus, then an ego with prioritised sampling"),
                       ("fcp", "train FCP: self-play seeds and their past checkpoints, then a best response"),
                       ("pbt", "train PBT: a population with periodic replace-worst-by-mutated-best")):
    COMMANDS[("train", _method)] = Command(help=_help, configure=_lazy(f"agents.{_method}:add_train_arguments"),
                                           run=_lazy(f"agents.{_method}:run_train"))
COMMANDS[("sweep",)] = Command(help="layouts x seeds x methods x eps as Ray tasks (skip finished, resume stopped)",
                               configure=_lazy("agents.sweep:add_arguments"), run=_lazy("agents.sweep:run"))
COMMANDS[("figures",)] = Command(help="every paper figure the platform can produce, from the shipped checkpoints",
                                 configure=_lazy("agents.figures:add_arguments"), run=_lazy("agents.figures:run"))
COMMANDS[("decoding",)] = Command(help="the same agents sampling and taking their most likely action, side by side",
                                  configure=_lazy("agents.decoding:add_arguments"), run=_lazy("agents.decoding:run"))
COMMANDS[("bench", "methods")] = Command(help="throughput and projected wall time of SP, E3T, MEP, FCP, PBT; E3T/MEP",
                                         configure=_lazy("agents.bench_methods:add_arguments"),
                                         run=_lazy("agents.bench_methods:run"))


# ----------------------------------------------------------------------------------------------


def _usage() -> str:
    lines = ["usage: python -m agents <command> [options]", "", "commands:"]
    for words, command in sorted(COMMANDS.items()):
        lines.append(f"  {' '.join(words):<20} {command.help}")
    lines.append("")
    lines.append("python -m agents <command> --help shows a command's options.")
    return "\n".join(lines)


def find_command(argv: Sequence[str]) -> tuple[str, ...] | None:
    """The longest registered word sequence that prefixes ``argv`` (None if none does)."""
    matches = [words for words in COMMANDS if tuple(argv[:len(words)]) == words]
    return max(matches, key=len) if matches else None


def parse_command(argv: Sequence[str]) -> tuple[Command, argparse.ArgumentParser, argparse.Namespace]:
    """The command ``argv`` names, its parser and its parsed options (argparse exits on bad options)."""
    words = find_command(argv)
    if words is None:
        raise ValueError(f"no command: {' '.join(argv)}")
    command = COMMANDS[words]
    parser = argparse.ArgumentParser(prog="python -m agents " + " ".join(words), description=command.help)
    command.configure(parser)
    return command, parser, parser.parse_args(list(argv[len(words):]))


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if find_command(argv) is None:
        print(_usage(), file=sys.stderr if argv and argv[0] not in ("-h", "--help") else sys.stdout)
        return 0 if not argv or argv[0] in ("-h", "--help") else 2
    command, _, args = parse_command(argv)
    return command.run(args)


if __name__ == "__main__":
    sys.exit(main())
