"""The image writer: pages exactly as the gateware writes them."""

import numpy as np
import pytest

from odoscope.host import format as F  # noqa: N812
from odoscope.host.image import pack_data_pages, write_image
from odoscope.host.reader import read_image


def header(n: int = 3, **kw) -> F.SessionHeader:
    return F.SessionHeader(n, 800, (80000.0,) * n, tuple(360.0 * i / n for i in range(n)),
                           0.125, session_id=0xC0FFEE, **kw)


def records(h: F.SessionHeader, count: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rec = np.zeros(count, h.record.dtype)
    rec["sample_index"] = np.arange(count)
    rec["timestamp"] = np.cumsum(rng.integers(1, 10**6, count))
    rec["position"] = np.arange(1, count + 1)
    rec["long"] = rng.integers(-(2**31), 2**31, (count, h.n_odometers))
    rec["imu_roll"] = rng.normal(0, 90, count)
    rec["imu_counter"] = np.arange(count)
    rec["status"] = rng.integers(0, 16, count)
    return rec


def write(tmp_path, h, rec):
    path = tmp_path / "run.img"
    write_image(path, h, rec)
    return path


def test_session_header_round_trips_through_its_page(tmp_path):
    h = header(8, pipe_outer_diameter_m=0.27305, firmware_id=0x01020304)
    path = write(tmp_path, h, records(h, 5))
    back = read_image(path).header
    assert back.n_odometers == 8 and back.session_id == 0xC0FFEE
    assert back.firmware_id == 0x01020304 and back.sampling_distance == 800
    assert back.angle_deg == h.angle_deg
    assert back.odometer_radius_m == pytest.approx(0.125)


def test_unused_slots_are_erased_and_crc_covers_main_area(tmp_path):
    h = header()
    pages = pack_data_pages(h, records(h, 43))
    body_end = 24 + 1 * h.record.size
    assert np.all(pages[1, body_end:2044] == 0xFF)
    assert np.all(pages[:, 2048:] == 0xFF)
    import zlib
    for p in pages:
        assert zlib.crc32(p[:2044].tobytes()) == int.from_bytes(p[2044:2048].tobytes(), "little")
