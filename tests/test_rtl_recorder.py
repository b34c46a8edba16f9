"""Recorder: parameter checks, its ports, and what it is made of. The recorder runs on
Icarus and Verilator in tests/test_cocotb_recorder.py; its Verilog export and lint are
in tests/test_rtl_export.py."""


import pytest
from amaranth.hdl import Shape
from amaranth.lib import wiring

from odoscope.rtl.core_interface import CoreStatusSignature
from odoscope.rtl.layout import session_header_struct
from odoscope.rtl.nand_interface import NandPins
from odoscope.rtl.recorder import (
    Recorder,
    RecorderControlSignature,
    RecorderStatusSignature,
    recorder_verilog,
)
from odoscope.rtl.storage_interface import FlashAccessSignature, StorageStatusSignature


def test_parameters_are_checked(refused):
    refused(lambda: Recorder(0), "n_odometers must be an integer in 1..16, not 0")
    refused(lambda: Recorder(3, clock_hz=499_999),
            "clock_hz must be an integer in 500000..250000000, not 499999")
    refused(lambda: Recorder(3, max_timing_mode=6),
            "max_timing_mode must be an integer in 0..5, not 6")
    refused(lambda: Recorder(3, max_blocks=0),
            "max_blocks must be an integer in 1..1048576, not 0")
    refused(lambda: Recorder(3, max_pages_per_block=1),
            "max_pages_per_block must be an integer in 2..65536, not 1")
    refused(lambda: Recorder(3, max_blocks=1 << 20, max_pages_per_block=64),
            "max_blocks * max_pages_per_block must fit the 24-bit row address, not 67108864")
    refused(lambda: Recorder(3, buffer_bytes=44),
            "buffer_bytes must be a multiple of 4 in 48..65536 (at least one record), not 44")
    refused(lambda: Recorder(3, controller={"clock_hz": 1}),
            "controller options must not set clock_hz: it is a parameter of the recorder")
    refused(lambda: Recorder(3, controller={"erase_timeout_us": 0}),
            "erase_timeout_us must be an integer in 1..1000000, not 0")



def test_ports(unused):
    rec = Recorder(4, max_blocks=512)
    members = rec.signature.members
    assert members["enc_a"].shape == 4 and members["enc_b"].shape == 4
    assert members["control"].flow == wiring.In
    assert members["control"].signature.flip() == RecorderControlSignature()
    assert members["status"].signature == RecorderStatusSignature(4, max_blocks=512)
    assert isinstance(members["nand"].signature, NandPins)
    assert members["access"].flow == wiring.In
    assert members["access"].signature.flip() == FlashAccessSignature()
    status = members["status"].signature.members
    assert status["core"].signature == CoreStatusSignature(4)
    assert status["storage"].signature == StorageStatusSignature(512)
    control = members["control"].signature.flip().members
    assert Shape.cast(control["header"].shape).width == Shape.cast(
        session_header_struct()).width


def test_the_parts_share_one_configuration(unused):
    rec = Recorder(3, clock_hz=40_000_000, max_timing_mode=4, max_blocks=128,
                   max_pages_per_block=128, buffer_bytes=2048)
    assert rec.core.buffer_bytes == 2048
    assert rec.writer.clock_hz == 40_000_000 and rec.writer.records_per_page == 42
    assert rec.writer.manager.max_blocks == 128
    assert rec.controller.clock_hz == 40_000_000 and rec.controller.max_timing_mode == 4
    assert rec.controller.max_pages_per_block == 128


@pytest.mark.parametrize("n", [1, 16])
def test_verilog_of_every_odometer_count(n, unused):
    text, rec = recorder_verilog(n, max_blocks=64)
    assert "module odoscope_recorder(" in text and rec.n_odometers == n
    assert "nand__io_oe" in text and "access__read_data__payload" in text
