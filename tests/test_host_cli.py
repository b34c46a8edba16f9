"""The odoscope command line: what a user types, what a user sees."""

import json
import subprocess
import sys

import numpy as np
import pytest

from odoscope.host import format as fmt
from odoscope.host.cli import main
from odoscope.host.image import write_image


def small_image(tmp_path, count=100):
    h = fmt.SessionHeader(3, 800, (80000.0,) * 3, (0, 120, 240), 0.1365, session_id=0xAB)
    rec = np.zeros(count, h.record.dtype)
    rec["sample_index"] = np.arange(count)
    rec["position"] = np.arange(1, count + 1)
    rec["long"] = np.arange(1, count + 1)[:, None] * 800
    path = tmp_path / "small.img"
    write_image(path, h, rec)
    return path


def test_info_prints_header_and_report(tmp_path, capsys):
    assert main(["info", str(small_image(tmp_path))]) == 0
    out = capsys.readouterr().out
    assert "session 0x000000AB" in out
    assert "odometers: 3" in out
    assert "100 records" in out and "0 bad" in out
    assert "CntS distance: 1.000 m" in out


def test_info_json_lists_bad_pages(tmp_path, capsys):
    path = small_image(tmp_path)
    data = bytearray(path.read_bytes())
    for k in range(30, 60):  # beyond the ECC
        data[fmt.PAGE_SIZE + k] ^= 0xFF
    path.write_bytes(bytes(data))
    assert main(["info", "--json", str(path)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["bad_pages"][0]["page"] == 1
    assert report["bad_pages"][0]["cause"].startswith("uncorrectable ECC errors")
    assert report["records"] == 100 - 42


@pytest.mark.parametrize("argv, message", [
    (["info", "nothere.img"], "nothere.img: cannot read"),
    (["analyze", "nothere.img"], "nothere.img: cannot read"),
    (["simulate", "--laps", "0"], "--laps must be at least 1, not 0"),
    (["simulate", "--engine", "fpga"], "unknown engine 'fpga'"),
    (["simulate", "--sampling-mm", "0.1"], "--sampling-mm must be in 1..1000 mm"),
])
def test_user_mistakes_give_one_line_errors(tmp_path, monkeypatch, capsys, argv, message):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("odoscope: error: ") and message in err
    assert "Traceback" not in err and err.count("\n") == 1


def test_garbage_image_is_an_error_not_a_traceback(tmp_path):
    path = tmp_path / "junk.img"
    path.write_bytes(np.random.default_rng(1).bytes(fmt.PAGE_SIZE * 2 + 5))
    proc = subprocess.run([sys.executable, "-m", "odoscope.host.cli", "info", str(path)],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "no intact session header and no intact data page" in proc.stderr
    assert "Traceback" not in proc.stderr
