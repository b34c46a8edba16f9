"""The odoscope command line: what a user types, what a user sees."""

import contextlib
import io
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from odoscope.host import format as fmt
from odoscope.host import protocol
from odoscope.host.cli import main
from odoscope.host.image import FlashImage, finish_pages, pack_data_pages, write_image

HEADER = fmt.SessionHeader(3, 800, (80000.0,) * 3, (0, 120, 240), 0.1365, session_id=0xAB)


def small_records(count=100, h=HEADER):
    rec = np.zeros(count, h.record.dtype)
    rec["sample_index"] = np.arange(count)
    rec["position"] = np.arange(1, count + 1)
    rec["long"] = np.arange(1, count + 1)[:, None] * 800
    return rec


def small_image(tmp_path, count=100):
    path = tmp_path / "small.img"
    write_image(path, HEADER, small_records(count))
    return path


def run_cli(*argv):
    return subprocess.run([sys.executable, "-m", "odoscope.host.cli", *map(str, argv)],
                          capture_output=True, text=True)


def image_with_header_values(tmp_path, **values):
    """A valid image whose session header page holds ``values`` (CRC and ECC valid)."""
    raw = HEADER.pack()
    for k, v in values.items():
        raw[k] = v
    page = np.full(fmt.PAGE_SIZE, 0xFF, np.uint8)
    page[: fmt.SESSION_HEADER.size] = np.frombuffer(raw.tobytes(), np.uint8)
    path = tmp_path / "hdr.img"
    path.write_bytes(finish_pages(page).tobytes()
                     + pack_data_pages(HEADER, small_records()).tobytes())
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
    data[2 * fmt.PAGE_SIZE + 700] ^= 0x81  # within it
    path.write_bytes(bytes(data))
    assert main(["info", "--json", str(path)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["bad_pages"][0]["page"] == 1
    assert report["bad_pages"][0]["cause"].startswith("uncorrectable ECC errors")
    assert report["records"] == 100 - 42
    assert report["ecc"] == {"corrected_bits": 2, "corrected_sectors": 1,
                             "uncorrectable_sectors": 1, "erased_bitflips": 0}
    assert report["problems"] == {"ecc": {"pages": 1, "runs": 1, "first": 1, "last": 1}}
    assert report["layout"] == "raw" and report["bad_blocks"] == 0
    assert [s["session_id"] for s in report["sessions"]] == [0xAB]
    assert report["sessions"][0]["missing_ranges"] == [[0, 0]]


def flash_with_sessions(tmp_path):
    """Block 0 factory bad; a complete session, then one cut by power loss."""
    flash = FlashImage(fmt.NandGeometry(blocks=4), factory_bad_blocks=[0])
    a = flash.append_session(HEADER, small_records(100))
    b = flash.append_session(HEADER, small_records(200), power_loss_at=4)
    path = tmp_path / "flash.img"
    flash.dump(path, whole_chip=True)
    return path, a, b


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
    proc = run_cli("info", path)
    assert proc.returncode == 2
    assert "no intact session header and no intact data page" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_info_lists_every_session_ecc_and_bad_blocks(tmp_path, capsys):
    path, _, b = flash_with_sessions(tmp_path)
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    # a whole chip is a multiple of both page sizes: the content tells
    assert "raw layout (2112-byte pages with spare area; among the first pages, 9 are intact " \
        "as 2112-byte pages, 1 as 2048-byte pages)" in out
    assert "bad blocks: 1 skipped" in out
    assert "* session 0x00000040: pages 64..68, 3 data pages, 100 records, samples 0..99; " \
        "end page: 3 data pages, 100 samples, 100 records written" in out
    assert "  session 0x00000045: pages 69..72, 3 data pages, 126 records, samples 0..125; " \
        "no end page (power loss?), torn page 73" in out
    assert "chosen: session 0x00000040 (the last complete session of 2)" in out
    assert "1 torn page (program cut by power loss?) (page 73)" in out
    assert main(["info", "--session", "0x45", str(path)]) == 0
    assert "chosen: session 0x00000045 (as asked)" in capsys.readouterr().out
    assert main(["info", "--json", "--session", str(b.session_id), str(path)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["session_id"] == 0x45 and report["records"] == 126
    assert report["sessions"][1]["end"] is None and report["sessions"][1]["torn_page"] == 73
    assert report["sessions"][0]["end"]["records_written"] == 100


def test_analyze_decodes_the_chosen_session(tmp_path, capsys):
    path, _, _ = flash_with_sessions(tmp_path)
    out = tmp_path / "out"
    assert main(["analyze", "--no-truth", "--no-progress", "--session", "0x00000045", "-o",
                 str(out), str(path)]) == 0
    text = capsys.readouterr().out
    assert text.startswith("256 pages: 2 header, 6 data, 1 end, 182 erased, 1 bad; session "
                           "0x00000045: 3 data pages, 126 records\nsession 0x00000045 (as "
                           "asked)\n")
    assert json.loads((out / "report.json").read_text())["decode"]["records"] == 126
    assert main(["analyze", "--session", "0x99", str(path)]) == 2
    err = capsys.readouterr().err
    assert err == ("odoscope: error: no session 0x00000099 in this image (sessions: "
                   "0x00000040, 0x00000045)\n")


def test_layout_option_is_obeyed_and_reported(tmp_path, capsys):
    path = tmp_path / "data.img"
    write_image(path, HEADER, small_records(), layout="data")
    assert main(["info", str(path)]) == 0
    assert "data layout (2048-byte pages without spare area; the file size is a multiple " \
        "of 2048 bytes, not of 2112)" in capsys.readouterr().out
    assert main(["info", "--layout", "data", str(path)]) == 0
    assert "; as asked)" in capsys.readouterr().out


def test_full_ecc_counts_flips_in_pages_that_match_their_crc(tmp_path, capsys):
    path = small_image(tmp_path)
    data = bytearray(path.read_bytes())
    data[fmt.PAGE_SIZE + 2060] ^= 0x11  # parity bits only: the main area is intact
    path.write_bytes(bytes(data))
    assert main(["info", str(path)]) == 0
    assert "ECC: 0 bits corrected" in capsys.readouterr().out
    assert main(["info", "--full-ecc", str(path)]) == 0
    assert "ECC: 2 bits corrected in 1 sector, 0 uncorrectable sectors" in \
        capsys.readouterr().out


def test_header_with_clock_zero_is_reported_not_a_traceback(tmp_path):
    path = image_with_header_values(tmp_path, clock_hz=0)
    proc = run_cli("info", path)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr
    assert "session header: none intact (calibration unknown): page 0: session header: " \
        "clock_hz must be in 1..4294967295 Hz, not 0" in proc.stdout
    assert "100 records" in proc.stdout
    proc = run_cli("analyze", "--no-progress", path)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert "has no intact session header (page 0: session header: clock_hz must be" \
        in proc.stderr


@pytest.mark.parametrize("values, field", [
    ({"counts_per_m": [np.nan] * 16}, "counts_per_m[0] must be a finite number, not nan"),
    ({"angle_deg": [0.0, np.inf] + [0.0] * 14}, "angle_deg[1] must be a finite number, not inf"),
    ({"odometer_radius_m": -np.inf}, "odometer_radius_m must be a finite number, not -inf"),
])
def test_nan_or_infinite_calibration_gives_valid_json_and_one_line_errors(tmp_path, capsys,
                                                                          values, field):
    path = image_with_header_values(tmp_path, **values)
    assert main(["info", "--json", str(path)]) == 0

    def refuse(name):
        raise ValueError(f"invalid JSON constant {name}")

    report = json.loads(capsys.readouterr().out, parse_constant=refuse)
    assert report["header"] is None and report["records"] == 100
    assert report["bad_pages"] == [{"page": 0, "cause": f"session header: {field}",
                                    "key": "header"}]
    assert main(["analyze", "--no-progress", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and field in err


# --------------------------------------------------------------------------- device


@pytest.fixture
def logger(request):
    """A reference logger (3 odometers, 8 blocks, or as many as the test's indirect
    parameter) served on a pty: (model, port)."""
    from odoscope.sim.device_model import DeviceModel
    from odoscope.sim.pty_bridge import PtyBridge

    model = DeviceModel(3, geometry=fmt.NandGeometry(blocks=getattr(request, "param", 8)))
    with PtyBridge() as bridge:
        bridge.serve(model)
        yield model, bridge.port
    assert bridge.error is None


def device(port, *argv):
    return main(["device", *map(str, argv), "--port", port, "--timeout", "0.3"])


def test_device_session_configure_arm_stop_status_download(logger, tmp_path, capsys):
    model, port = logger
    assert device(port, "info") == 0
    out = capsys.readouterr().out
    assert "protocol 1" in out and "3 odometers" in out and "8 blocks of 64 pages" in out
    assert device(port, "config", "--set", "sd=400", "--set", "counts_per_m_0=80123.5",
                  "--set", "ENABLE_MASK=0x5") == 0
    out = capsys.readouterr().out
    assert out.startswith("wrote 3 registers\n")
    lines = dict(line.split()[:2] for line in out.splitlines()[1:])
    assert lines["sampling_distance"] == "400" and lines["counts_per_m_0"] == "80123.5"
    assert lines["enable_mask"] == "5" and lines["odometer_radius"] == "0.1365"
    assert device(port, "arm") == 0
    assert capsys.readouterr().out.startswith("armed: session 0x00000000 logging (LOGGING)")
    rec = small_records(500, model.header)
    rec["status"] = fmt.Status.IMU_STALE
    model.log(rec)
    assert device(port, "stop") == 0
    assert capsys.readouterr().out.startswith("stopped: session 0x00000000, 500 records in "
                                              "12 data pages, 0 lost")
    assert device(port, "status") == 0
    out = capsys.readouterr().out
    assert out.startswith("state: IDLE; flags: HEADER_WRITTEN\n")
    assert device(port, "status", "--json") == 0
    st = json.loads(capsys.readouterr().out)
    assert (st["state"], st["records"], st["append_row"]) == ("IDLE", 500, 14)
    img = tmp_path / "run.img"
    assert device(port, "download", "-o", img) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"wrote {img}: rows 0..63, 0.14 MB; 64 pages in ")
    assert out.rstrip().endswith(f"decode with: odoscope info {img}")
    assert img.read_bytes() == model.flash.tobytes(whole_chip=True)[: 64 * fmt.PAGE_SIZE]
    assert main(["info", str(img)]) == 0
    out = capsys.readouterr().out
    assert "500 records" in out and "sampling distance: 400 counts" in out
    assert "counts per metre: 80123.5, 80000, 80000" in out
    assert main(["analyze", str(img), "--no-progress", "-o", str(tmp_path / "a")]) == 0


def test_device_refusals_and_user_mistakes(logger, tmp_path, capsys):
    model, port = logger
    cases = [
        (("stop",), 1, f"odoscope: error: {port}: STOP refused: NOT_LOGGING (no session is "
         "logging)"),
        (("config", "--set", "sd=0"), 2, "odoscope: error: --set: sampling_distance = 0 is "
         "outside its range (1..524287)"),
        (("config", "--set", "sd=ten"), 2, "odoscope: error: --set 'sd=ten': 'ten' is not "
         "an integer"),
        (("config", "--set", "counts_per_m_9=1"), 2, "odoscope: error: --set "
         "'counts_per_m_9=1': no register 'counts_per_m_9' (registers: sampling_distance, "),
        (("config", "--set", "sd"), 2, "odoscope: error: --set 'sd': expected NAME=VALUE "
         "(e.g. sd=800)"),
        (("erase",), 2, "odoscope: error: erase wipes every session on the logger's flash; "
         "add --yes to confirm"),
    ]
    for argv, code, message in cases:
        assert device(port, *argv) == code, argv
        err = capsys.readouterr().err
        assert err.startswith(message) and err.count("\n") == 1, err
    assert model.values == {r.name: r.reset for r in model.registers}
    assert device(port, "arm") == 0
    assert device(port, "arm") == 1
    assert capsys.readouterr().err == (f"odoscope: error: {port}: ARM refused: BUSY (a "
                                       "session is logging or finishing, or an erase runs)\n")
    assert device(port, "erase", "--yes") == 1
    assert "ERASE_ALL refused: BUSY" in capsys.readouterr().err
    assert device(port, "stop") == 0
    assert device(port, "erase", "--yes") == 0
    assert capsys.readouterr().out.endswith("erased: 0 bad blocks; the next session starts "
                                            "at row 0\n")
    assert device(port, "download", "-o", tmp_path / "no" / "such" / "dir.img") == 1
    assert "cannot write: No such file or directory" in capsys.readouterr().err


def test_device_download_resume_all(logger, tmp_path, capsys):
    model, port = logger
    assert device(port, "arm") == 0
    model.log(small_records(2000, model.header))
    assert device(port, "stop") == 0
    img = tmp_path / "run.img"
    assert device(port, "download", "-o", img, "--all") == 0
    assert img.stat().st_size == 512 * fmt.PAGE_SIZE
    whole = img.read_bytes()
    img.write_bytes(whole[: 10 * fmt.PAGE_SIZE + 77])
    capsys.readouterr()
    assert device(port, "download", "-o", img, "--resume", "--all") == 0
    assert "(resumed at row 10); 502 pages" in capsys.readouterr().out
    assert img.read_bytes() == whole


def test_device_without_a_logger_answers_clearly(tmp_path):
    """The real ``odoscope`` entry point on a pty with nothing behind it, and on a port
    that does not exist: one line, exit status 1, within the timeout."""
    from odoscope.sim.pty_bridge import PtyBridge

    exe = Path(sys.executable).with_name("odoscope")
    with PtyBridge() as silent:
        t0 = time.monotonic()
        r = subprocess.run([str(exe), "device", "status", "--port", silent.port,
                            "--timeout", "0.1"], capture_output=True, text=True)
        assert time.monotonic() - t0 < 10
    assert r.returncode == 1 and r.stdout == ""
    assert r.stderr == (f"odoscope: error: no answer from {silent.port} to IDENTIFY within "
                        "0.1 s (4 tries, 921600 baud): is the logger connected and powered, "
                        "and is the baud rate right?\n")
    r = run_cli("device", "info", "--port", tmp_path / "ttyNONE")
    assert (r.returncode, r.stderr) == (1, f"odoscope: error: cannot open {tmp_path}/ttyNONE: "
                                           "No such file or directory\n")


def test_device_entry_point_downloads_from_a_logger(logger, tmp_path):
    """``odoscope device download`` as a user runs it, then ``odoscope info``."""
    model, port = logger
    model.feed(protocol.encode_request(protocol.Command.ARM, 1))
    model.log(small_records(300, model.header))
    model.feed(protocol.encode_request(protocol.Command.STOP, 2))
    exe = Path(sys.executable).with_name("odoscope")
    img = tmp_path / "dl.img"
    r = subprocess.run([str(exe), "device", "download", "--port", port, "-o", str(img)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"wrote {img}: rows 0..63")
    r = subprocess.run([str(exe), "info", str(img)], capture_output=True, text=True)
    assert r.returncode == 0 and "300 records" in r.stdout


# --------------------------------------------------------------------------- download bar


class FakeTerminal(io.StringIO):
    """A standard error that says it is a terminal and keeps what is drawn on it."""

    def isatty(self) -> bool:
        return True


#: One drawing of the download bar: ``download <bar> N/M pages <rate> <left> left``.
BAR = re.compile(r"download (?P<bar>.*?) ,? ?(?P<done>\d+)/(?P<total>\d+) pages "
                 r"(?P<rate>\S+) (?P<left>\S+) left")


def drawings(text):
    """The bar's drawings in the order they were drawn, each as its fields (the bar
    redraws its line after a carriage return)."""
    return [m.groupdict() for part in text.split("\r") if (m := BAR.fullmatch(part.strip()))]


def paced_download(monkeypatch, seconds_per_page):
    """Make the bar's clock read ``seconds_per_page`` per page since the download's first
    progress report (a logger at a known, steady speed); return the (done, total) reports
    the download makes."""
    import tqdm.std

    from odoscope.host.device import Device

    clock = {"now": 1000.0}
    reports = []
    download = Device.download

    def paced(self, path, *, progress=None, **options):
        def report(done, total):
            if not reports:
                clock["first"] = done
            clock["now"] = 1000.0 + (done - clock["first"]) * seconds_per_page
            reports.append((done, total))
            progress(done, total)

        return download(self, path, progress=report if progress else None, **options)

    monkeypatch.setattr(Device, "download", paced)
    monkeypatch.setattr(tqdm.std, "time", lambda: clock["now"])
    monkeypatch.setenv("COLUMNS", "100")
    monkeypatch.setenv("LINES", "30")
    return reports


def expected_drawing(done, total, first, seconds_per_page):
    """What the bar shows after ``done`` of ``total`` pages when the download started at
    page ``first`` and each page takes ``seconds_per_page``."""
    if done == first:  # nothing moved yet: no rate, no estimate
        return {"done": str(done), "total": str(total), "rate": "?B/s", "left": "?"}
    left = int((total - done) * seconds_per_page)
    return {"done": str(done), "total": str(total),
            "rate": f"{fmt.PAGE_SIZE / seconds_per_page / 1e6:.2f}MB/s",
            "left": f"{left // 60:02d}:{left % 60:02d}"}


@pytest.mark.parametrize("logger", [32], indirect=True)
def test_device_download_bar_shows_pages_rate_and_time_left(logger, tmp_path, capsys,
                                                            monkeypatch):
    """On a terminal, ``odoscope device download`` draws a bar with the pages written of
    the file's pages, the speed in MB/s and the time left, both from the pages moved
    since the download (or its resumption) started; its last drawing shows every page."""
    model, port = logger
    per_page = fmt.PAGE_SIZE / 1.5e6  # 1.50 MB/s; 2048 pages in 2.9 s
    img = tmp_path / "run.img"
    for argv, first in (([], 0), (["--resume"], 10)):
        reports = paced_download(monkeypatch, per_page)
        terminal = FakeTerminal()
        with contextlib.redirect_stderr(terminal):
            assert device(port, "download", "-o", img, "--all", *argv) == 0
        assert capsys.readouterr().out.startswith(f"wrote {img}: rows 0..2047")
        assert reports[0] == (first, 2048) and reports[-1] == (2048, 2048)
        assert len(reports) == 2 + (2048 - 64) // 64
        shown = drawings(terminal.getvalue())
        assert [{k: v for k, v in d.items() if k != "bar"} for d in shown] == \
            [expected_drawing(done, total, first, per_page) for done, total in reports]
        assert shown[2]["left"] == "00:02"  # 1920 pages at 1.41 ms: 2.70 s
        assert "#" not in shown[0]["bar"] and set(shown[-1]["bar"]) == {"#"}
        assert terminal.getvalue().endswith("\r")  # the bar is wiped when done
        assert img.read_bytes() == model.flash.tobytes(whole_chip=True)
        img.write_bytes(img.read_bytes()[: 10 * fmt.PAGE_SIZE + 77])


@pytest.mark.parametrize("terminal, argv", [
    (FakeTerminal, ["--no-progress"]),
    (io.StringIO, []),
], ids=["no-progress", "not-a-terminal"])
def test_device_download_draws_no_bar_with_no_progress_or_off_a_terminal(
        logger, tmp_path, capsys, terminal, argv):
    model, port = logger
    img = tmp_path / "run.img"
    err = terminal()
    with contextlib.redirect_stderr(err):
        assert device(port, "download", "-o", img, *argv) == 0
    assert err.getvalue() == ""
    assert capsys.readouterr().out.startswith(f"wrote {img}: rows 0..63, 0.14 MB; 64 pages ")
    assert img.read_bytes() == model.flash.tobytes(whole_chip=True)[: 64 * fmt.PAGE_SIZE]


def test_device_entry_point_draws_the_bar_on_a_terminal(logger, tmp_path):
    """``odoscope device download`` with its standard error on a real terminal (a pty of
    80 columns) draws the bar there, at the speed it really goes."""
    import fcntl
    import pty
    import struct
    import termios

    model, port = logger
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    exe = Path(sys.executable).with_name("odoscope")
    img = tmp_path / "dl.img"
    try:
        r = subprocess.run([str(exe), "device", "download", "--port", port, "-o", str(img)],
                           stdout=subprocess.PIPE, stderr=slave, text=True, timeout=60)
        os.close(slave)
        screen = b""
        with contextlib.suppress(OSError):  # EIO once everything is read
            while chunk := os.read(master, 65536):
                screen += chunk
    finally:
        os.close(master)
    assert r.returncode == 0 and r.stdout.startswith(f"wrote {img}: rows 0..63")
    shown = drawings(screen.decode())
    assert [(d["done"], d["total"]) for d in shown] == [("0", "64"), ("64", "64")]
    assert re.fullmatch(r"\d+(\.\d+)?[kMG]?B/s", shown[-1]["rate"]), shown[-1]
    assert re.fullmatch(r"\d\d:\d\d", shown[-1]["left"]), shown[-1]
    assert set(shown[-1]["bar"]) in ({"#"}, {"\u2588"})  # full: ASCII or Unicode blocks
    assert img.read_bytes() == model.flash.tobytes(whole_chip=True)[: 64 * fmt.PAGE_SIZE]


# ----------------------------------------------------- references, compare (docs/alignment.md)


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """Two simulated runs of one short random line (different seeds), as images."""
    from odoscope.sim import golden
    from odoscope.sim.pig import simulate_run

    folder = tmp_path_factory.mktemp("runs")
    paths = []
    for seed in (1, 2):
        run = simulate_run("random:4:60", n_odometers=3, slip="paper", seed=seed)
        path = folder / f"run{seed}.img"
        write_image(path, run.header, golden.run(run.header, run.counts, run.imu))
        run.truth.save(folder / f"run{seed}.truth.npz")
        paths.append(path)
    return paths


def test_analyze_with_references_and_their_mistakes(two_runs, tmp_path, capsys):
    from odoscope.host.truth import Truth, truth_path_for

    path = two_runs[0]
    truth = Truth.load(truth_path_for(path))
    refs = tmp_path / "refs.csv"
    marks = (10.0, 30.0, 50.0)
    times = np.interp(marks, truth.distance_m, truth.time_s)
    refs.write_text("kind,chainage_m,time_s\n"
                    + "".join(f"marker,{m},{t:.4f}\n" for m, t in zip(marks, times,
                                                                       strict=True)))
    out = tmp_path / "out"
    assert main(["analyze", str(path), "-o", str(out), "--references", str(refs),
                 "--no-progress", "--samples", "npz"]) == 0
    text = capsys.readouterr().out
    assert re.search(r"^aligned\s+\d+\.\d\d\s+-?\d+\.\d\d\s*$", text, re.M)
    rep = json.loads((out / "report.json").read_text())
    assert rep["chainage"]["source"] == "aligned"
    assert rep["alignment"]["anchors"] == 3
    assert (out / "samples.npz").is_file() and not (out / "samples.csv").exists()
    # a user's mistakes: one line each, exit 2
    refs.write_text("kind,chainage_m,time_s\nmarker,10,1\nmarker,ten,2\n")
    assert main(["analyze", str(path), "-o", str(out), "--references", str(refs),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"odoscope: error: {refs}:3: ") and err.count("\n") == 1
    assert main(["analyze", str(path), "--references", str(tmp_path / "none.csv"),
                 "--no-progress"]) == 2
    assert capsys.readouterr().err == \
        f"odoscope: error: {tmp_path / 'none.csv'}: no such reference file\n"


def test_compare_two_runs_of_one_line(two_runs, tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", str(two_runs[0]), str(two_runs[1]), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "(chainage distance)" in text
    assert (out / "compare.csv").is_file() and (out / "compare.json").is_file()
    cmp = json.loads((out / "compare.json").read_text())
    assert cmp["pairs"]
    assert main(["compare", str(two_runs[0]), str(tmp_path / "none.img")]) == 2
    assert capsys.readouterr().err == \
        f"odoscope: error: {tmp_path / 'none.img'}: no such image\n"


def test_analyze_options_reach_the_analysis(two_runs, tmp_path, capsys):
    out = tmp_path / "plain"
    assert main(["analyze", str(two_runs[0]), "-o", str(out), "--no-progress", "--no-creep",
                 "--bend-detector", "median", "--samples", "none"]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["chainage"]["source"] == "bend-corrected" and rep["creep_scale"] is None
    assert rep["bends"]["detector"] == "median"
    assert not (out / "samples.csv").exists() and not (out / "samples.npz").exists()
    assert "creep-corrected" not in capsys.readouterr().out
