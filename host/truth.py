"""Ground truth of a simulated run, saved beside its image as ``<image>.truth.npz``.

Written by :mod:`odoscope.sim` (the run simulator), read by the analysis to report
errors against the truth. A plain ``.npz`` (numpy only), so an analyst's laptop reads
it without the simulator.

Version 2 adds the true centreline position of every step (``position_m``, the
pipeline's ENU frame: x east, y north, z up, metres; docs/centreline.md). A version 1
file (no positions) still loads, with ``position_m`` None.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .format import FormatError

__all__ = ["Feature", "Truth", "truth_path_for"]

TRUTH_VERSION = 2
#: Versions :meth:`Truth.load` reads.
READABLE_VERSIONS = (1, 2)


@dataclass(frozen=True)
class Feature:
    """A known pipeline feature on the centreline, positions in metres from the start of
    the run (so repeated on every lap). ``kind`` is ``elbow``, ``flange``, ``branch``,
    ``valve`` or ``weld``; angle, radius and direction are meaningful for elbows
    (direction: degrees, in the pipeline frame, of the bend's centre of curvature)."""

    kind: str
    start_m: float
    end_m: float
    lap: int = 0
    angle_deg: float = 0.0
    radius_m: float = 0.0
    direction_deg: float = 0.0


@dataclass
class Truth:
    """Exact trajectory of a simulated run, one row per simulator step.

    - ``time_s`` (T,), ``distance_m`` (T,): centreline arc length travelled (monotonic
      unless the run reverses).
    - ``curvature`` (T,): centreline curvature, 1/m; ``bend_direction_deg`` (T,): its
      direction in the tool frame (the convention of :func:`odoscope.host.curvature`'s
      phi), NaN where the curvature is 0.
    - ``roll_deg``, ``pitch_deg``, ``yaw_deg`` (T,): true attitude.
    - ``wheel_distance_m`` (T, N): path length of each odometer's contact point (no slip).
    - ``counted_distance_m`` (T, N): what each wheel actually rolled after slip.
    - ``lap`` (T,): lap number from 0.
    - ``features``: known features (elbows are the bends the analysis must find).
    - ``meta``: free-form description (circuit, laps, seed, slip preset...).
    - ``position_m`` (T, 3) or None: true centreline position at the end of each step,
      metres, in the pipeline's frame (ENU: x east, y north, z up; the frame of the IMU's
      yaw and pitch); None when unknown (a version 1 truth file).
    """

    time_s: np.ndarray
    distance_m: np.ndarray
    curvature: np.ndarray
    bend_direction_deg: np.ndarray
    roll_deg: np.ndarray
    pitch_deg: np.ndarray
    yaw_deg: np.ndarray
    wheel_distance_m: np.ndarray
    counted_distance_m: np.ndarray
    lap: np.ndarray
    features: list[Feature] = field(default_factory=list)
    meta: dict = field(default_factory=dict)
    position_m: np.ndarray | None = None

    _ARRAYS = ("time_s", "distance_m", "curvature", "bend_direction_deg", "roll_deg",
               "pitch_deg", "yaw_deg", "wheel_distance_m", "counted_distance_m", "lap")

    @property
    def total_distance_m(self) -> float:
        return float(self.distance_m[-1] - self.distance_m[0])

    def save(self, path: str | Path) -> None:
        arrays = {name: np.asarray(getattr(self, name)) for name in self._ARRAYS}
        if self.position_m is not None:
            arrays["position_m"] = np.asarray(self.position_m, dtype=np.float64)
        np.savez_compressed(
            path, truth_version=np.array(TRUTH_VERSION), **arrays,
            features=np.array(json.dumps([f.__dict__ for f in self.features])),
            meta=np.array(json.dumps(self.meta)))

    @classmethod
    def load(cls, path: str | Path) -> Truth:
        try:
            with np.load(path, allow_pickle=False) as z:
                version = int(z["truth_version"])
                if version not in READABLE_VERSIONS:
                    raise FormatError(f"{path}: truth file version {version}, this reader "
                                      f"knows {', '.join(map(str, READABLE_VERSIONS))}")
                arrays = {name: z[name] for name in cls._ARRAYS}
                position = z["position_m"] if "position_m" in z.files else None
                if position is not None and position.shape != (len(arrays["time_s"]), 3):
                    raise FormatError(f"{path}: position_m has shape {position.shape}, "
                                      f"expected ({len(arrays['time_s'])}, 3)")
                features = [Feature(**f) for f in json.loads(str(z["features"]))]
                meta = json.loads(str(z["meta"]))
        except FormatError:
            raise
        except (OSError, KeyError, ValueError, TypeError) as e:
            raise FormatError(f"{path}: not a truth file ({e})") from None
        return cls(**arrays, features=features, meta=meta, position_m=position)


def truth_path_for(image_path: str | Path) -> Path:
    """Where the truth of ``image_path`` lives: ``run.img`` -> ``run.truth.npz``."""
    p = Path(image_path)
    return p.with_name(p.stem + ".truth.npz")
