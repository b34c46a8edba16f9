"""Load a built bitstream into a board: ``make program BOARD=icebreaker|ulx3s``.

``python -m odoscope.rtl.boards.program --board ulx3s`` takes the bitstream ``make
bitstream`` wrote in ``build/bitstream/<board>/`` and runs the first programmer found on
the PATH (or named by ``$OPENFPGALOADER`` / ``$ICEPROG``):

- ``openFPGALoader -b icebreaker <file>.bin`` / ``openFPGALoader -b ulx3s <file>.bit``
  (SRAM: lost at power-off; ``--flash`` writes the configuration flash instead:
  ``openFPGALoader -b <board> -f <file>``);
- for the iCEBreaker also ``iceprog <file>.bin`` (flash) or ``iceprog -S`` (SRAM).

Neither programmer comes from PyPI (Debian: ``apt install openfpgaloader fpga-icestorm``);
this is documented, not needed by the tests.

Ref: docs/boards.md; openFPGALoader and iceprog usage.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

from .resources import BOARDS, board

__all__ = ["ProgramError", "program_command"]


class ProgramError(Exception):
    """No bitstream, or no programmer; the message says what to do."""


def program_command(board_name: str, bitstream: Path, *, flash: bool = False,
                    which: Callable[[str], str | None] = shutil.which,
                    environ: dict[str, str] | None = None) -> list[str]:
    """The command that loads ``bitstream`` into ``board_name`` (SRAM, or the
    configuration flash with ``flash``), with the first programmer ``which`` finds.
    ProgramError when the file is missing or no programmer is found."""
    b = board(board_name)
    env = os.environ if environ is None else environ
    if not Path(bitstream).is_file():
        raise ProgramError(f"no bitstream at {bitstream}: run make bitstream BOARD={b.name}")
    loader = which(env.get("OPENFPGALOADER", "openFPGALoader"))
    if loader:
        return [loader, "-b", b.name, *(["-f"] if flash else []), str(bitstream)]
    if b.family == "ice40":
        iceprog = which(env.get("ICEPROG", "iceprog"))
        if iceprog:
            return [iceprog, *([] if flash else ["-S"]), str(bitstream)]
        raise ProgramError("neither openFPGALoader nor iceprog is installed (Debian: apt "
                           "install openfpgaloader or fpga-icestorm)")
    raise ProgramError("openFPGALoader is not installed (Debian: apt install "
                       "openfpgaloader)")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m odoscope.rtl.boards.program",
                                description=__doc__.splitlines()[0])
    p.add_argument("--board", required=True, choices=sorted(BOARDS))
    p.add_argument("--bitstream", type=Path,
                   help="default: build/bitstream/<board>/odoscope_<board>.bin|.bit")
    p.add_argument("--flash", action="store_true",
                   help="write the configuration flash (kept at power-off)")
    args = p.parse_args(argv)
    b = board(args.board)
    path = args.bitstream or Path("build/bitstream") / b.name / f"odoscope_{b.name}{b.bitstream}"
    try:
        command = program_command(b.name, path, flash=args.flash)
    except ProgramError as e:
        print(f"program: {e}", file=sys.stderr)
        return 1
    print(" ".join(command))
    return subprocess.call(command)


if __name__ == "__main__":
    sys.exit(main())
