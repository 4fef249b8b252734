"""Command line: ``tiknee run [SCENARIO] [options]``, ``tiknee report RUN.h5 [--out DIR]``,
``tiknee scenario [SCENARIO] [options]`` and ``tiknee diagnose --measured CSV ...``.

``run`` checks every option and the output folder first (a mistake is refused in a fraction of
a second, before anything is built or written), starts Taichi, runs the scenario (any of
:mod:`tiknee.registry`; its options are made from its settings' fields) into its run files
(``OUT/run.h5``, or one per sub-run of a study) state by state with a progress bar, writes each
run's report next to it and the scenario's own summary, and prints a short summary. ``report``
reads a run file only (no Taichi). ``diagnose`` compares measured data with a baseline sweep
(:mod:`tiknee.diagnose`).

Exit status: 0 done; 1 the run failed (a state diverged or did not converge, a write failed; the
states finished before it are kept and reported); 2 a usage error (a bad option, a run file that
cannot be read or resumed); 130 interrupted. Errors are one line on stderr naming the culprit and
what would be accepted; ``--debug`` shows the Python traceback instead.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
from pathlib import Path

from .runtime import BACKENDS, PRECISIONS, BackendError, init_taichi

class UsageError(Exception):
    """A mistake in the command: exit status 2, one line, nothing built or written."""


class RunFailed(Exception):
    """The run started but could not finish: exit status 1 (what was finished is kept)."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (argparse prints the usage too) and help that shows defaults."""

    def error(self, message: str) -> None:  # noqa: D102 - argparse's hook
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def scenario_from_args(args: argparse.Namespace):
    """The scenario of ``tiknee run``'s options: the scenario file's (``--scenario-file``) or the
    named scenario's defaults, with the options given on the command line put over them. A value
    the scenario refuses raises :class:`UsageError` naming the option or the file's field."""
    from . import registry
    from .io.scenario_file import ScenarioFileError, read_scenario

    path = getattr(args, "scenario_file", None)
    if path is not None:
        try:
            name, base = read_scenario(path, registry.classes())
        except ScenarioFileError as exc:
            raise UsageError(str(exc)) from None
        if args.scenario not in (None, name):
            raise UsageError(f"--scenario-file {path}: holds scenario {name!r}, but {args.scenario!r} was named")
    else:
        name = args.scenario or registry.DEFAULT
        base = registry.SCENARIOS[name].cls()
    try:
        return registry.apply_options(args, registry.SCENARIOS[name], base)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _check_targets(args: argparse.Namespace, targets) -> list[int]:
    """Check ``--out``, ``--resume`` and ``--overwrite`` against what is on disk (nothing is
    written); returns each run file's number of complete states (0 for a new one)."""
    from .io import RunFileError, check_resume

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: is a file; expected a folder (for run.h5, report.md and the figures)")
    paths = [t.path for t in targets]
    twice = sorted({str(p) for p in paths if paths.count(p) > 1})
    if twice:
        raise UsageError(f"the scenario would write {', '.join(twice)} twice; give each sub-run its own settings")
    present = [t for t in targets if t.path.exists()]
    for t in targets:
        if t.path.is_dir():
            raise UsageError(f"{t.path}: is a folder; expected a run file or nothing there")
    done = []
    if args.resume:
        if not present:
            raise UsageError(f"--resume: nothing to resume, {targets[0].path} does not exist; run without --resume "
                             "to start")
        for t in targets:
            if not t.path.exists():
                done.append(0)
                continue
            try:
                done.append(check_resume(t.path, t.settings, {"precision": args.precision, "backend": args.backend}))
            except RunFileError as exc:
                raise UsageError(str(exc)) from None
        return done
    if present and not args.overwrite:
        raise UsageError(f"{present[0].path}: a run is already there; --resume continues it, --overwrite replaces it, "
                         "or choose another --out")
    base = out
    while not base.exists() and base != base.parent:
        base = base.parent
    if not base.is_dir():
        raise UsageError(f"--out {out}: {base} is a file, so no folder can be made there")
    if not os.access(base, os.W_OK | os.X_OK):
        raise UsageError(f"--out {out}: cannot write in {base} (permission denied)")
    return [0] * len(targets)


def _prepare_out(out: Path) -> None:
    """Create ``out`` and check that a file can be written in it."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write there ({exc.strerror or exc})") from None


def _count_states(h5: Path) -> int:
    from .io import RunFile, RunFileError

    try:
        with RunFile(h5) as run:
            return run.n_states
    except RunFileError:
        return 0


def _jobs_value(text: str) -> int | str:
    """``--jobs``: 'auto' or a whole number of processes, at least 1."""
    if text == "auto":
        return text
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected 'auto' or a whole number of processes, at least 1")
    return n


def _jobs_and_threads(args: argparse.Namespace, entry, targets=(), done=()) -> tuple[int, int | None]:
    """``tiknee run``'s processes side by side and each one's CPU threads (None: Taichi's
    default). 'auto': 2 on the CPU where the scenario has branches to share and this process may
    use 2 cores or more, else 1. The branches counted are those its unfinished run files
    (``targets``, ``done`` states in each) still lack, so a resume with one branch left runs one
    process on every core. Raises :class:`UsageError` for a number above 1 where the scenario runs
    in one process."""
    import inspect

    from .branches import chains_of

    jobs = getattr(args, "jobs", "auto")
    branches = "jobs" in inspect.signature(entry.functions.run_scenario).parameters
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    left = [len(chains_of(t.parents, d)) if t.parents else None for t, d in zip(targets, done) if d < t.planned_states]
    most = None if not left or None in left else max(left)  # None: not known
    if jobs == "auto":
        jobs = 2 if branches and args.backend == "cpu" and cores >= 2 and (most is None or most >= 2) else 1
    elif jobs > 1 and not branches:
        raise UsageError(f"--jobs {jobs}: scenario {entry.name!r} runs its states in one process; expected "
                         "--jobs 1 or auto")
    side_by_side = jobs if most is None else min(jobs, most)
    if side_by_side == 1 or args.backend != "cpu":
        return jobs, None
    return jobs, max(1, cores // side_by_side)


def run_scenario(args: argparse.Namespace) -> list[Path]:
    """``tiknee run``: check, start Taichi, run (or resume) the scenario's run files, report each,
    write the scenario's own summary, print a short summary.

    Raises :class:`UsageError` (before anything is built or written) or :class:`RunFailed`
    (after the states finished before the failure are written and reported)."""
    from . import registry

    scenario = scenario_from_args(args)
    entry = registry.SCENARIOS[args.scenario or registry.name_of(scenario)]
    out = Path(args.out)
    targets = entry.functions.run_files(scenario, out)
    done = _check_targets(args, targets)
    planned = sum(t.planned_states for t in targets)
    if all(d >= t.planned_states for d, t in zip(done, targets)):  # a finished run resumed: report it only
        print(f"{out}: all {planned} states are already there; nothing to resume", file=sys.stderr)
        _report_all(entry, scenario, targets, out, failure=None)
        return [t.path for t in targets]
    jobs, threads = _jobs_and_threads(args, entry, targets, done)
    try:
        arch = init_taichi(args.backend, args.precision, **({"cpu_max_num_threads": threads} if threads else {}))
    except BackendError as exc:
        raise UsageError(str(exc)) from None
    for t in targets:
        _prepare_out(t.path.parent)
    from .io import RunFileWriteError, ScenarioMismatchError
    from .solver import SolverError

    before = {t.path: t.path.stat().st_mtime_ns if t.path.exists() else None for t in targets}

    def settings_beside_the_run() -> None:
        if any(t.path.exists() and t.path.stat().st_mtime_ns != before[t.path] for t in targets):
            try:  # this run wrote: its settings beside it
                (out / "scenario.json").write_text(_scenario_file_text(args, scenario), encoding="utf-8")
            except OSError:  # a full disk: the run files hold the same settings
                pass

    failure = None
    try:
        entry.functions.run_scenario(scenario, out, resume=args.resume, progress=not args.quiet,
                                     metadata={"backend": args.backend, "arch": arch, "precision": args.precision},
                                     **({"jobs": jobs} if jobs > 1 else {}))
    except SolverError as exc:
        first = str(exc).strip().splitlines()[0]
        first = re.sub(r"\s*\d+ converged steps? (are|is) kept\.?$", "", first)  # the states kept are said below
        failure = f"{type(exc).__name__}: {first}"
    except RunFileWriteError as exc:
        failure = str(exc)
    except ScenarioMismatchError as exc:  # a resume refused once Taichi has started (another arch)
        raise UsageError(str(exc)) from None
    except KeyboardInterrupt:
        settings_beside_the_run()
        n = sum(_count_states(t.path) for t in targets)
        print(f"{'' if args.quiet else chr(10)}tiknee run: interrupted; {n} of {planned} states kept under {out}; "
              "the same command with --resume continues it", file=sys.stderr)
        raise
    except Exception as exc:  # a fault of tiknee's while a state was prepared or recorded
        if args.debug:
            raise
        failure = f"internal error: {type(exc).__name__}: {_last_line(exc)}"
    settings_beside_the_run()
    n, reports, unreported = _report_all(entry, scenario, targets, out, failure)
    if not n and args.overwrite:  # the new run has no state: the old run's report and figures do not describe it
        for t in targets:
            for name in ("report.md", "fig10_pressure_maps.png", "fig11_normalised.png", "fig12_share.png"):
                (t.path.parent / name).unlink(missing_ok=True)
    if failure or unreported:
        kept = (f"{_states(n)} before it kept" + (" and reported" if reports else "")) if n else \
            "no state was finished"
        text = "; ".join(x for x in (failure, kept if failure else None, unreported) if x)
        where = targets[0].path if len(targets) == 1 else out
        raise RunFailed(text if str(where) in text else f"{text} ({where})")
    return [t.path for t in targets]


def _report_all(entry, scenario, targets, out: Path, failure: str | None):
    """Report every run file that has states, write the scenario's summary, print the summaries;
    returns (states in all, the reports written, why a report could not be written or None)."""
    from .post.report import make_report, run_summary

    n, reports, unreported = 0, [], None
    for t in targets:
        k = _count_states(t.path)
        n += k
        if not k:
            continue
        try:
            reports.append(make_report(t.path, t.path.parent, failure=failure))
        except OSError as exc:  # e.g. the disk that stopped the run is still full
            unreported = f"the report could not be written ({exc.strerror or exc})"
        if len(targets) > 1:
            print(f"{t.path}:")
        for line in run_summary(t.path):
            print(line)
    if n and unreported is None:
        try:
            reports += entry.functions.summarise(scenario, out)
        except OSError as exc:
            unreported = f"the summary could not be written ({exc.strerror or exc})"
    for t in targets:
        print(f"run file: {t.path}")
    for r in reports:
        print(f"report:   {r}")
    return n, reports, unreported


def _states(n: int) -> str:
    return f"{n} state" if n == 1 else f"{n} states"


def _add_scenario_options(r: argparse.ArgumentParser, name: str) -> None:
    """The scenario name, ``--scenario-file`` and the options made from the scenario's fields
    (:func:`tiknee.registry.add_options`), for ``tiknee run`` and ``tiknee scenario``."""
    from . import registry

    listing = "; ".join(f"{e.name}: {e.summary}" for e in registry.ENTRIES)
    r.add_argument("scenario", nargs="?", choices=tuple(registry.SCENARIOS), metavar="SCENARIO",
                   help=f"the scenario, first after the command ({listing}) (default: the scenario file's, or "
                        f"{registry.DEFAULT})")
    r.add_argument("--scenario-file", metavar="FILE", default=None,
                   help="a scenario file (JSON, as `tiknee scenario` writes it); the options below, where given, "
                        "are put over its settings")
    registry.add_options(r, registry.SCENARIOS[name])


def _scenario_name(argv: list[str]) -> str:
    """The scenario whose options ``tiknee run|scenario`` takes: the first argument after the
    command that is not an option or an option's value, else the scenario file's
    (``--scenario-file``), else the default. An unknown name or an unreadable file gives the
    default's options here and its error later (argparse's, or :func:`scenario_from_args`')."""
    import json

    from . import registry

    if len(argv) < 2 or argv[0] not in ("run", "scenario"):
        return registry.DEFAULT
    takes_value = set()  # every option of any scenario's parser that takes a value
    for name in registry.SCENARIOS:
        sub = next(a for a in build_parser(name)._actions if a.dest == "command").choices[argv[0]]
        takes_value |= {o for a in sub._actions if a.nargs != 0 for o in a.option_strings}
    i = 1
    while i < len(argv):
        a = argv[i]
        if a.startswith("-"):
            i += 2 if a in takes_value else 1
            continue
        if a in registry.SCENARIOS:
            return a
        break
    for i, a in enumerate(argv):
        path = argv[i + 1] if a == "--scenario-file" and i + 1 < len(argv) else \
            a.split("=", 1)[1] if a.startswith("--scenario-file=") else None
        if path:
            try:
                name = json.loads(Path(path).read_text(encoding="utf-8")).get("tiknee_scenario")
            except (OSError, ValueError, AttributeError):
                break
            if isinstance(name, str) and name in registry.SCENARIOS:
                return name
            break
    return registry.DEFAULT


def build_parser(scenario: str | None = None) -> argparse.ArgumentParser:
    """The ``tiknee`` command line: ``run``, ``report RUN.h5``, ``scenario`` and ``diagnose``, with
    the options of ``scenario`` (default: the registry's default)."""
    from . import registry

    scenario = scenario or registry.DEFAULT
    parser = _Parser(prog="tiknee", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    r = sub.add_parser("run", help="run a scenario into OUT/run.h5 and report it",
                       description="Run a scenario into OUT/run.h5 (each state written as it converges), then write "
                                   "OUT/report.md with the figures and print a summary.")
    _add_scenario_options(r, scenario)
    r.add_argument("--out", default=f"output/{scenario}",
                   help="output folder for run.h5, scenario.json, report.md and the figures (default: %(default)s)")
    excl = r.add_mutually_exclusive_group()
    excl.add_argument("--resume", action="store_true",
                      help="continue the run in OUT/run.h5 from its last finished state (same options as it was "
                           "started with)")
    excl.add_argument("--overwrite", action="store_true",
                      help="replace a run already in OUT/run.h5 (without it, such a run is refused)")
    r.add_argument("--backend", choices=BACKENDS, default="cpu",
                   help="Taichi backend: cpu, or cuda on an NVIDIA GPU (refused, not run on the CPU, where Taichi "
                        "finds no CUDA device) (default: %(default)s)")
    r.add_argument("--precision", choices=PRECISIONS, default="f64",
                   help="floating-point precision of the solve: f64 (double, the verified one) or f32 (single) "
                        "(default: %(default)s)")
    r.add_argument("--jobs", type=_jobs_value, default="auto", metavar="N",
                   help="processes that solve the scenario's independent branches side by side (the sweep's varus "
                        "and valgus moments, each from 0 N m), each on cores / N CPU threads; the answers are the "
                        "same bit for bit. auto: 2 on the CPU where the scenario has branches and 2 cores are free "
                        "to this process, else 1 (default: %(default)s)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--debug", action="store_true", help="show the Python traceback of an error")
    p = sub.add_parser("report", help="post-process a run file (no Taichi)",
                       description="Write report.md and the figures of a run file (read only; no Taichi).")
    p.add_argument("run", help="the run's HDF5 file, e.g. output/mootanah2014/run.h5")
    p.add_argument("--out", default=None, help="folder for report.md and the figures (default: the run file's folder)")
    p.add_argument("--debug", action="store_true", help="show the Python traceback of an error")
    e = sub.add_parser("export", help="a run file as ParaView files; the knee as an FEBio 4 file",
                       description="--vtk: write every complete state of a run file as a VTK unstructured grid "
                                   "(DIR/state_<i>.vtu: displacement, contact pressure, normal force and gap; part id, "
                                   "stress, von Mises, largest principal, energy density, fibre stress) and "
                                   "DIR/run.pvd, the collection ParaView plays with the moment as its time (no "
                                   "Taichi). --febio: write the knee sweep as an FEBio 4 input file, the run file's "
                                   "scenario or, without a run file, --scenario-file's or mootanah2014's with "
                                   "--element-size (docs/interop.md says what differs between the two models).")
    e.add_argument("run", nargs="?", default=None, help="the run's HDF5 file")
    e.add_argument("--vtk", default=None, metavar="DIR", help="folder for the .vtu files and run.pvd")
    e.add_argument("--febio", default=None, metavar="FILE.feb", help="the FEBio 4 input file to write")
    e.add_argument("--scenario-file", default=None, metavar="FILE", help="--febio without a run file: this "
                   "scenario file's knee (a mootanah2014 scenario)")
    e.add_argument("--element-size", type=float, default=None, metavar="MM", help="--febio without a run file or "
                   "scenario file: the mootanah2014 knee at this element size (default: its 1 mm)")
    e.add_argument("--febio-law", choices=("abaqus", "neo-Hookean"), default="abaqus",
                   help="FEBio law of the neo-Hookean tissues: 'abaqus' (Mooney-Rivlin, c2 = 0, Abaqus pressure: "
                        "the same law as tiknee's) or FEBio's 'neo-Hookean' with the same E and v (default: abaqus)")
    e.add_argument("--debug", action="store_true", help="show the Python traceback of an error")
    d = sub.add_parser("diagnose", help="measured data against the knee model: what is wrong, its cause, the gain",
                       description="Compare measured compartment data (a CSV with the columns of "
                                   "tiknee/data/mootanah2014_table5.csv) with a baseline sweep (residuals, the "
                                   "consistency test under the noise model, named features), name the cause among "
                                   "the catalogue's mechanisms (fitted, cross-validated), write the extended scenario "
                                   "and rerun it to measure the gain: OUT/diagnosis.md, diagnosis.json, figures, "
                                   "extended_scenario.json. Every sweep is cached under OUT/cache, so a rerun "
                                   "resumes.")
    d.add_argument("--measured", required=True, metavar="CSV", help="the measured data")
    d.add_argument("--run", default=None, metavar="RUN.h5",
                   help="the baseline's run file (default: run the --scenario under OUT/cache); the cause is sought "
                        "from the scenario stored in it")
    d.add_argument("--scenario", default="mootanah2014", help="the baseline scenario (default: %(default)s)")
    d.add_argument("--element-size", type=float, default=None, metavar="MM",
                   help="the baseline's element size, mm (default: the scenario's)")
    d.add_argument("--screen-element-size", type=float, default=None, metavar="MM",
                   help="fit the candidates on a coarser knee of this element size (default: the baseline's); "
                        "the extended model is confirmed at the baseline's")
    d.add_argument("--screen-moments", default=None, metavar="LIST",
                   help="fit the candidates at these moments only, N m, e.g. 0,3,6,9,12,15,-3,-6,-9,-12,-15 "
                        "(default: the baseline's)")
    d.add_argument("--candidates", default=None, metavar="A,B",
                   help="the mechanisms to try (default: all of " + ", ".join(_catalogue_names()) + ")")
    d.add_argument("--refine", type=int, default=None, metavar="N",
                   help="fit in earnest only the N best re-simulating candidates of the linearised screening; the "
                        "measurement-only ones are always fitted (default: all)")
    d.add_argument("--max-evals", type=int, default=4, metavar="N",
                   help="sweeps per candidate fit at most (default: %(default)s)")
    d.add_argument("--masked-pairs", action="store_true",
                   help="where no single candidate is significant, also search pairs of a physical and a measurement "
                        "mechanism that mask each other (off by default: it also names a pair for the hidden-effect "
                        "tests' out-of-catalogue case; docs/diagnosis.md)")
    d.add_argument("--workers", type=int, default=2, metavar="N", help="local worker processes (default: 2)")
    d.add_argument("--dask", default=None, metavar="ADDRESS",
                   help="run the sweeps on this Dask scheduler (tcp://host:8786) instead; its workers must see OUT")
    d.add_argument("--noise", default=None, metavar="LIST",
                   help="noise model over its defaults, name=value,...: force_rel, force_abs (N), pressure_rel, "
                        "pressure_abs (MPa) (default: 0.1, 5, 0.1, 0.1; tiknee/diagnose/noise.py says why)")
    d.add_argument("--no-cause", action="store_true", help="residuals and features only (no candidate fits)")
    d.add_argument("--no-confirm", action="store_true", help="do not rerun the extended model at the final mesh")
    d.add_argument("--out", required=True, help="folder for the report")
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.add_argument("--debug", action="store_true", help="show the Python traceback of an error")
    s = sub.add_parser("scenario", help="write a scenario file (JSON) of a scenario and options",
                       description="Print (or write with --out) the scenario file of a scenario with the options "
                                   "given: every setting, for `tiknee run --scenario-file`.")
    _add_scenario_options(s, scenario)
    s.add_argument("--out", default=None, metavar="FILE", help="write the file here (default: print it)")
    s.add_argument("--debug", action="store_true", help="show the Python traceback of an error")
    return parser


def _scenario_file(args: argparse.Namespace) -> None:
    scenario = scenario_from_args(args)
    text = _scenario_file_text(args, scenario)
    if args.out is None:
        sys.stdout.write(text)
        return
    out = Path(args.out)
    if out.is_dir():
        raise UsageError(f"--out {out}: is a folder; expected a file name, e.g. {out / 'scenario.json'}")
    try:
        out.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot be written ({exc.strerror or exc})") from None
    print(out)


def _last_line(exc: BaseException) -> str:
    """An error's last non-empty line, at most 300 characters (Taichi's compile errors end with the cause)."""
    lines = [ln.strip() for ln in str(exc).strip().splitlines() if ln.strip()]
    return lines[-1][:300] if lines else ""


def _scenario_file_text(args: argparse.Namespace, scenario) -> str:
    """The scenario file of ``scenario`` under the name it was asked for (or is registered as)."""
    from .io.scenario_file import scenario_text

    return scenario_text(args.scenario or _registered_name(scenario), scenario)


def _registered_name(scenario) -> str:
    from . import registry

    return registry.name_of(scenario)


def _catalogue_names() -> list[str]:
    from .diagnose.mechanisms import CATALOGUE

    return list(CATALOGUE)


def _diagnose_baseline(args: argparse.Namespace, measured):
    """The baseline scenario: the run file's stored one, or the registered scenario's."""
    from . import registry
    from .diagnose import MeasuredDataError

    if args.run is not None:
        scenario = _stored_sweep(Path(args.run), "a diagnosis")
    else:
        if args.scenario != "mootanah2014":
            raise UsageError(f"--scenario {args.scenario}: a diagnosis needs a varus/valgus sweep; expected "
                             "mootanah2014 (or --run RUN.h5 of one)")
        entry = registry.SCENARIOS[args.scenario]
        try:
            scenario = registry.apply_options(argparse.Namespace(field_element_size=args.element_size), entry,
                                              entry.cls())
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    try:
        measured.check_moments(scenario.moments_nm, "mootanah2014")
    except MeasuredDataError as exc:
        raise UsageError(str(exc)) from None
    return scenario


def _screen_scenario(args: argparse.Namespace, baseline):
    import dataclasses

    changes = {}
    if args.screen_element_size is not None:
        changes["element_size"] = args.screen_element_size
    if args.screen_moments is not None:
        try:
            moments = tuple(float(t) for t in args.screen_moments.split(",") if t.strip())
        except ValueError:
            raise UsageError(f"--screen-moments {args.screen_moments!r}: expected numbers, e.g. 0,5,10,-5,-10") \
                from None
        changes["moments_nm"] = moments
    if not changes:
        return None
    try:
        return dataclasses.replace(baseline, **changes)
    except ValueError as exc:
        raise UsageError(str(exc).replace("SweepScenario.moments_nm", "--screen-moments")
                         .replace("SweepScenario.element_size", "--screen-element-size")) from None


def _diagnose(args: argparse.Namespace) -> None:
    """``tiknee diagnose``: the measured data against a baseline sweep; the cause, extension and gain."""
    from .diagnose import MeasuredDataError, NoiseModel, read_measured

    try:
        measured = read_measured(args.measured)
        noise = NoiseModel.parse(args.noise) if args.noise else NoiseModel()
    except (MeasuredDataError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: is a file; expected a folder")
    for name in ("refine", "max_evals", "workers"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise UsageError(f"--{name.replace('_', '-')} {v}: expected an integer >= 1")
    if args.no_cause and args.run is not None:
        _prepare_out(out)
        _diagnose_features(measured, Path(args.run), out, noise)
        return
    baseline = _diagnose_baseline(args, measured)
    screen = _screen_scenario(args, baseline)
    from .diagnose.mechanisms import select

    try:
        select(args.candidates, screen or baseline)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    _prepare_out(out)
    from .diagnose.evaluate import Evaluator

    evaluator = Evaluator(out / "cache", workers=args.workers, dask=args.dask)
    if args.run is not None:
        evaluator.adopt(Path(args.run), baseline)
    if args.no_cause:
        status = evaluator.ensure([baseline])
        if status[0]:
            raise RunFailed(f"the baseline run failed: {status[0]} (its finished states are kept in "
                            f"{evaluator.path(baseline)})")
        _diagnose_features(measured, evaluator.path(baseline), out, noise)
        evaluator.close()
        return
    bar = None
    if not args.quiet:
        from tqdm import tqdm

        bar = tqdm(unit="sweep", desc="diagnose")
        evaluator.progress = bar.update
    from .diagnose.pipeline import run_diagnosis
    from .diagnose.report import param_text

    def log(msg: str) -> None:
        if bar is not None:
            bar.set_postfix_str(msg[:40])

    try:
        summ = run_diagnosis(measured, baseline, noise, out, evaluator, screen=screen, candidates=args.candidates,
                             refine=args.refine, max_evals=args.max_evals, masked_pairs=args.masked_pairs,
                             confirm=not args.no_confirm, log=log, baseline_run=args.run)
    except RuntimeError as exc:
        raise RunFailed(f"{_last_line(exc)} (every finished sweep is kept under {out / 'cache'}; rerun to "
                        "resume)") from None
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    finally:
        if bar is not None:
            bar.close()
        evaluator.close()
    t = summ["consistency"]
    print(f"baseline: chi^2 {t['chi2']:.1f} over {t['dof']} values, p = {t['p']:.3g}")
    line = f"verdict: {summ['verdict']}"
    if summ.get("final"):
        f = summ["final"]
        line += f": {f['name']} (" + "; ".join(param_text(p) for p in f["parameters"]) + ")"
    print(line)
    conf = summ.get("extended", {}).get("confirmation")
    if conf and "chi2" in conf:
        print(f"extended model at the final mesh: chi^2 {summ['baseline_final']['chi2']:.1f} -> {conf['chi2']:.1f}")
    print(f"report:   {out / 'diagnosis.md'}")


def _diagnose_features(measured, run: Path, out: Path, noise) -> None:
    from .diagnose.report import diagnose_run

    try:
        result = diagnose_run(measured, run, out, noise)
    except ValueError as exc:  # MeasuredDataError is one
        raise UsageError(str(exc)) from None
    t = result["consistency"]
    print(f"{result['verdict']}: chi^2 {t['chi2']:.1f} over {t['dof']} residuals, p = {t['p']:.3g}")
    worst = sorted((f for f in result["features"] if f["z"] is not None), key=lambda f: -abs(f["z"]))[:3]
    for f in worst:
        unit = "" if f["unit"] == "-" else f" {f['unit']}"
        print(f"{f['name']}: measured {f['measured']:.3g} +- {f['sigma']:.2g}{unit}, model {f['model']:.3g}{unit} "
              f"(z {f['z']:+.1f})")
    print(f"report:   {out / 'diagnosis.md'}")


def _export(args: argparse.Namespace) -> None:
    """``tiknee export [RUN.h5] [--vtk DIR] [--febio FILE.feb]``: ParaView files of a run; the
    knee as an FEBio 4 file. Every input is checked, and the FEBio file made (beside its name),
    before anything is written where the user asked."""
    if args.vtk is None and args.febio is None:
        raise UsageError("nothing to export: give --vtk DIR (with a run file) and/or --febio FILE.feb")
    path = None if args.run is None else Path(args.run)
    if path is None and args.vtk is not None:
        raise UsageError("--vtk needs a run file: tiknee export RUN.h5 --vtk DIR")
    if path is not None and (args.scenario_file is not None or args.element_size is not None):
        raise UsageError("--scenario-file and --element-size are for an export without a run file; the run file "
                         "gives its own scenario")
    if args.scenario_file is not None and args.element_size is not None:
        raise UsageError("--element-size with --scenario-file: the scenario file sets the element size; give one")
    out = None if args.vtk is None else Path(args.vtk)
    if out is not None and out.exists() and not out.is_dir():
        raise UsageError(f"--vtk {out}: is a file; expected a folder")
    feb = None if args.febio is None else Path(args.febio)
    if feb is not None:
        if feb.suffix.lower() != ".feb":
            raise UsageError(f"--febio {feb}: expected a file name ending in .feb")
        if feb.is_dir() or not feb.parent.is_dir():
            raise UsageError(f"--febio {feb}: expected a file in an existing folder")
    if path is not None:
        _check_run_file(path)
    made = None
    if feb is not None:
        scenario = _export_scenario(args, path)
        if not scenario.model.rigid_bones:
            raise UsageError("--febio: the deformable-bone knee cannot be exported yet (FEBio has no counterpart of "
                             "its node ties and its distal-tibia coupling); export the rigid-bone knee "
                             "(docs/interop.md)")
        made = _febio_file(scenario, feb, path, args.febio_law)
    try:
        if out is not None:
            _prepare_out(out)
            from .io.vtk_export import export_vtk

            done = export_vtk(path, out)
            print(f"{len(done['states'])} states, parts (part_id) {', '.join(done['parts'])}")
            print(done["pvd"])
    except BaseException:
        if made is not None:
            made["file"].unlink(missing_ok=True)
        raise
    if made is not None:
        os.replace(made["file"], feb)
        states = ", ".join(f"{t:g} ({m:+g} N m)" for t, m in zip(made["state_times"], scenario.moments_nm))
        print(f"FEBio 4 file: {made['n_nodes']} nodes, {made['n_elements']} elements; states at t = {states}")
        print(feb)


def _febio_file(scenario, feb: Path, run: Path | None, law: str) -> dict:
    """Write the FEBio file of ``scenario`` beside ``feb`` (``FILE.feb.part``, renamed by the
    caller); with a run file, check that the scenario rebuilds the run's mesh."""
    import numpy as np

    from .io.febio_export import FebioExportError
    from .knee.febio import export_knee_febio

    part = feb.with_name(feb.name + ".part")
    try:
        done = export_knee_febio(scenario, part, isotropic=law)
    except FebioExportError as exc:
        part.unlink(missing_ok=True)
        raise UsageError(f"--febio: {exc}") from None
    except BaseException:
        part.unlink(missing_ok=True)
        raise
    if run is not None:
        from .io import RunFile

        mesh = done["mesh"]
        with RunFile(run) as rf:
            same = (rf.nodes.shape == mesh.nodes.shape and np.array_equal(rf.nodes, mesh.nodes)
                    and sorted(rf.parts) == sorted(mesh.blocks)
                    and all(np.array_equal(rf.parts[p][1], mesh.blocks[p].conn) for p in mesh.blocks))
        if not same:
            part.unlink(missing_ok=True)
            raise UsageError(f"{run}: its stored scenario no longer builds the run's mesh (another tiknee "
                             "version?); no FEBio file written")
    return {**done, "file": part}


def _export_scenario(args: argparse.Namespace, run: Path | None):
    """The knee scenario an FEBio export writes: the run file's, the scenario file's, or the
    registered mootanah2014 with --element-size."""
    from . import registry

    if run is not None:
        return _stored_sweep(run, "--febio")
    if args.scenario_file is not None:
        return scenario_from_args(argparse.Namespace(scenario_file=args.scenario_file, scenario="mootanah2014"))
    entry = registry.SCENARIOS["mootanah2014"]
    try:
        return registry.apply_options(argparse.Namespace(field_element_size=args.element_size), entry, entry.cls())
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _stored_sweep(run: Path, what: str):
    """The mootanah2014 scenario stored in a run file (checked: one line if it is not one)."""
    from . import registry
    from .io import RunFile
    from .io.scenario_file import from_data

    _check_run_file(run)
    with RunFile(run) as rf:
        name, stored = rf.meta.get("scenario_name"), rf.meta.get("scenario")
    cls = registry.classes().get(name)
    if cls is None or name != "mootanah2014":
        raise UsageError(f"{run}: a '{name}' run; {what} needs a mootanah2014 varus/valgus sweep")
    try:
        return from_data(cls, stored, f"{run}: /scenario")
    except ValueError as exc:
        raise UsageError(f"{run}: its stored scenario cannot be read ({exc})") from None


def _check_run_file(path: Path) -> None:
    """Open the run file once before anything is written (a bad file: one line, nothing written)."""
    from .io import RunFile, RunFileError

    try:
        with RunFile(path):
            pass
    except RunFileError as exc:
        raise UsageError(str(exc)) from None


def _report(args: argparse.Namespace) -> None:
    from .io import RunFileError

    path = Path(args.run)
    out = Path(args.out) if args.out else path.parent
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: is a file; expected a folder")
    _check_run_file(path)
    _prepare_out(out)
    from .post.report import make_report, run_summary  # matplotlib and pyvista: after the checks

    try:
        report = make_report(path, out)
        lines = run_summary(path)
    except RunFileError as exc:
        raise UsageError(str(exc)) from None
    except (OSError, KeyError) as exc:  # h5py's errors on a damaged file
        raise UsageError(f"{path}: cannot be read as a run file ({exc})") from None
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    for line in lines:
        print(line)
    print(report)


def main(argv: list[str] | None = None) -> int:
    # no Taichi banner on import (the run file records the version)
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "False")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(_scenario_name(argv)).parse_args(argv)
    prog = f"tiknee {args.command}"
    try:
        if args.command == "run":
            run_scenario(args)
        elif args.command == "scenario":
            _scenario_file(args)
        elif args.command == "diagnose":
            _diagnose(args)
        elif args.command == "export":
            _export(args)
        else:
            _report(args)
    except UsageError as exc:
        if args.debug:
            exc.__suppress_context__ = False  # show the error it was made from, too
            raise
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    except RunFailed as exc:
        if args.debug:
            raise
        print(f"{prog}: failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        if args.debug:
            raise
        return 130
    except Exception as exc:  # a fault of tiknee, not of the input: still one line
        if args.debug:
            raise
        print(f"{prog}: internal error: {type(exc).__name__}: {_last_line(exc)} (rerun with --debug "
              "for the traceback, and please report it)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
