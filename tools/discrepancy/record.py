"""The record the workflow works on: the force test on the parameter set's nominal model, cut into
segments at the displacement's zero crossings (step 1 of tools.discrepancy)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from plant_sim.params import ParamSet
from tools.forcetest.file import DERIVATIVE_WINDOW_S, ForceTest

MIN_SEGMENTS = 4


@dataclass(frozen=True)
class Segment:
    index: int
    group: int          # which constant-frequency run it belongs to
    start: int
    stop: int
    frequency_hz: float
    amplitude_m: float


@dataclass
class Record:
    source: str
    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    f: np.ndarray
    current: np.ndarray | None
    segments: list[Segment]
    params: ParamSet
    #: the nominal fit's coefficients (ks, c, C2), set once it is made
    nominal_coef: dict | None = None
    #: (start, stop, sample period) of each part: one for a file, more with a follow-up appended
    parts: list = field(default_factory=list)
    #: columns that cost a simulation (backlash play, oil column), keyed by their shape
    cache: dict = field(default_factory=dict)
    #: the rod displacement the model sees (smooth_displacement); the recorded one when None
    x_smooth: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.x_smooth is None:
            self.x_smooth = self.x

    def cached(self, key: tuple, make):
        if key not in self.cache:
            if len(self.cache) > 64:
                self.cache.pop(next(iter(self.cache)))
            self.cache[key] = make()
        return self.cache[key]

    @property
    def n(self) -> int:
        return len(self.t)

    @property
    def sample_period_s(self) -> float:
        """The coarsest sample period of the record (of its parts, when a follow-up was appended)."""
        if self.parts:
            return max(p[2] for p in self.parts)
        return float(np.median(np.diff(self.t)))


def find_segments(t: np.ndarray, x: np.ndarray, min_segments: int = MIN_SEGMENTS) -> list[Segment]:
    """Constant-frequency runs of the imposed sine (from upward zero crossings with
    hysteresis), split by whole cycles until there are `min_segments` to hold out."""
    centre = float(np.median(x))
    xs = x - centre
    h = 0.05 * float(np.max(np.abs(xs)))
    crossings = []
    armed = False
    for i, val in enumerate(xs.tolist()):
        if val < -h:
            armed = True
        elif armed and val >= 0.0:
            crossings.append(i)
            armed = False
    n = len(t)
    # runs of cycles with one period: (start crossing idx, end crossing idx)
    runs: list[list[int]] = []
    if len(crossings) >= 2:
        periods = np.diff(t[crossings])
        run = [0]
        for j in range(1, len(periods)):
            ref = float(np.median(periods[run]))
            if abs(periods[j] / ref - 1.0) > 0.1:
                runs.append(run)
                run = []
            run.append(j)
        runs.append(run)
    pieces: list[tuple[int, int, int, float]] = []  # (start, stop, group, freq)
    if not runs:
        pieces = [(0, n, 0, 0.0)]
    else:
        for g, run in enumerate(runs):
            start = 0 if g == 0 else crossings[run[0]]
            stop = n if g == len(runs) - 1 else crossings[run[-1] + 1]
            freq = 1.0 / float(np.median(np.diff(t[crossings])[run]))
            pieces.append((start, stop, g, freq))
    # split the piece with most whole cycles (by a crossing near its middle) until enough
    while len(pieces) < min_segments:
        best, best_cycles = None, 1
        for k, (s, e, _g, _fr) in enumerate(pieces):
            inner = [c for c in crossings if s < c < e]
            if len(inner) > best_cycles:
                best, best_cycles = k, len(inner)
        if best is None:
            s, e, g, fr = max(pieces, key=lambda p: p[1] - p[0])
            k = pieces.index((s, e, g, fr))
            mid = (s + e) // 2
            if e - s < 2 * 50:
                break
        else:
            k = best
            s, e, g, fr = pieces[k]
            inner = [c for c in crossings if s < c < e]
            mid = inner[len(inner) // 2]
        pieces[k:k + 1] = [(s, mid, g, fr), (mid, e, g, fr)]
    segs = []
    for i, (s, e, g, fr) in enumerate(pieces):
        seg_x = x[s:e]
        segs.append(Segment(i, g, s, e, fr, 0.5 * float(seg_x.max() - seg_x.min())))
    return segs


def smooth_displacement(test: ForceTest) -> np.ndarray:
    """The rod displacement less the sensor's noise: the local cubic over the derivative window
    (tools.forcetest.file.DERIVATIVE_WINDOW_S), the same Savitzky-Golay fit whose slope is the
    record's velocity. The rod is driven by the table and moves smoothly; its sensor does not.
    The model's displacement columns use it, and above all the play operator of a backlash
    does: on the raw channel, every backward flicker of the noise (a few um, against the 20 um
    a sample at 5 kHz and 0.1 m/s travels) reopens the play and zeroes the damping velocity
    there, so at a few kHz every trial gap fits worse than none."""
    from scipy.signal import savgol_filter

    x = test.displacement_m
    win = max(5, int(round(DERIVATIVE_WINDOW_S * test.sample_rate_hz)) | 1)
    if win > len(x):
        win = len(x) if len(x) % 2 else len(x) - 1
    return savgol_filter(x, win, 3)


def prepare(test: ForceTest, params: ParamSet) -> Record:
    v, a = test.kinematics()
    segs = find_segments(test.time_s, test.displacement_m)
    return Record(test.source, test.time_s, test.displacement_m, v, a, test.force_n, test.current_a,
                  segs, params, parts=[(0, len(test), float(np.median(np.diff(test.time_s))))],
                  x_smooth=smooth_displacement(test))


#: the pause put between appended parts of a record (the table at rest)
PART_GAP_S = 1.0


def prepare_parts(tests: list[ForceTest], params: ParamSet) -> Record:
    """One record of several tests one after the other (a test and its follow-up segments):
    each part differentiated and cut into segments on its own (every part into at least
    MIN_SEGMENTS, so that a follow-up's evidence is held out segment by segment), its time
    shifted to start PART_GAP_S after the previous one ended. The current channel is kept only
    when every part has it."""
    ts, xs, xss, vs, as_, fs, cs, segs, parts = [], [], [], [], [], [], [], [], []
    offset_t, offset_n, group0 = 0.0, 0, 0
    for test in tests:
        v, a = test.kinematics()
        t = test.time_s - test.time_s[0] + offset_t
        for s in find_segments(test.time_s, test.displacement_m):
            segs.append(Segment(len(segs), s.group + group0, s.start + offset_n, s.stop + offset_n,
                                s.frequency_hz, s.amplitude_m))
        group0 = max(s.group for s in segs) + 1
        parts.append((offset_n, offset_n + len(test), float(np.median(np.diff(test.time_s)))))
        ts.append(t), xs.append(test.displacement_m), vs.append(v), as_.append(a), fs.append(test.force_n)
        xss.append(smooth_displacement(test))
        cs.append(test.current_a)
        offset_t = float(t[-1]) + PART_GAP_S
        offset_n += len(test)
    current = np.concatenate(cs) if all(c is not None for c in cs) else None
    return Record(" + ".join(t.source for t in tests), np.concatenate(ts), np.concatenate(xs), np.concatenate(vs),
                  np.concatenate(as_), np.concatenate(fs), current, segs, params, parts=parts,
                  x_smooth=np.concatenate(xss))
