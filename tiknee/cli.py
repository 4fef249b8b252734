"""Command line: ``tiknee run SCENARIO [options]`` and ``tiknee report RUN.h5 [--out DIR]``.

``run`` initialises Taichi (CPU by default, ``--backend cuda`` where a GPU is present), runs the
scenario into ``OUT/run.h5`` with a progress bar over states and the live residual, and writes
the report next to it. ``report`` reads a run file only (no Taichi).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

SCENARIOS = ("mootanah2014",)


def init_taichi(backend: str, precision: str = "f64", **options) -> None:
    """Initialise Taichi once, at the application entry point (never at import time); ``options``
    go to ``ti.init`` (e.g. ``kernel_profiler=True``)."""
    import taichi as ti

    arch = {"cpu": ti.cpu, "cuda": ti.cuda}[backend]
    ti.init(arch=arch, default_fp=ti.f64 if precision == "f64" else ti.f32, log_level=ti.WARN, **options)


def scenario_from_args(args: argparse.Namespace):
    """The :class:`~tiknee.knee.sweep.SweepScenario` of ``tiknee run``'s options (unset ones: the scenario's defaults)."""
    from .knee.sweep import SweepScenario

    moments = tuple(float(m) for m in args.moments.split(",")) if args.moments else None
    kw = {"element_size": args.element_size}
    if moments is not None:
        kw["moments_nm"] = moments
    if getattr(args, "tol_force", None) is not None:
        kw["tol_force"] = args.tol_force
    if getattr(args, "damping", None) is not None:
        kw["damping"] = args.damping
    if getattr(args, "bones", None) is not None:
        from .knee.model import KneeModelSettings

        kw["model"] = KneeModelSettings(rigid_bones=args.bones == "rigid")
    return SweepScenario(**kw)


def run_scenario(args: argparse.Namespace) -> Path:
    from .knee.sweep import run_sweep
    from .post.report import make_report

    scenario = scenario_from_args(args)
    out = Path(args.out)
    init_taichi(args.backend, args.precision)
    h5 = run_sweep(scenario, out / "run.h5", resume=args.resume, progress=not args.quiet,
                   metadata={"backend": args.backend, "precision": args.precision})
    report = make_report(h5, out)
    print(f"run file: {h5}\nreport:   {report}")
    return h5


def build_parser() -> argparse.ArgumentParser:
    """The ``tiknee`` command line: ``run SCENARIO [options]`` and ``report RUN.h5``."""
    parser = argparse.ArgumentParser(prog="tiknee", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a scenario")
    r.add_argument("scenario", choices=SCENARIOS)
    r.add_argument("--out", default="output/mootanah2014", help="output folder (run.h5, report.md, figures)")
    r.add_argument("--element-size", type=float, default=1.0, help="cartilage and meniscus element size, mm")
    r.add_argument("--moments", default=None, help="comma-separated moments in N m (default: 0..15, -1..-15)")
    r.add_argument("--resume", action="store_true", help="continue an interrupted run from its last state")
    r.add_argument("--tol-force", type=float, default=None,
                   help="equilibrium tolerance on the residual force norm, relative to the load (default: the scenario's)")
    r.add_argument("--damping", choices=("kinetic", "adaptive"), default=None,
                   help="dynamic-relaxation damping scheme (default: the scenario's, kinetic)")
    r.add_argument("--bones", choices=("rigid", "deformable"), default=None,
                   help="tibia and fibula rigid bodies or deformable T4 bone (default: the scenario's, rigid)")
    r.add_argument("--backend", choices=("cpu", "cuda"), default="cpu")
    r.add_argument("--precision", choices=("f64", "f32"), default="f64")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    p = sub.add_parser("report", help="post-process a run file (no Taichi)")
    p.add_argument("run", help="the run's HDF5 file")
    p.add_argument("--out", default=None, help="folder for report.md and figures (default: the file's folder)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "run":
        run_scenario(args)
    else:
        from .post.report import make_report

        out = Path(args.out) if args.out else Path(args.run).parent
        print(make_report(args.run, out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
