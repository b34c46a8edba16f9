# Ref: paper sec. 2.3.1 (MTi-30: roll, pitch, yaw at 400 Hz; errors 0.2, 0.5, 1.0 deg).
# Ref: Xsens MTi 1-series/10-series/100-series datasheets and the MT Low-Level
# Ref:   Communication Protocol: MTData2 (MID 0x36) with PacketCounter (0x1020, u16,
# Ref:   wraps), SampleTimeFine (0x1060) and EulerAngles (0x2030, 3 x float32); ENU frame,
# Ref:   sensor x forward, y left, z up; Euler angles ZYX (yaw, pitch, roll).
# Ref: docs/simulator.md (defaults) (400 Hz of Euler + counter + time needs > 115200 baud).
"""The IMU as the gateware sees it: MTi-30 packets arriving over the serial line.

:func:`simulate_imu` samples the true attitude of a run at 400 Hz, adds the MTi-30
errors as independent Gaussian noise (standard deviations 0.2 / 0.5 / 1.0 deg on
roll / pitch / yaw, the paper's figures, docs/simulator.md), wraps the angles to
[-180, 180) as the MTi outputs them, and returns an :class:`~odoscope.sim.streams.ImuStream`
whose ``cycle`` is the clock cycle (from arm) in which each packet's last byte arrived:
sample instant plus the time to send the packet at ``baud``. The PacketCounter starts at
``first_counter`` and increments by one per packet, modulo 2^16.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .streams import ImuStream

__all__ = ["MTI30_NOISE_DEG", "PACKET_BYTES", "simulate_imu", "wrap_deg"]

#: MTi-30 error figures used as noise standard deviations: roll, pitch, yaw (degrees).
MTI30_NOISE_DEG = (0.2, 0.5, 1.0)

#: MTData2 with PacketCounter (2+1+2), SampleTimeFine (2+1+4), EulerAngles (2+1+12),
#: framed FA FF 36 LEN ... CS: 27 data bytes + 5.
PACKET_BYTES = 32


def wrap_deg(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-180, 180)."""
    return np.mod(np.asarray(a, np.float64) + 180.0, 360.0) - 180.0


def simulate_imu(
    attitude_deg: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]],
    duration_s: float,
    *,
    clock_hz: int,
    rng: np.random.Generator,
    rate_hz: float = 400.0,
    noise_deg: tuple[float, float, float] = MTI30_NOISE_DEG,
    baud: int = 921_600,
    first_counter: int = 0,
    phase_s: float | None = None,
) -> ImuStream:
    """IMU packets over ``[0, duration_s]`` of a run.

    ``attitude_deg(t)`` gives the true (roll, pitch, yaw) in degrees at times ``t``
    (seconds from arm; unwrapped is fine). Samples are taken at ``phase_s + k / rate_hz``
    (``phase_s`` random in one period if None); a packet arrives ``PACKET_BYTES * 10 /
    baud`` seconds after its sample instant and only packets arriving by ``duration_s``
    are returned. Deterministic for a generator state.
    """
    if rate_hz <= 0 or baud <= 0 or clock_hz <= 0:
        raise ValueError("rate_hz, baud and clock_hz must be positive")
    if any(x < 0 for x in noise_deg):
        raise ValueError("noise_deg must not be negative")
    period = 1.0 / rate_hz
    phase = rng.uniform(0.0, period) if phase_s is None else float(phase_s)
    latency = PACKET_BYTES * 10.0 / baud
    n = max(int(np.floor((duration_s - latency - phase) / period)) + 1, 0)
    t = phase + np.arange(n) * period
    roll, pitch, yaw = (np.asarray(a, np.float64) for a in attitude_deg(t))
    noise = rng.standard_normal((3, n)) * np.asarray(noise_deg, np.float64)[:, None]
    cycle = np.round((t + latency) * clock_hz).astype(np.int64)
    counter = (first_counter + np.arange(n)) % 65536
    return ImuStream(
        cycle=cycle,
        roll=wrap_deg(roll + noise[0]),
        pitch=wrap_deg(pitch + noise[1]),
        yaw=wrap_deg(yaw + noise[2]),
        counter=counter,
    )
