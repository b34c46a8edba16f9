"""Distance along the pipeline from decoded records: each odometer's CntL and the CntS.

- CntL of odometer i: its long counter (signed counts since arm) / its ``counts_per_m``.
  Long counters are 32-bit two's complement and wrap after ~26 km at 80 000 counts/m;
  they are unwrapped here (every step between records is taken modulo 2**32).
- CntS: ``position x Sd``, the net number of sampling events (+1 forward, -1 reverse)
  times the sampling distance in metres (``header.sampling_distance_m``: Sd counts over
  the mean calibration of the enabled odometers).

Dropped samples (gaps in ``sample_index``, marked by ``Status.OVERFLOW`` on the record
after them, or records lost with a bad page) do not disturb either distance: the long
counters and ``position`` are exact in every record. They do make one record's step
span several sampling intervals, which :attr:`Distances.dpos` and
:attr:`Distances.displacement_m` carry.

With a :class:`~odoscope.host.truth.Truth` the distances are compared with the true
centreline distance: in total (the paper's figure) and at every sample, the truth being
interpolated at the sample's time (``timestamp / clock_hz``, seconds since arm, the
time base of ``Truth.time_s``).
"""

# Ref: paper sec. 2.3.1 (long counters CntL; equal-distance sampling, CntS = samples x Sd).
# Ref: paper sec. 3, Figs. 22-23 (CntL against CntS; 189.4 m and 221.5 m against 224.6 m,
#      relative errors 15.67 % and 1.38 %).

from __future__ import annotations

import numpy as np

from .format import SessionHeader, Status
from .truth import Truth

__all__ = [
    "DistanceErrors",
    "Distances",
    "distances",
    "sample_times",
    "truth_at",
    "truth_step_at",
    "unique_records",
]



class DistanceErrors:
    """Distances against the truth. Errors are signed, measured minus true (negative:
    distance lost to slip); the paper quotes the magnitude of the relative error.

    - ``truth_total_m``: the true centreline distance of the whole run.
    - ``cnts_error_pct``, ``cntl_error_pct`` (N,): ``100 (total - truth_total) /
      truth_total`` of CntS and of each odometer's CntL at the last sample.
    - ``best_odometer``: the enabled odometer whose CntL went furthest (the paper's
      "best long counter"); ``best_cntl_error_pct`` its error.
    - ``truth_last_m``: the truth at the last sample's time; ``cnts_error_last_pct`` and
      ``cntl_error_last_pct`` (N,) compare with it instead (no tail after the last sample).
    - ``cnts_error_m`` (M,): CntS error at every sample, metres; ``cntl_error_m`` (M, N):
      each CntL's, computed on access from the :class:`Distances` (an (M, N) float64
      array: :meth:`cntl_error_column` gives one odometer's without it).
    """

    def __init__(self, *, truth_total_m: float, cnts_error_pct: float,
                 cntl_error_pct: np.ndarray, best_odometer: int, best_cntl_error_pct: float,
                 truth_last_m: float, cnts_error_last_pct: float,
                 cntl_error_last_pct: np.ndarray, cnts_error_m: np.ndarray,
                 dist: Distances) -> None:
        self.truth_total_m = truth_total_m
        self.cnts_error_pct = cnts_error_pct
        self.cntl_error_pct = cntl_error_pct
        self.best_odometer = best_odometer
        self.best_cntl_error_pct = best_cntl_error_pct
        self.truth_last_m = truth_last_m
        self.cnts_error_last_pct = cnts_error_last_pct
        self.cntl_error_last_pct = cntl_error_last_pct
        self.cnts_error_m = cnts_error_m
        self._dist = dist

    def cntl_error_column(self, i: int) -> np.ndarray:
        """(M,) error of odometer ``i``'s CntL at every sample, metres (column ``i`` of
        :attr:`cntl_error_m`, bit for bit)."""
        d = self._dist
        return d.cntl_column(i) - d.truth_m

    @property
    def cntl_error_m(self) -> np.ndarray:
        d = self._dist
        return d.cntl_m - d.truth_m[:, None]

    def to_dict(self) -> dict:
        """JSON-ready summary (per-sample arrays reduced to their extremes)."""
        def worst(e: np.ndarray) -> float | None:
            return float(e[np.nanargmax(np.abs(e))]) if e.size and np.isfinite(e).any() else None

        return {
            "truth_total_m": self.truth_total_m,
            "truth_at_last_sample_m": self.truth_last_m,
            "cnts_error_pct": self.cnts_error_pct,
            "cntl_error_pct": [float(x) for x in self.cntl_error_pct],
            "best_odometer": self.best_odometer,
            "best_cntl_error_pct": self.best_cntl_error_pct,
            "cnts_error_at_last_sample_pct": self.cnts_error_last_pct,
            "cntl_error_at_last_sample_pct": [float(x) for x in self.cntl_error_last_pct],
            "cnts_worst_error_m": worst(self.cnts_error_m),
            "cntl_worst_error_m": [worst(self.cntl_error_column(i))
                                   for i in range(self._dist.n_odometers)],
        }


class Distances:
    """Per-sample distances of M records and N odometers (records in ``sample_index``
    order).

    Stored: ``sd_m`` (Sd in metres), ``counts_per_m`` (N,), ``enabled`` (N,) bool,
    ``time_s`` (M,) seconds since arm, ``cnts_m`` (M,) = position x sd_m, ``truth_m``
    (M,) the true centreline distance at each sample from the truth's start (None
    without truth) and ``errors`` (:class:`DistanceErrors` or None). The rest is
    computed on access, bit for bit as a stored array would hold it, from views of the
    records' fields (no copy; the records must not be modified):

    - ``sample_index`` (M,), ``position`` (M,) int64;
    - ``counts`` (M, N) int64: unwrapped long counters; ``cntl_m`` (M, N) = counts /
      counts_per_m;
    - ``dpos`` (M,) int64: position step from the previous record (the first from 0);
      ``ds_m`` = dpos x sd_m;
    - ``displacement_m`` (M, N): each odometer's displacement since the previous record
      (the first from 0, arm), metres;
    - ``gap`` (M,) int64: sampling events missing just before each record;
    - ``reverse``, ``overflow``, ``qep_error``, ``imu_stale`` (M,) bool: status flags.

    The (M, N) arrays cost 8 M N bytes per access: :meth:`cntl_column`,
    :meth:`counts_column` and :meth:`displacement` give one odometer or a block of
    rows without them (docs/analysis.md, "At scale").
    """

    def __init__(self, *, sd_m: float, counts_per_m: np.ndarray, enabled: np.ndarray,
                 records: np.ndarray, n_odometers: int, time_s: np.ndarray,
                 cnts_m: np.ndarray) -> None:
        m = len(records)
        self.sd_m = sd_m
        self.counts_per_m = counts_per_m
        self.enabled = enabled
        self.time_s = time_s
        self.cnts_m = cnts_m
        self.truth_m: np.ndarray | None = None
        self.errors: DistanceErrors | None = None
        self._long = np.asarray(records["long"]).reshape(m, n_odometers)
        self._sidx = records["sample_index"]
        self._pos = records["position"]
        self._status = records["status"]
        # totals from the exact integer sums of the steps (= the last unwrapped count)
        self._totals = np.array([int(self._steps_column(i).sum()) if m else 0
                                 for i in range(n_odometers)], dtype=np.int64)

    # -- per-sample scalars -----------------------------------------------------------

    @property
    def sample_index(self) -> np.ndarray:
        return self._sidx.astype(np.int64)

    @property
    def position(self) -> np.ndarray:
        return self._pos.astype(np.int64)

    @property
    def dpos(self) -> np.ndarray:
        if not self.n_samples:
            return np.zeros(0, np.int64)
        return np.diff(self.position, prepend=0)

    @property
    def ds_m(self) -> np.ndarray:
        return self.dpos * self.sd_m

    @property
    def gap(self) -> np.ndarray:
        if not self.n_samples:
            return np.zeros(0, np.int64)
        return np.maximum(np.diff(self.sample_index, prepend=-1) - 1, 0)

    def _flag(self, flag: Status) -> np.ndarray:
        return (self._status.astype(np.int64) & flag) != 0

    @property
    def reverse(self) -> np.ndarray:
        return self._flag(Status.REVERSE)

    @property
    def overflow(self) -> np.ndarray:
        return self._flag(Status.OVERFLOW)

    @property
    def qep_error(self) -> np.ndarray:
        return self._flag(Status.QEP_ERROR)

    @property
    def imu_stale(self) -> np.ndarray:
        return self._flag(Status.IMU_STALE)

    # -- per odometer -----------------------------------------------------------------

    def _steps_column(self, i: int, rows: slice = slice(None)) -> np.ndarray:
        """Count steps of odometer ``i`` from the previous record (the first from 0),
        int64, for ``rows`` (a slice with step 1)."""
        a, b, _ = rows.indices(self.n_samples)
        b = max(a, b)
        # the difference of two int32 in int32 arithmetic wraps modulo 2**32 into
        # [-2**31, 2**31): the step taken modulo 2**32 (counters wrap after ~26 km)
        raw = self._long[max(a - 1, 0) : b, i].astype(np.int32, copy=False)
        if a == 0:
            out = np.empty(len(raw), np.int64)
            if len(raw):
                out[0] = raw[0]
                out[1:] = np.diff(raw)
            return out
        return np.diff(raw).astype(np.int64)

    def steps(self, rows: slice = slice(None), columns: np.ndarray | None = None
              ) -> np.ndarray:
        """(rows, odometers) int64 count steps from the previous record (the first record
        from 0); ``columns`` selects odometers (indices or a bool mask, default all)."""
        cols = np.arange(self.n_odometers)[columns] if columns is not None \
            else np.arange(self.n_odometers)
        a, b, _ = rows.indices(self.n_samples)
        b = max(a, b)
        out = np.empty((b - a, len(cols)), np.int64)
        if b == a or not len(cols):
            return out
        # the rows' counters of every column read at once (one pass over the records);
        # differences in int32 wrap modulo 2**32 as in _steps_column
        raw = self._long[max(a - 1, 0) : b][:, cols].astype(np.int32, copy=False)
        if a == 0:
            out[0] = raw[0]
            np.subtract(raw[1:], raw[:-1], out=out[1:], dtype=np.int32, casting="unsafe")
        else:
            np.subtract(raw[1:], raw[:-1], out=out, dtype=np.int32, casting="unsafe")
        return out

    def displacement(self, rows: slice = slice(None), columns: np.ndarray | None = None
                     ) -> np.ndarray:
        """Rows ``rows`` and odometers ``columns`` of :attr:`displacement_m`, bit for bit."""
        cpm = self.counts_per_m if columns is None else self.counts_per_m[columns]
        return self.steps(rows, columns) / cpm

    def counts_column(self, i: int) -> np.ndarray:
        """(M,) int64: column ``i`` of :attr:`counts`."""
        return np.cumsum(self._steps_column(i))

    def cntl_column(self, i: int) -> np.ndarray:
        """(M,) float64: column ``i`` of :attr:`cntl_m`, bit for bit."""
        return self.counts_column(i) / self.counts_per_m[i]

    def cntl_at(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows), N): the rows ``rows`` (indices) of :attr:`cntl_m`, bit for bit."""
        idx = np.asarray(rows, dtype=np.int64)
        out = np.empty((len(idx), self.n_odometers), np.float64)
        for i in range(self.n_odometers):
            out[:, i] = self.counts_column(i)[idx] / self.counts_per_m[i]
        return out

    @property
    def counts(self) -> np.ndarray:
        out = np.empty((self.n_samples, self.n_odometers), np.int64)
        for i in range(self.n_odometers):
            out[:, i] = self.counts_column(i)
        return out

    @property
    def cntl_m(self) -> np.ndarray:
        return self.counts / self.counts_per_m

    @property
    def displacement_m(self) -> np.ndarray:
        return self.displacement()

    # -- totals -----------------------------------------------------------------------

    @property
    def n_samples(self) -> int:
        return len(self.time_s)

    @property
    def n_odometers(self) -> int:
        return len(self.counts_per_m)

    @property
    def n_dropped(self) -> int:
        """Sampling events that have no record (dropped by the FIFO or lost with a page)."""
        return int(self.gap.sum())

    @property
    def cnts_total_m(self) -> float:
        """CntS at the last sample (net distance: reverse samples count negative)."""
        return float(self.cnts_m[-1]) if self.n_samples else 0.0

    @property
    def cntl_total_m(self) -> np.ndarray:
        """Each odometer's CntL at the last sample, (N,)."""
        if not self.n_samples:
            return np.zeros(self.n_odometers)
        return self._totals / self.counts_per_m

    @property
    def best_odometer(self) -> int:
        """The enabled odometer whose CntL went furthest (-1 if none is enabled)."""
        if not self.enabled.any():
            return -1
        tot = np.where(self.enabled, self.cntl_total_m, -np.inf)
        return int(np.argmax(tot))

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        out = {
            "sampling_distance_m": self.sd_m,
            "samples": self.n_samples,
            "dropped_samples": self.n_dropped,
            "reverse_samples": int(self.reverse.sum()),
            "cnts_total_m": self.cnts_total_m,
            "cntl_total_m": [float(x) for x in self.cntl_total_m],
            "enabled_odometers": [int(i) for i in np.flatnonzero(self.enabled)],
            "best_odometer": self.best_odometer,
            "duration_s": float(self.time_s[-1]) if self.n_samples else 0.0,
        }
        if self.errors is not None:
            out["errors"] = self.errors.to_dict()
        return out


def unique_records(records: np.ndarray) -> tuple[np.ndarray, int]:
    """``records`` sorted by ``sample_index`` with repeated indices removed (the first
    one is kept); returns them and the number removed."""
    idx = records["sample_index"].astype(np.int64)
    if len(idx) and np.any(np.diff(idx) <= 0):
        order = np.argsort(idx, kind="stable")
        keep = np.concatenate([[True], np.diff(idx[order]) != 0])
        return records[order[keep]], len(records) - int(keep.sum())
    return records, 0


def sample_times(header: SessionHeader, records: np.ndarray) -> np.ndarray:
    """Seconds since arm of every record (``timestamp / clock_hz``)."""
    return records["timestamp"].astype(np.float64) / float(header.clock_hz)


def truth_at(truth: Truth, time_s: np.ndarray, values: np.ndarray) -> np.ndarray:
    """A continuous truth quantity (one value per truth step, e.g. ``distance_m``)
    linearly interpolated at ``time_s``; clamped to the ends outside the truth."""
    return np.interp(time_s, truth.time_s, np.asarray(values, dtype=np.float64))


def truth_step_at(truth: Truth, time_s: np.ndarray) -> np.ndarray:
    """Index of the truth step in force at each of ``time_s`` (the last step whose
    time is <= t, clamped to the truth's range): for piecewise-constant quantities
    such as ``lap`` or ``curvature``."""
    i = np.searchsorted(truth.time_s, time_s, side="right") - 1
    return np.clip(i, 0, len(truth.time_s) - 1)


def distances(header: SessionHeader, records: np.ndarray, truth: Truth | None = None
              ) -> Distances:
    """CntL of every odometer and CntS at every record, and their errors against
    ``truth`` when given.

    ``records`` must be sorted by ``sample_index`` without repeats (see
    :func:`unique_records`); the result keeps views of its fields, so they must not be
    modified afterwards. Long counters of disabled odometers are converted like the
    others; they are only left out of :attr:`Distances.best_odometer`.
    """
    n = header.n_odometers
    cpm = np.asarray(header.counts_per_m, dtype=np.float64)
    enabled = np.array([bool(header.enable_mask >> i & 1) for i in range(n)])
    sd_m = header.sampling_distance_m
    time_s = sample_times(header, records)
    d = Distances(sd_m=sd_m, counts_per_m=cpm, enabled=enabled, records=records,
                  n_odometers=n, time_s=time_s,
                  cnts_m=records["position"].astype(np.int64) * sd_m)
    if truth is not None and len(truth.time_s):
        d.truth_m = truth_at(truth, time_s, truth.distance_m) - float(truth.distance_m[0])
        d.errors = _errors(d, truth)
    return d


def _pct(measured: np.ndarray | float, true: float) -> np.ndarray | float:
    if true == 0:
        return np.full_like(np.asarray(measured, dtype=float), np.nan)
    return 100.0 * (np.asarray(measured, dtype=float) - true) / true


def _errors(d: Distances, truth: Truth) -> DistanceErrors:
    total = truth.total_distance_m
    last = float(d.truth_m[-1]) if d.n_samples else 0.0
    cntl = d.cntl_total_m
    best = d.best_odometer
    cntl_pct = np.asarray(_pct(cntl, total), dtype=float)
    return DistanceErrors(
        truth_total_m=total,
        cnts_error_pct=float(_pct(d.cnts_total_m, total)),
        cntl_error_pct=cntl_pct,
        best_odometer=best,
        best_cntl_error_pct=float(cntl_pct[best]) if best >= 0 else float("nan"),
        truth_last_m=last,
        cnts_error_last_pct=float(_pct(d.cnts_total_m, last)),
        cntl_error_last_pct=np.asarray(_pct(cntl, last), dtype=float),
        cnts_error_m=d.cnts_m - d.truth_m,
        dist=d,
    )
