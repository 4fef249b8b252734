"""tiknee against FEBio 4 on the bonded-layer indentation, side by side: whole-process times.

Physics: ``scenarios/verify_hertz.py --layer`` (a rigid sphere, R 20 mm, pressed by 100 N on a
2 mm layer bonded to a rigid base; quarter model), here with St Venant-Kirchhoff (FEBio's
``isotropic elastic``, the same law) and nu = 0.45 by default, so that both codes solve the same
problem. FEBio gets the file ``tiknee.io.write_febio`` writes from the same mesh (static, BFGS,
Pardiso, frictionless ``sliding-elastic`` augmented-Lagrangian contact), plus a log of the rigid
sphere's z position and reaction. FEBio presses the sphere to the indentation tiknee found
(displacement control; :func:`write_feb` says why), so the answers compared are FEBio's
reaction there against tiknee's 25 N (the quarter of 100 N).

Each round runs, for every element size, tiknee and then FEBio as separate processes (tiknee:
this script as its own child; FEBio: the given ``febio4``), both on ``--threads`` threads
(Taichi's ``cpu_max_num_threads``; ``OMP_NUM_THREADS`` for FEBio), and times each whole process
from start to exit. The child also reports its build, the time spent in the largest-frequency
estimates of the time step (``Model._max_frequency``), the solve and the increments. A FEBio
run without FEBio's normal termination shows as "-" and stays out of the medians.

Output: OUT/bench_febio_layer.json (every run), and the table on stdout (medians over rounds).
Without ``--febio`` only tiknee runs (the FEBio columns stay empty).

Run: python scenarios/bench_febio_layer.py [--h-min 0.35,0.25] [--nu 0.45] [--rounds 3]
[--febio PATH/febio4] [--threads 2] [--formulation h8|h8r] [--contact-tolerance 0.2]
[--out output/bench_febio_layer]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

HERE = Path(__file__).resolve().parent


def write_feb(path: Path, h_min: float, nu: float, indentation: float, contact_tolerance: float) -> dict:
    """The layer problem as an FEBio file, the sphere pressed to ``indentation`` (mm) rather than
    by its force, with a log of its z position and reaction. (Pressed by a force, the sphere
    starts 1e-3 mm above the layer with no stiffness in z: FEBio's first Newton step sends it
    off, 1347 negative Jacobians. Displacement control is how an FEBio user would pose it; the
    reaction at tiknee's indentation against tiknee's 25 N is the cross-check.)"""
    import numpy as np

    sys.path.insert(0, str(HERE))
    import verify_hertz

    from tiknee.io.febio_export import LoadProgram, write_febio

    parts = verify_hertz.setup(h_min=h_min, layer=2.0, nu=nu, law="svk")
    parts.pop("formulations")  # FEBio writes hex8 (tiknee's H8R has no FEBio counterpart)
    program = LoadProgram(times=np.array([1.0]), body_force={"sphere": np.array([[0.0, 0.0, -verify_hertz.FORCE / 4]])})
    info = write_febio(path, parts.pop("mesh"), parts.pop("materials"), program, **parts,
                       comment=f"bonded layer, h_min {h_min} mm, nu {nu}")
    tree = ET.parse(path)
    root = tree.getroot()
    rigid = [m.get("id") for m in root.iter("material") if m.get("type") == "rigid body"]
    section = root.find("Rigid")
    load = section.find("rigid_load")
    section.remove(load)
    bc = ET.SubElement(section, "rigid_bc", name="press sphere", type="rigid_displacement")
    ET.SubElement(bc, "rb").text = load.find("rb").text
    ET.SubElement(bc, "dof").text = "z"
    # the force's load curve runs 0 -> -F/4; scaled so that it ends at the indentation plus the gap
    scale = (indentation + verify_hertz.GAP) / (verify_hertz.FORCE / 4)
    ET.SubElement(bc, "value", lc=load.find("value").get("lc")).text = repr(scale)
    ET.SubElement(bc, "relative").text = "0"
    root.find("Contact/contact/tolerance").text = repr(contact_tolerance)
    out = root.find("Output")
    log = ET.SubElement(out, "logfile")
    rec = ET.SubElement(log, "rigid_body_data", data="z;Fz", file=path.with_suffix(".rigid.txt").name)
    rec.text = rigid[0]
    ET.indent(root, space=" ")
    tree.write(path, encoding="ISO-8859-1", xml_declaration=True)
    return {"file": str(path), "elements": info["n_elements"], "nodes": info["n_nodes"]}


def child(h_min: float, nu: float, threads: int, formulation: str) -> None:
    """One tiknee run (a separate process), its figures as one JSON line on stdout."""
    from tiknee.runtime import init_taichi

    init_taichi("cpu", cpu_max_num_threads=threads)
    from tiknee.solver import model as model_module

    spent = [0.0, 0]
    products = []  # the seconds of each force product the build's estimates take
    original, product = model_module.Model._max_frequency, model_module.Model.internal_force_np

    def timed(self, *args, **kw):
        t = time.perf_counter()
        try:
            return original(self, *args, **kw)
        finally:
            spent[0] += time.perf_counter() - t
            spent[1] += 1

    def timed_product(self, *args, **kw):
        t = time.perf_counter()
        try:
            return product(self, *args, **kw)
        finally:
            if getattr(self, "time_step", None) is None:  # during the build
                products.append(time.perf_counter() - t)

    model_module.Model._max_frequency = timed
    model_module.Model.internal_force_np = timed_product
    sys.path.insert(0, str(HERE))
    import verify_hertz

    out = verify_hertz.run(layer=2.0, h_min=h_min, nu=nu, law="svk", formulation=formulation)
    # the first product loads the element kernels (Taichi's offline cache), which the solve would do otherwise
    out.update(dt_estimate_s=spent[0], dt_estimates=spent[1], dt_estimate_products=len(products),
               first_product_s=products[0] if products else 0.0)
    print("RESULT " + json.dumps({k: v for k, v in out.items() if not isinstance(v, list)}))


def run_tiknee(h_min: float, nu: float, threads: int, formulation: str) -> dict:
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", str(h_min), "--nu", str(nu),
                           "--threads", str(threads), "--formulation", formulation], capture_output=True, text=True)
    wall = time.perf_counter() - t
    line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")]
    if proc.returncode or not line:
        raise RuntimeError(f"tiknee child failed ({proc.returncode}): {proc.stderr[-800:]}")
    return {"process_s": wall, **json.loads(line[-1][7:])}


def run_febio(febio: str, feb: Path, threads: int) -> dict:
    rigid, log = feb.with_suffix(".rigid.txt"), feb.with_suffix(".log")
    rigid.unlink(missing_ok=True)
    log.unlink(missing_ok=True)  # a run that dies early must not read the last round's
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    t = time.perf_counter()
    proc = subprocess.run([febio, "-i", feb.name, "-silent"], cwd=feb.parent, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t
    text = log.read_text(errors="replace") if log.exists() else proc.stdout
    normal = "N O R M A L   T E R M I N A T I O N" in text
    z = fz = None
    if rigid.exists():
        rows = [r.split() for r in rigid.read_text().splitlines() if r.strip() and not r.startswith("*")]
        if rows:
            z, fz = float(rows[-1][1]), float(rows[-1][2])
    iters = re.findall(r"Total number of equilibrium iterations[.\s:]+(\d+)", text)
    return {"process_s": wall, "normal_termination": normal, "exit": proc.returncode,
            "equilibrium_iterations": int(iters[-1]) if iters else None, "rigid_z": z, "reaction_fz": fz}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--h-min", default="0.35,0.25", help="element sizes under the contact, mm (comma-separated)")
    ap.add_argument("--nu", type=float, default=0.45)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--febio", default=None, help="the febio4 executable (none: tiknee only)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--contact-tolerance", type=float, default=0.2,
                    help="FEBio's augmented-Lagrangian tolerance (tiknee export writes 0.2; 0.01 brings its reaction "
                         "within 1 %% of tiknee's, 0.2 leaves it 2.4-2.9 %% low)")
    ap.add_argument("--formulation", default="h8", choices=["h8", "h8r"],
                    help="tiknee's hexahedra: h8 (F-bar; FEBio's hex8 is fully integrated) or h8r (uniform strain)")
    ap.add_argument("--out", default="output/bench_febio_layer")
    ap.add_argument("--child", type=float, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child is not None:
        child(args.child, args.nu, args.threads, args.formulation)
        return {}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sizes = [float(x) for x in args.h_min.split(",")]
    files = {}
    record = {"nu": args.nu, "threads": args.threads, "febio": args.febio, "formulation": args.formulation,
              "contact_tolerance": args.contact_tolerance,
              "files": files, "runs": []}
    for r in range(args.rounds):
        for h in sizes:
            row = {"round": r, "h_min": h, "tiknee": run_tiknee(h, args.nu, args.threads, args.formulation)}
            if h not in files:  # FEBio pressed to tiknee's first indentation at this size
                files[h] = write_feb(out / f"layer_{h:g}.feb", h, args.nu, row["tiknee"]["indentation"],
                                     args.contact_tolerance)
            if args.febio:
                row["febio"] = run_febio(args.febio, Path(files[h]["file"]), args.threads)
            record["runs"].append(row)
            print(json.dumps(row), flush=True)
            (out / "bench_febio_layer.json").write_text(json.dumps(record, indent=2))
    print("\n| h_min | elements | tiknee process s | build s | dt estimates s (products; first product, the kernel "
          "load) | increments | FEBio process s | FEBio iterations | FEBio reaction at tiknee's indentation, N "
          "(tiknee 25) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for h in sizes:
        rows = [x for x in record["runs"] if x["h_min"] == h]
        t = [x["tiknee"] for x in rows]
        f = [x["febio"] for x in rows if "febio" in x and x["febio"]["normal_termination"]]  # failed runs: "-"
        fe = f"{statistics.median(x['process_s'] for x in f):.1f}" if f else "-"
        fz = "-" if not f or f[-1]["reaction_fz"] is None else f"{abs(f[-1]['reaction_fz']):.3f}"
        its = "-" if not f else str(f[-1]["equilibrium_iterations"])
        med = {k: statistics.median(x[k] for x in t) for k in ("process_s", "build_s", "dt_estimate_s",
                                                                "first_product_s")}
        print(f"| {h:g} | {files[h]['elements']} | {med['process_s']:.1f} | {med['build_s']:.1f} | "
              f"{med['dt_estimate_s']:.2f} ({t[-1]['dt_estimate_products']}; {med['first_product_s']:.2f}) | "
              f"{t[-1]['steps']} | {fe} | {its} | {fz} |")
    return record


if __name__ == "__main__":
    main()
