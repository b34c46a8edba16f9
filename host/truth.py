"""Ground truth of a simulated run, saved beside its image as ``<image>.truth.npz``.

Written by :mod:`odoscope.sim` (the run simulator), read by the analysis to report
errors against the truth. A plain ``.npz`` (numpy only), so an analyst's laptop reads
it without the simulator.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .format import FormatError

__all__ = ["Feature", "Truth", "truth_path_for"]

TRUTH_VERSION = 1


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

    _ARRAYS = ("time_s", "distance_m", "curvature", "bend_direction_deg", "roll_deg",
               "pitch_deg", "yaw_deg", "wheel_distance_m", "counted_distance_m", "lap")

    @property
    def total_distance_m(self) -> float:
        return float(self.distance_m[-1] - self.distance_m[0])

    def save(self, path: str | Path) -> None:
        arrays = {name: np.asarray(getattr(self, name)) for name in self._ARRAYS}
        np.savez_compressed(
            path, truth_version=np.array(TRUTH_VERSION), **arrays,
            features=np.array(json.dumps([f.__dict__ for f in self.features])),
            meta=np.array(json.dumps(self.meta)))

    @classmethod
    def load(cls, path: str | Path) -> Truth:
        try:
            with np.load(path, allow_pickle=False) as z:
                version = int(z["truth_version"])
                if version != TRUTH_VERSION:
                    raise FormatError(f"{path}: truth file version {version}, this reader "
                                      f"knows {TRUTH_VERSION}")
                arrays = {name: z[name] for name in cls._ARRAYS}
                features = [Feature(**f) for f in json.loads(str(z["features"]))]
                meta = json.loads(str(z["meta"]))
        except FormatError:
            raise
        except (OSError, KeyError, ValueError, TypeError) as e:
            raise FormatError(f"{path}: not a truth file ({e})") from None
        return cls(**arrays, features=features, meta=meta)


def truth_path_for(image_path: str | Path) -> Path:
    """Where the truth of ``image_path`` lives: ``run.img`` -> ``run.truth.npz``."""
    p = Path(image_path)
    return p.with_name(p.stem + ".truth.npz")
