"""Command line: ``tiknee run SCENARIO [options]`` and ``tiknee report RUN.h5 [--out DIR]``.

``run`` checks every option and the output folder first (a mistake is refused in a fraction of
a second, before anything is built or written), starts Taichi, runs the scenario into
``OUT/run.h5`` state by state with a progress bar, writes the report next to it and prints a
short summary. ``report`` reads a run file only (no Taichi).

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

SCENARIOS = ("mootanah2014",)

OPTION_OF_FIELD = {"element_size": "--element-size", "moments_nm": "--moments", "tol_force": "--tol-force",
                   "damping": "--damping"}
"""The ``tiknee run`` option that sets each scenario field it can set (errors name the option)."""


class UsageError(Exception):
    """A mistake in the command: exit status 2, one line, nothing built or written."""


class RunFailed(Exception):
    """The run started but could not finish: exit status 1 (what was finished is kept)."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (argparse prints the usage too) and help that shows defaults."""

    def error(self, message: str) -> None:  # noqa: D102 - argparse's hook
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def _scenario_defaults():
    from .knee.scenario import KneeModelSettings, SweepScenario

    return SweepScenario(), KneeModelSettings()


def parse_moments(text: str) -> tuple[float, ...]:
    """``--moments``: comma-separated numbers, N m (argparse type; each must be finite)."""
    items = [t.strip() for t in text.split(",")]
    if not text.strip() or any(not t for t in items):
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated moments in N m, e.g. 0,5,10,-5,-10")
    out = []
    for t in items:
        try:
            out.append(float(t))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: {t!r} is not a number; expected comma-separated moments in "
                                             "N m, e.g. 0,5,10,-5,-10") from None
    return tuple(out)


def scenario_from_args(args: argparse.Namespace):
    """The scenario of ``tiknee run``'s options: the scenario file's (``--scenario-file``) or the
    named scenario's defaults, with the options given on the command line put over them. A value
    the scenario refuses raises :class:`UsageError` naming the option or the file's field."""
    import dataclasses

    from .io.scenario_file import ScenarioFileError, read_scenario
    from .knee.scenario import SCENARIOS as REGISTRY

    path = getattr(args, "scenario_file", None)
    if path is not None:
        try:
            name, base = read_scenario(path, REGISTRY)
        except ScenarioFileError as exc:
            raise UsageError(str(exc)) from None
        if args.scenario not in (None, name):
            raise UsageError(f"--scenario-file {path}: holds scenario {name!r}, but {args.scenario!r} was named")
    else:
        base = REGISTRY[args.scenario or "mootanah2014"]()
    moments = args.moments if isinstance(args.moments, tuple) or args.moments is None else parse_moments(args.moments)
    kw = {}
    if getattr(args, "element_size", None) is not None:
        kw["element_size"] = args.element_size
    if moments is not None:
        kw["moments_nm"] = moments
    if getattr(args, "tol_force", None) is not None:
        kw["tol_force"] = args.tol_force
    if getattr(args, "damping", None) is not None:
        kw["damping"] = args.damping
    model = {}
    if getattr(args, "bones", None) is not None:
        model["rigid_bones"] = args.bones == "rigid"
    if getattr(args, "untuned_ligaments", False):
        model["tuned_ligaments"] = False
    if getattr(args, "horns", None) is not None:
        model["horns_slide"] = args.horns == "slide"
    try:
        if model:
            kw["model"] = dataclasses.replace(base.model, **model)
        return dataclasses.replace(base, **kw) if kw else base
    except ValueError as exc:
        message = str(exc)
        for name, option in OPTION_OF_FIELD.items():
            message = message.replace(f"SweepScenario.{name} = ", f"{option} ")
        raise UsageError(message) from None


def _check_out(args: argparse.Namespace, scenario) -> tuple[Path, int]:
    """Check ``--out``, ``--resume`` and ``--overwrite`` against what is on disk (nothing is
    written); returns the run file and its number of complete states (0 for a new run)."""
    from .io import RunFileError, check_resume

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: is a file; expected a folder (for run.h5, report.md and the figures)")
    h5 = out / "run.h5"
    if args.resume:
        if not h5.exists():
            raise UsageError(f"--resume: nothing to resume, {h5} does not exist; run without --resume to start")
        try:
            done = check_resume(h5, scenario.as_dict(), {"precision": args.precision, "backend": args.backend})
        except RunFileError as exc:
            raise UsageError(str(exc)) from None
        return h5, done
    if h5.exists() and not args.overwrite:
        raise UsageError(f"{h5}: a run is already there; --resume continues it, --overwrite replaces it, "
                         "or choose another --out")
    if h5.is_dir():
        raise UsageError(f"{h5}: is a folder; expected a run file or nothing there")
    base = out
    while not base.exists() and base != base.parent:
        base = base.parent
    if not base.is_dir():
        raise UsageError(f"--out {out}: {base} is a file, so no folder can be made there")
    if not os.access(base, os.W_OK | os.X_OK):
        raise UsageError(f"--out {out}: cannot write in {base} (permission denied)")
    return h5, 0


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


def run_scenario(args: argparse.Namespace) -> Path:
    """``tiknee run``: check, start Taichi, run (or resume) the sweep, report, summarise.

    Raises :class:`UsageError` (before anything is built or written) or :class:`RunFailed`
    (after the states finished before the failure are written and reported)."""
    scenario = scenario_from_args(args)
    h5, done = _check_out(args, scenario)
    planned = len(scenario.moments_nm)
    if done >= planned:  # a finished run resumed: report it, without building the model
        from .post.report import make_report, run_summary

        print(f"{h5}: all {planned} states are already there; nothing to resume", file=sys.stderr)
        report = make_report(h5, h5.parent)
        for line in run_summary(h5):
            print(line)
        print(f"run file: {h5}\nreport:   {report}")
        return h5
    try:
        arch = init_taichi(args.backend, args.precision)
    except BackendError as exc:
        raise UsageError(str(exc)) from None
    _prepare_out(h5.parent)
    from .io import RunFileWriteError, ScenarioMismatchError
    from .knee.sweep import run_sweep
    from .post.report import make_report, run_summary
    from .solver import SolverError

    before = h5.stat().st_mtime_ns if h5.exists() else None

    def settings_beside_the_run() -> None:
        if h5.exists() and h5.stat().st_mtime_ns != before:  # this run wrote it: its settings beside it
            try:
                (h5.parent / "scenario.json").write_text(
                    _scenario_file_text(args, scenario), encoding="utf-8")
            except OSError:  # a full disk: the run file holds the same settings
                pass

    failure = None
    try:
        run_sweep(scenario, h5, resume=args.resume, progress=not args.quiet,
                  metadata={"backend": args.backend, "arch": arch, "precision": args.precision})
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
        n = _count_states(h5)
        print(f"{'' if args.quiet else chr(10)}tiknee run: interrupted; {n} of {planned} states kept in {h5}; "
              "the same command with --resume continues it", file=sys.stderr)
        raise
    except Exception as exc:  # a fault of tiknee's while a state was prepared or recorded
        if args.debug:
            raise
        failure = f"internal error: {type(exc).__name__}: {_last_line(exc)}"
    settings_beside_the_run()
    n = _count_states(h5)
    report, unreported = None, None
    if n:
        try:
            report = make_report(h5, h5.parent, failure=failure)
        except OSError as exc:  # e.g. the disk that stopped the run is still full
            unreported = f"the report could not be written ({exc.strerror or exc})"
        for line in run_summary(h5):
            print(line)
    elif args.overwrite:  # the new run has no state: the old run's report and figures do not describe it
        for name in ("report.md", "fig10_pressure_maps.png", "fig11_normalised.png", "fig12_share.png"):
            (h5.parent / name).unlink(missing_ok=True)
    print(f"run file: {h5}" + (f"\nreport:   {report}" if report else ""))
    if failure or unreported:
        kept = (f"{_states(n)} before it kept" + (" and reported" if report else "")) if n else \
            "no state was finished"
        text = "; ".join(x for x in (failure, kept if failure else None, unreported) if x)
        raise RunFailed(text if str(h5) in text else f"{text} ({h5})")
    return h5


def _states(n: int) -> str:
    return f"{n} state" if n == 1 else f"{n} states"


def _choices(values) -> str:
    return ", ".join(values)


def _add_scenario_options(r: argparse.ArgumentParser) -> None:
    """The options that set scenario fields (``tiknee run`` and ``tiknee scenario``)."""
    sc, model = _scenario_defaults()
    r.add_argument("scenario", nargs="?", choices=SCENARIOS,
                   help=f"the scenario: {_choices(SCENARIOS)} (default: the scenario file's, or mootanah2014)")
    r.add_argument("--scenario-file", metavar="FILE", default=None,
                   help="a scenario file (JSON, as `tiknee scenario` writes it); the options below, where given, "
                        "are put over its settings")
    r.add_argument("--element-size", type=float, default=None, metavar="MM",
                   help=f"cartilage and meniscus element size, mm, 0.2 to 20 (default: {sc.element_size:g})")
    r.add_argument("--moments", type=parse_moments, default=None, metavar="LIST",
                   help="the states' frontal moments, N m, varus positive, comma-separated: 0 first, then "
                        "increasing varus, then decreasing valgus, e.g. 0,5,10,-5,-10 (default: 0 to 15, then "
                        "-1 to -15, in 1 N m steps)")
    r.add_argument("--tol-force", type=float, default=None, metavar="REL",
                   help=f"equilibrium tolerance: residual force relative to the load, > 0 (default: {sc.tol_force:g})")
    r.add_argument("--damping", choices=("kinetic", "adaptive"), default=None,
                   help=f"dynamic-relaxation damping: kinetic (velocity reset at kinetic-energy peaks) or adaptive "
                        f"(mass-proportional, from the lowest mode) (default: {sc.damping})")
    r.add_argument("--bones", choices=("rigid", "deformable"), default=None,
                   help="tibia and fibula as rigid bodies or as deformable T4 bone (default: "
                        f"{'rigid' if model.rigid_bones else 'deformable'})")
    r.add_argument("--untuned-ligaments", action="store_true",
                   help="keep Table 4's 0 N m ligament moduli at every moment (default: moduli tuned per moment, "
                        "as in the paper)")
    r.add_argument("--horns", choices=("slide", "fixed"), default=None,
                   help="meniscal horns slide along the tibial axis or are fully fixed to the tibia (default: "
                        f"{'slide' if model.horns_slide else 'fixed'})")


def build_parser() -> argparse.ArgumentParser:
    """The ``tiknee`` command line: ``run``, ``report RUN.h5`` and ``scenario``."""
    parser = _Parser(prog="tiknee", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    r = sub.add_parser("run", help="run a scenario into OUT/run.h5 and report it",
                       description="Run a scenario into OUT/run.h5 (each state written as it converges), then write "
                                   "OUT/report.md with the figures and print a summary.")
    _add_scenario_options(r)
    r.add_argument("--out", default="output/mootanah2014",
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
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--debug", action="store_true", help="show the Python traceback of an error")
    p = sub.add_parser("report", help="post-process a run file (no Taichi)",
                       description="Write report.md and the figures of a run file (read only; no Taichi).")
    p.add_argument("run", help="the run's HDF5 file, e.g. output/mootanah2014/run.h5")
    p.add_argument("--out", default=None, help="folder for report.md and the figures (default: the run file's folder)")
    p.add_argument("--debug", action="store_true", help="show the Python traceback of an error")
    s = sub.add_parser("scenario", help="write a scenario file (JSON) of a scenario and options",
                       description="Print (or write with --out) the scenario file of a scenario with the options "
                                   "given: every setting, for `tiknee run --scenario-file`.")
    _add_scenario_options(s)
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
    from .knee.scenario import SCENARIOS as REGISTRY

    return next(name for name, cls in REGISTRY.items() if isinstance(scenario, cls))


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
    args = build_parser().parse_args(argv)
    prog = f"tiknee {args.command}"
    try:
        if args.command == "run":
            run_scenario(args)
        elif args.command == "scenario":
            _scenario_file(args)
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
