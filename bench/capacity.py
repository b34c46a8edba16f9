"""Benchmark: kilometres of pipeline one NAND chip holds.

Run by ``make bench``. Prints a markdown table for docs/BENCHMARKS.md. Pure arithmetic
on the flash contract (``odoscope.host.format``): records per page for N odometers,
pages of the chip less the blocks the datasheet allows to be bad, less one session
header page and one session-end page per session, at one record per Sd of travel.

Ref: Micron MT29F4G08ABADA datasheet: 4096 blocks of 64 pages of 2048 + 64 bytes;
     at least 4016 valid blocks over the device's life (NVB), so up to 80 bad.
"""

from __future__ import annotations

import argparse

from odoscope.host import format as fmt

#: Minimum number of valid blocks of the MT29F4G08ABADA (datasheet NVB).
MIN_VALID_BLOCKS = 4016


def capacity_km(n_odometers: int, sd_m: float, geometry: fmt.NandGeometry = fmt.MT29F4G08ABADA,
                valid_blocks: int | None = None, sessions: int = 1) -> float:
    """Kilometres of travel recorded before the flash is full, at one record per
    ``sd_m`` metres, with ``valid_blocks`` good blocks (default: all) and ``sessions``
    sessions (each costs a header page and an end page)."""
    blocks = geometry.blocks if valid_blocks is None else valid_blocks
    pages = blocks * geometry.pages_per_block - 2 * sessions
    rpp = fmt.records_per_page(fmt.record_layout(n_odometers).size)
    return pages * rpp * sd_m / 1000.0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sd-mm", type=float, default=10.0)
    args = p.parse_args(argv)
    sd = args.sd_mm / 1000.0
    g = fmt.MT29F4G08ABADA
    print(f"### Capacity of one {g.blocks * g.pages_per_block * g.page_size * 8 / 2**30:.0f} "
          f"Gbit chip at Sd = {args.sd_mm:g} mm\n")
    print("| odometers | record | records/page | km, all blocks good | km, 80 bad blocks |")
    print("| ---: | ---: | ---: | ---: | ---: |")
    for n in (3, 4, 8, 16):
        size = fmt.record_layout(n).size
        print(f"| {n} | {size} B | {fmt.records_per_page(size)} | {capacity_km(n, sd):.1f} | "
              f"{capacity_km(n, sd, valid_blocks=MIN_VALID_BLOCKS):.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
