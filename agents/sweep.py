"""Training sweeps: layouts x seeds x methods x eps, run as Ray tasks, then evaluated.

``python -m agents sweep CONFIG.toml`` expands the config into runs, skips runs that have
finished (their folder holds ``final.safetensors``), resumes stopped ones (``resume.pt``) and
starts the rest, each as one Ray task on a local Ray instance (or the cluster given by
``--address``). When every run is done it hands the final checkpoints to the evaluation
harness. ``--ship`` copies what ran into the config's ``shipped`` folder (``agents/checkpoints/``
unless it says otherwise: finished checkpoints, and the resumable state of runs a signal stopped,
under ``partial/``). ``--no-ray`` runs the same plan
serially in this process (no Ray needed), and a run stopped by SIGTERM ends it; ``--only
'e3t_*'`` (repeatable, shell-style patterns on run names) runs part of the plan, to split a sweep
across shells or machines. Each run is trained under a lock (``OUT/.<run name>.lock``), so two
sweeps started with the same plan share its runs instead of both training the first one. A run
whose folder is missing but that was shipped (``python -m agents ship``) counts as finished when
``agents/checkpoints/<run name>.safetensors`` exists, and is resumed from ``partial/<run name>/``
when its stopped state was committed there, so sweeps go on across sessions on fresh machines
without training a shipped agent again. ``--retrain PATTERN`` trains matching shipped runs anew
(after a change to how they are trained); the shipped agent stays in place, and in use, until
the new one ships over it, and committed state under ``partial/`` resumes such a retrain in later
sessions without the flag (stopped state beats a shipped checkpoint).

A config (TOML)::

    out = "runs/table2"          # every run gets a folder below this
    shipped = "agents/checkpoints"          # shipped runs count as finished (optional, this default)
    partial = "agents/checkpoints/partial"  # committed state of stopped runs (default: SHIPPED/partial)
    layouts = "all"              # or a list of layout names
    seeds = [0, 1, 2]
    steps = 5e6                  # per trained policy
    threads = 1                  # torch threads per run (= CPUs a Ray task asks for)
    precision = "float32"        # or "bfloat16", or "auto": bfloat16 where the CPU has it natively (see train --help)

    [[methods]]
    name = "e3t"                 # a `python -m agents train NAME` command
    eps = [0.5]                  # expanded; a run per value
    eps_by_layout = { forced_coordination = 0.0 }

    [[methods]]
    name = "mep"
    seeds = [0]                  # overrides the sweep's seeds for this method (optional)
    seeds_by_layout = { counter_circuit = [0, 1] }                  # and on these layouts (optional)
    args = ["--ego-steps", "1e7"]                                   # passed to every run (optional)
    args_by_layout = { forced_coordination = ["--no-pool-initial-weights"] }   # and on these layouts
    tag = "alpha1"               # appended to the run names: mep_cramped_room_s0_alpha1 (optional)

    [evaluate]                   # optional: evaluate the final checkpoints when all are done
    partners = ["h_proxy"]
    episodes = 40
"""

from __future__ import annotations

import argparse
import dataclasses
import fcntl
import fnmatch
import re
import shutil
import sys
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.checkpoint import CheckpointError, manifest_entries, read_header
from agents.networks import check_precision
from agents.overcooked.layouts import PAPER_LAYOUTS, available_layouts

FINAL_FILE = "final.safetensors"
RESUME_FILE = "resume.pt"


class SweepConfigError(ValueError):
    """A sweep config that cannot be expanded; the message names the file and the key."""


@dataclass(frozen=True)
class MethodSpec:
    name: str  # the training command: `python -m agents train NAME`
    eps: tuple[float | None, ...] = (None,)  # None: the method's own default
    eps_by_layout: dict[str, float] = field(default_factory=dict)  # overrides eps on these layouts
    extra_args: tuple[str, ...] = ()  # passed through to the training command
    args_by_layout: dict[str, tuple[str, ...]] = field(default_factory=dict)  # passed on these layouts, after args
    seeds: tuple[int, ...] | None = None  # overrides the sweep's seeds for this method
    seeds_by_layout: dict[str, tuple[int, ...]] = field(default_factory=dict)  # and on these layouts
    tag: str = ""  # appended to its run names, so two variants of one method (other args) are two runs


@dataclass(frozen=True)
class SweepConfig:
    out: Path
    layouts: tuple[str, ...]
    seeds: tuple[int, ...]
    steps: int
    methods: tuple[MethodSpec, ...]
    threads: int = 1
    precision: str = "float32"
    evaluate: dict[str, Any] | None = None
    shipped: Path = Path("agents/checkpoints")
    partial: Path = Path("agents/checkpoints/partial")


@dataclass(frozen=True)
class Run:
    """One training run of the sweep."""

    method: str
    layout: str
    seed: int
    eps: float | None
    folder: Path
    argv: tuple[str, ...]  # the `python -m agents` arguments that start it (without --resume)
    tag: str = ""

    @property
    def name(self) -> str:
        eps = "" if self.eps is None else f"_eps{self.eps:g}"
        tag = f"_{self.tag}" if self.tag else ""
        return f"{self.method}_{self.layout}{eps}_s{self.seed}{tag}"

    def status(self) -> str:
        """'finished', 'stopped' (resumable) or 'new'."""
        if (self.folder / FINAL_FILE).is_file():
            return "finished"
        if (self.folder / RESUME_FILE).is_file():
            return "stopped"
        return "new"

    def command(self) -> list[str]:
        """The arguments for this attempt: resume a stopped run, start a new one."""
        argv = list(self.argv)
        if self.status() == "stopped":
            argv.append("--resume")
        return argv


def load_sweep_config(path: str | Path) -> SweepConfig:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise SweepConfigError(f"{path}: cannot read the sweep config ({exc})") from exc
    return parse_sweep_config(data, origin=str(path))


def parse_sweep_config(data: dict[str, Any], *, origin: str = "<config>") -> SweepConfig:
    def need(key: str) -> Any:
        if key not in data:
            raise SweepConfigError(f"{origin}: missing key {key!r}")
        return data[key]

    unknown = set(data) - {"out", "layouts", "seeds", "steps", "methods", "threads", "precision", "evaluate",
                         "shipped", "partial"}
    if unknown:
        raise SweepConfigError(f"{origin}: unknown keys {sorted(unknown)}")
    layouts_value = need("layouts")
    layouts = tuple(PAPER_LAYOUTS) if layouts_value == "all" else tuple(layouts_value)
    known = set(available_layouts())
    for name in layouts:
        if name not in known:
            raise SweepConfigError(f"{origin}: layouts: unknown layout {name!r}; known: {', '.join(sorted(known))}")
    def check_seeds(value: Any, key: str) -> tuple[int, ...]:
        if not isinstance(value, list) or not value or not all(isinstance(s, int) for s in value):
            raise SweepConfigError(f"{origin}: {key} must be a non-empty list of integers")
        return tuple(value)

    seeds = check_seeds(need("seeds"), "seeds")
    steps = need("steps")
    if not isinstance(steps, int | float) or steps <= 0 or steps != int(steps):
        raise SweepConfigError(f"{origin}: steps must be a positive whole number, got {steps!r}")
    methods = []
    for k, spec in enumerate(need("methods")):
        if "name" not in spec:
            raise SweepConfigError(f"{origin}: methods[{k}] has no name")
        eps = spec.get("eps", [None])
        eps = eps if isinstance(eps, list) else [eps]
        tag = spec.get("tag", "")
        if not isinstance(tag, str) or not re.fullmatch(r"[A-Za-z0-9.-]*", tag):
            raise SweepConfigError(f"{origin}: methods[{k}].tag must be letters, digits, '.' or '-', got {tag!r}")
        for key in ("eps_by_layout", "args_by_layout", "seeds_by_layout"):
            for layout in spec.get(key, {}):
                if layout not in known:
                    raise SweepConfigError(f"{origin}: methods[{k}].{key}: unknown layout {layout!r}")
        methods.append(MethodSpec(name=str(spec["name"]), eps=tuple(eps),
                                  eps_by_layout=dict(spec.get("eps_by_layout", {})),
                                  extra_args=tuple(str(a) for a in spec.get("args", [])),
                                  args_by_layout={layout: tuple(str(a) for a in args)
                                                  for layout, args in spec.get("args_by_layout", {}).items()},
                                  seeds=check_seeds(spec["seeds"], f"methods[{k}].seeds") if "seeds" in spec else None,
                                  seeds_by_layout={layout: check_seeds(value, f"methods[{k}].seeds_by_layout.{layout}")
                                                   for layout, value in spec.get("seeds_by_layout", {}).items()},
                                  tag=tag))
    if not methods:
        raise SweepConfigError(f"{origin}: methods must list at least one method")
    precision = str(data.get("precision", "float32"))
    try:
        check_precision(precision)
    except ValueError as exc:
        raise SweepConfigError(f"{origin}: {exc}") from exc
    shipped = Path(data.get("shipped", "agents/checkpoints"))
    return SweepConfig(out=Path(need("out")), layouts=layouts, seeds=seeds, steps=int(steps),
                       methods=tuple(methods), threads=int(data.get("threads", 1)), precision=precision,
                       evaluate=data.get("evaluate"),
                       shipped=shipped, partial=Path(data.get("partial", shipped / "partial")))


def expand(config: SweepConfig) -> list[Run]:
    """Every run of the sweep, in a stable order (method, layout, eps, seed)."""
    runs: dict[str, Run] = {}
    for method in config.methods:
        for layout in config.layouts:
            for eps in method.eps:
                eps = method.eps_by_layout.get(layout, eps)
                for seed in method.seeds_by_layout.get(layout) or method.seeds or config.seeds:
                    argv = ["train", method.name, "--layout", layout, "--seed", str(seed),
                            "--steps", str(config.steps), "--threads", str(config.threads)]
                    if config.precision != "float32":
                        argv += ["--precision", config.precision]
                    if eps is not None:
                        argv += ["--eps", f"{eps:g}"]
                    argv += [*method.extra_args, *method.args_by_layout.get(layout, ())]
                    probe = Run(method.name, layout, seed, eps, Path(), (), tag=method.tag)
                    folder = config.out / probe.name
                    run = dataclasses.replace(probe, folder=folder, argv=(*argv, "--out", str(folder)))
                    runs.setdefault(run.name, run)  # an eps override can make two runs the same
    return list(runs.values())


RunEnded = Callable[[Run], None]
"""Called with each run as soon as it ends (finished, stopped or failed)."""
Executor = Callable[[list[Run], SweepConfig, RunEnded], list[int]]


def _run_in_process(argv: Sequence[str]) -> int:
    from agents.__main__ import main

    return int(main(list(argv)))


STOPPED = -1  # the code of a run a signal stopped (its state saved)
BUSY = -2  # the code of a run another sweep is training (it holds the run's lock): skipped, not shipped
NOT_STARTED = -3  # the code of the runs a serial sweep did not start after a stop (the session is ending)


def lock_path(run: Run) -> Path:
    return run.folder.parent / f".{run.name}.lock"


def run_locked(run: Run) -> int:
    """Train ``run`` in this process while holding its lock; BUSY if another sweep holds it.

    So two sweeps over the same plan (two shells given the same ``--only``) split the runs between
    them instead of both writing one run's state. The lock is an flock, released when the process
    ends however it ends.
    """
    path = lock_path(run)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return BUSY
        if run.status() == "finished":  # another sweep finished it after this one made its plan
            return 0
        return _run_in_process(run.command())


def execute_serially(runs: list[Run], config: SweepConfig, on_done: RunEnded) -> list[int]:
    """One run after another, each handed to ``on_done`` when it ends; a run that a signal stopped
    (SIGTERM at the end of a session) ends the sweep; a run another sweep holds is skipped."""
    codes: list[int] = []
    for run in runs:
        codes.append(run_locked(run))
        if codes[-1] == BUSY:
            print(f"busy {run.name}: another sweep is training it; skipped", file=sys.stderr)
            continue
        on_done(run)
        if codes[-1] == 0 and run.status() != "finished":  # run_sweep reports it as stopped
            break
    return codes + [NOT_STARTED] * (len(runs) - len(codes))


def execute_with_ray(runs: list[Run], config: SweepConfig, on_done: RunEnded, *,
                     address: str | None = None) -> list[int]:
    """One Ray task per run, each asking for ``threads`` CPUs, each handed to ``on_done`` as it ends;
    a local instance unless ``address``."""
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError("Ray is not installed: `pip install -e '.[ray]'`, or run with --no-ray") from exc
    ray.init(address=address, ignore_reinit_error=True, log_to_driver=True)
    task = ray.remote(num_cpus=config.threads, max_retries=0)(run_locked)
    try:
        running = {task.remote(run): run for run in runs}
        codes: dict[str, int] = {}
        pending = list(running)
        while pending:
            ended, pending = ray.wait(pending, num_returns=1)
            for ref in ended:
                codes[running[ref].name] = int(ray.get(ref))
                if codes[running[ref].name] != BUSY:
                    on_done(running[ref])
        return [codes[run.name] for run in runs]
    finally:
        ray.shutdown()


def shipped_state(run: Run, config: SweepConfig, retrain: Sequence[str] = ()) -> str | None:
    """What was shipped for a run whose folder does not exist yet: 'resuming' (stopped state under
    ``PARTIAL/<name>/``, which beats a shipped checkpoint: it is a retrain in progress), 'finished'
    (a checkpoint at ``SHIPPED/<name>.safetensors``, unless the name matches a ``retrain``
    pattern) or None."""
    if run.folder.exists():
        return None
    if (config.partial / run.name / RESUME_FILE).is_file():
        return "resuming"
    if (config.shipped / f"{run.name}.safetensors").is_file() and not matches(run, retrain):
        return "finished"
    return None


MACHINE_SETTINGS = ("threads", "precision", "checkpoint_minutes")
"""Settings that change how fast a run trains, not what it learns: a shipped run may differ in them."""


def differences_from_plan(run: Run, config: SweepConfig) -> list[str]:
    """How a run's shipped checkpoint differs from what the plan now asks of it, one 'what: shipped, plan' each.

    A shipped run counts as finished even then (retraining is asked for explicitly, ``--retrain``);
    the sweep says so, so that a changed plan or default does not leave older agents behind without
    a word. A setting the checkpoint does not record was added since, with a default that keeps the
    old behaviour, so the run counts as having had that default.
    """
    from agents.__main__ import option_defaults, parse_command

    path = config.shipped / f"{run.name}.safetensors"
    if not path.is_file():
        return []
    try:
        header = read_header(path)
    except CheckpointError:
        return []
    _, parser, args = parse_command(run.argv)
    defaults = option_defaults(parser)
    plan = {**defaults, **vars(args)}  # what the run's command trains: its options over their defaults
    planned_steps = int(plan.get("ego_steps", 0) or plan["total_steps"])  # MEP's ego, else the one policy
    differs = [f"steps {header.steps:,} < {planned_steps:,}"] if header.steps < planned_steps else []
    for name, planned in sorted(plan.items()):
        if name in MACHINE_SETTINGS or name == "ego_steps":  # the ego's length: compared above
            continue
        shipped = header.config.get(name, defaults.get(name))  # --out and the like: not config, None
        if shipped is not None and shipped != planned:
            differs.append(f"{name} {shipped!r}, plan {planned!r}")
    return differs


def set_aside_for_retrain(runs: list[Run], retrain: Sequence[str]) -> list[Path]:
    """Move the folders of finished runs that match ``retrain`` to ``<folder>.before-retrain[-N]``
    (kept, not deleted), so those runs start anew; returns where they went."""
    moved = []
    for run in runs:
        if matches(run, retrain) and run.status() == "finished":
            target, n = run.folder.with_name(run.folder.name + ".before-retrain"), 1
            while target.exists():
                n += 1
                target = run.folder.with_name(f"{run.folder.name}.before-retrain-{n}")
            run.folder.rename(target)
            moved.append(target)
    return moved


def seed_from_shipped(runs: list[Run], config: SweepConfig, retrain: Sequence[str] = ()) -> dict[str, str]:
    """Fill run folders that do not exist yet from what was shipped, so a shipped run is finished
    (its checkpoint and metrics copied in) and a committed stopped one resumes. Returns
    {name: 'finished' | 'resuming'}."""
    seeded = {}
    for run in runs:
        state = shipped_state(run, config, retrain)
        if state == "finished":
            run.folder.mkdir(parents=True)
            shutil.copyfile(config.shipped / f"{run.name}.safetensors", run.folder / FINAL_FILE)
            metrics = config.shipped / "metrics" / f"{run.name}.csv"
            if metrics.is_file():
                shutil.copyfile(metrics, run.folder / "metrics.csv")
        elif state == "resuming":
            shutil.copytree(config.partial / run.name, run.folder)
        if state is not None:
            seeded[run.name] = state
    return seeded


def matches(run: Run, patterns: Sequence[str]) -> bool:
    return any(fnmatch.fnmatchcase(run.name, p) for p in patterns)


def select(runs: list[Run], patterns: Sequence[str]) -> list[Run]:
    """The runs whose name matches one of the shell-style ``patterns`` (all runs when there are none)."""
    if not patterns:
        return runs
    chosen = [r for r in runs if matches(r, patterns)]
    if not chosen:
        raise SweepConfigError(f"--only {' '.join(patterns)} matches no run; the runs are: "
                               + ", ".join(r.name for r in runs))
    return chosen


def run_sweep(config: SweepConfig, *, executor: Executor, evaluate: bool = True, only: Sequence[str] = (),
              ship_to: Path | None = None, retrain: Sequence[str] = ()) -> dict[str, Any]:
    """Run what is not finished, ship what ran and what finished without being shipped (when ``ship_to``
    is given; ``finished_but_not_shipped``), then evaluate the finished runs; returns a summary."""
    runs = select(expand(config), only)
    set_aside_for_retrain(runs, retrain)
    seed_from_shipped(runs, config, retrain)
    todo = [r for r in runs if r.status() != "finished"]
    shipped: list[str] = []

    def ship(run: Run) -> None:  # as each run ends, so a later crash cannot lose a finished run
        from agents.e3t import ship_run

        if ship_to is not None and run.status() != "new":
            ship_run(run.folder, name=run.name, directory=ship_to, partial=config.partial)
            shipped.append(run.name)

    codes = executor(todo, config, ship) if todo else []
    if ship_to is not None:
        for run in finished_but_not_shipped(runs, ship_to):
            if run.name not in shipped:
                ship(run)
    codes = [STOPPED if code == 0 and r.status() != "finished" else code for r, code in zip(todo, codes, strict=True)]
    failed = [r.name for r, code in zip(todo, codes, strict=True) if code not in (0, STOPPED, BUSY, NOT_STARTED)]
    stopped = [r.name for r, code in zip(todo, codes, strict=True) if code == STOPPED]
    busy = [r.name for r, code in zip(todo, codes, strict=True) if code == BUSY]
    not_started = [r.name for r, code in zip(todo, codes, strict=True) if code == NOT_STARTED]
    finished = [r for r in runs if r.status() == "finished"]
    summary: dict[str, Any] = {"runs": len(runs), "skipped": len(runs) - len(todo),
                               "ran": len(todo) - len(busy) - len(not_started),
                               "failed": failed, "stopped": stopped, "busy": busy, "not_started": not_started,
                               "finished": [r.name for r in finished]}
    if ship_to is not None:
        summary["shipped"] = shipped
    if evaluate and config.evaluate and finished and not (failed or stopped or busy or not_started):
        eval_cfg = config.evaluate
        argv = ["evaluate", "--agents", *[str(r.folder / FINAL_FILE) for r in finished],
                "--partners", *[str(p) for p in eval_cfg.get("partners", ["h_proxy"])],
                "--layouts", *sorted({r.layout for r in finished}),
                "--episodes", str(eval_cfg.get("episodes", 40)), "--seats", "both",
                "--out", str(config.out / "evaluation")]
        summary["evaluation_exit"] = _run_in_process(argv)
    return summary


def finished_but_not_shipped(runs: Sequence[Run], directory: Path) -> list[Run]:
    """Runs finished in their folders for which ``directory``'s manifest lists no finished agent: runs
    trained to the end outside a shipping sweep, or whose sweep was killed before it shipped them.

    A finished agent listed there is never replaced this way, since it may since have been adopted
    from an experiment (``python -m agents adopt``); ``--retrain`` is how a shipped agent is replaced.
    """
    finished_there = {name for name, e in manifest_entries(directory).items() if e.get("finished", True)}
    return [r for r in runs if r.status() == "finished" and r.name not in finished_there]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", type=Path, help="sweep config (TOML); see agents/sweep.py")
    parser.add_argument("--address", default=None, help="Ray cluster address (default: a local Ray instance)")
    parser.add_argument("--no-ray", action="store_true", help="run the plan serially in this process")
    parser.add_argument("--dry-run", action="store_true", help="print the plan and each run's status, run nothing")
    parser.add_argument("--no-evaluate", action="store_true", help="skip the evaluation at the end")
    parser.add_argument("--ship", action="store_true",
                        help="ship what ran to the config's shipped folder, agents/checkpoints/ by default (finished "
                             "checkpoints; a stopped run's resumable state under partial/, which the next "
                             "session's sweep resumes), and runs finished in their folders that it does not "
                             "list as finished")
    parser.add_argument("--only", action="append", default=[], metavar="PATTERN",
                        help="run only the runs whose name matches (shell-style, repeatable), e.g. 'e3t_*'")
    parser.add_argument("--retrain", action="append", default=[], metavar="PATTERN",
                        help="train matching shipped runs anew (repeatable); the shipped agent stays until the "
                             "new one ships, and later sweeps resume the retrain from partial/ without this flag "
                             "(give it once: a sweep given it after the retrain finished would start another)")


def run(args: argparse.Namespace) -> int:
    try:
        config = load_sweep_config(args.config)
        runs = select(expand(config), args.only)
    except SweepConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not args.dry_run:
        for folder in set_aside_for_retrain(runs, args.retrain):
            print(f"retrain: the finished run folder is kept at {folder}")
        for name, how in seed_from_shipped(runs, config, args.retrain).items():
            source = config.shipped / f"{name}.safetensors" if how == "finished" else config.partial / name
            print(f"{how} {name}: from {source}")
    states = {r.name: shipped_state(r, config, args.retrain) for r in runs}
    for r in runs:
        status = {"finished": "shipped", "resuming": "stopped"}.get(states[r.name] or "", r.status())
        if status == "finished" and matches(r, args.retrain):  # its folder is set aside when the sweep runs
            status = "retrain"
        print(f"{status:<9} {r.name:<48} {' '.join(r.command())}")
    for r in runs:  # a retrain already under way (its state in partial/) needs no hint
        if (not matches(r, args.retrain) and states[r.name] != "resuming"
                and (differs := differences_from_plan(r, config))):
            print(f"behind    {r.name}: shipped with {'; '.join(differs)}. It counts as finished: "
                  f"--retrain '{r.name}' (or, for more steps, --resume its run folder)")
    if args.dry_run:
        return 0

    def ray_executor(todo: list[Run], cfg: SweepConfig, on_done: RunEnded) -> list[int]:
        return execute_with_ray(todo, cfg, on_done, address=args.address)

    executor: Executor = execute_serially if args.no_ray else ray_executor
    summary = run_sweep(config, executor=executor, evaluate=not args.no_evaluate, only=args.only,
                        ship_to=config.shipped if args.ship else None, retrain=args.retrain)
    print(f"{summary['runs']} runs: {summary['skipped']} already finished, {summary['ran']} run now, "
          f"{len(summary['failed'])} failed {summary['failed'] or ''}, {len(summary['stopped'])} stopped "
          f"{summary['stopped'] or ''}" + (f", {len(summary['busy'])} busy in another sweep {summary['busy']}"
                                           if summary["busy"] else "")
          + (f", {len(summary['not_started'])} not started after the stop" if summary["not_started"] else ""))
    shipped = summary.get("shipped", [])
    if done := [name for name in shipped if name in summary["finished"]]:
        print(f"shipped to {config.shipped}: {', '.join(done)}")
    if parked := [name for name in shipped if name not in summary["finished"]]:  # ship_run keeps their state
        print(f"not finished, resumable state kept in {config.partial}: {', '.join(parked)}")
    return 1 if summary["failed"] or summary.get("evaluation_exit", 0) else 0
