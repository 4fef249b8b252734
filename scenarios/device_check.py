"""The checks to run at once when a CUDA device is lent, in at most about 8 minutes, into one JSON.

1. the fast test lane on the CUDA backend (``TIKNEE_TEST_BACKEND=cuda``, one process: the tests
   that start their own processes run those on the CPU, as a user's ``tiknee`` would by default);
2. the element benchmark (``scenarios/bench_elements.py --quick --arch cuda``);
3. the main job on CUDA (``tiknee run mootanah2014 --backend cuda``) and its figures against the
   CPU's printed ones (normalised force FSE, lift-off, medial share), read from the summary.

Each part has its own time limit and a part that runs out is recorded as such; the JSON is
written after every part, so whatever finished comes back. ``--backend cpu`` runs the same
script on the CPU (a dry run of the script itself, with smaller limits where asked).

    python scenarios/device_check.py --out $OUT          # on the device machine
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LIMITS_S = {"tests": 200, "bench": 100, "main_job": 200}


def _run(cmd: list[str], limit_s: float, env: dict | None = None) -> dict:
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=limit_s,
                              env={**os.environ, **(env or {})})
        out = {"exit": proc.returncode, "stdout_tail": proc.stdout[-4000:], "stderr_tail": proc.stderr[-2000:]}
    except subprocess.TimeoutExpired as exc:
        out = {"exit": None, "timed_out_s": limit_s,
               "stdout_tail": (exc.stdout or b"")[-4000:].decode(errors="replace") if isinstance(exc.stdout, bytes)
               else (exc.stdout or "")[-4000:]}
    out["wall_s"] = time.perf_counter() - t0
    out["command"] = " ".join(cmd)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("output/device_check"))
    p.add_argument("--backend", choices=("cuda", "cpu"), default="cuda")
    p.add_argument("--parts", default="tests,bench,main_job", help="comma-separated subset of tests,bench,main_job")
    p.add_argument("--scale", type=float, default=1.0, help="multiply every part's time limit")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    record = {"backend": args.backend, "limits_s": {k: v * args.scale for k, v in LIMITS_S.items()}, "parts": {}}
    py = sys.executable
    result = args.out / "device_check.json"
    for part in [x.strip() for x in args.parts.split(",") if x.strip()]:
        limit = LIMITS_S[part] * args.scale
        if part == "tests":
            res = _run([py, "-m", "pytest", "-q", "-m", "not slow", "-n", "0", "-x", "-p", "no:cacheprovider"], limit,
                       env={"TIKNEE_TEST_BACKEND": args.backend})
            m = re.search(r"(\d+) passed", res.get("stdout_tail", ""))
            res["passed"] = int(m.group(1)) if m else 0
            res["failed"] = bool(re.search(r"\d+ failed|error", res.get("stdout_tail", "")))
        elif part == "bench":
            res = _run([py, "scenarios/bench_elements.py", "--quick", "--arch", args.backend, "--out",
                        str(args.out / "bench")], limit)
        elif part == "main_job":
            res = _run([py, "-m", "tiknee.cli", "run", "mootanah2014", "--backend", args.backend, "--quiet",
                        "--overwrite", "--out", str(args.out / "main_job")], limit)
            text = res.get("stdout_tail", "")
            res["summary"] = [ln for ln in text.splitlines() if ln.startswith(("FSE", "lift-off", "Medial share",
                                                                             "states"))]
            res["same_figures_as_cpu"] = all(s in text for s in (
                "normalised force 5.5 / 11.4", "varus 7.55 N m", "valgus 7.58 N m", "tiknee 51.0 %"))
        else:
            raise SystemExit(f"--parts: {part!r} is not one of {', '.join(LIMITS_S)}")
        record["parts"][part] = res
        result.write_text(json.dumps(record, indent=2) + "\n")
        print(f"{part}: exit {res.get('exit')}, {res['wall_s']:.0f} s", flush=True)
    print(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
