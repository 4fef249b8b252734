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


class BackendError(RuntimeError):
    """The Taichi backend asked for is not the one that started (Taichi falls back to the CPU)."""


def init_taichi(backend: str, precision: str = "f64", **options) -> str:
    """Initialise Taichi once, at the application entry point (never at import time), and return
    the architecture that runs (``"x64"``, ``"arm64"``, ``"cuda"``); ``options`` go to ``ti.init``
    (e.g. ``kernel_profiler=True``, ``log_level``).

    Taichi starts on the CPU, with only a warning, when the arch asked for is missing; that would
    run a ``--backend cuda`` job on the CPU and record it as CUDA, so it raises
    :class:`BackendError` instead.
    """
    import taichi as ti

    archs = {"cpu": ti.cpu, "cuda": ti.cuda}
    if backend not in archs:
        raise ValueError(f"backend {backend!r}: expected one of {sorted(archs)}")
    if precision not in ("f64", "f32"):
        raise ValueError(f"precision {precision!r}: expected 'f64' or 'f32'")
    options.setdefault("log_level", ti.WARN)
    ti.init(arch=archs[backend], default_fp=ti.f64 if precision == "f64" else ti.f32, **options)
    running = ti.cfg.arch
    if backend == "cuda" and running != ti.cuda:
        raise BackendError(f"backend 'cuda' was asked for, but Taichi started on {running.name}: it found no usable "
                           "CUDA device or driver and fell back to the CPU. Run on a machine with an NVIDIA GPU and "
                           "its driver, or with --backend cpu.")
    return running.name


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
    model = {}
    if getattr(args, "bones", None) is not None:
        model["rigid_bones"] = args.bones == "rigid"
    if getattr(args, "untuned_ligaments", False):
        model["tuned_ligaments"] = False
    if getattr(args, "horns", None) is not None:
        model["horns_slide"] = args.horns == "slide"
    if model:
        from .knee.model import KneeModelSettings

        kw["model"] = KneeModelSettings(**model)
    return SweepScenario(**kw)


def run_scenario(args: argparse.Namespace) -> Path:
    from .knee.sweep import run_sweep
    from .post.report import make_report

    scenario = scenario_from_args(args)
    out = Path(args.out)
    arch = init_taichi(args.backend, args.precision)
    h5 = run_sweep(scenario, out / "run.h5", resume=args.resume, progress=not args.quiet,
                   metadata={"backend": args.backend, "arch": arch, "precision": args.precision})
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
    r.add_argument("--untuned-ligaments", action="store_true",
                   help="keep Table 4's 0 N m ligament moduli at every moment (the effect of the paper's tuning)")
    r.add_argument("--horns", choices=("slide", "fixed"), default=None,
                   help="meniscal horns slide along the tibial axis (the default, rigid bones) or are fully fixed "
                        "to the tibia")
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
        try:
            run_scenario(args)
        except BackendError as err:
            print(f"tiknee: {err}", file=sys.stderr)
            return 2
    else:
        from .post.report import make_report

        out = Path(args.out) if args.out else Path(args.run).parent
        print(make_report(args.run, out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
