"""``tiknee run passive_flexion``, as a script: the scenario is :mod:`tiknee.studies.passive_flexion` (its docstring
says what it computes and writes); the options are ``tiknee run passive_flexion --help``'s."""

from __future__ import annotations

import sys

from tiknee.cli import main as tiknee_main


def main(argv: list[str] | None = None) -> int:
    return tiknee_main(["run", "passive_flexion", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
