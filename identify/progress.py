"""The identification's progress display: one line per stage with an estimate of what is left."""

from __future__ import annotations

import time
from typing import TextIO

STAGES = (
    ("equation-error start", 0.02),
    ("search", 0.14),
    ("Levenberg-Marquardt", 0.34),
    ("scans", 0.6),
    ("curvature and leak test", 0.3),
    ("second opinion", 0.15),
    ("rest of the logs", 0.0),  # set by its size: :func:`shares`
    ("fit quality", 0.14),
)
"""The stages and their typical shares of a first run's time, compilation included (a user's
first run is the one that waits longest): the bundled logs' ``stages_first_run_s`` in
``bench/identify_results.json`` (Levenberg-Marquardt 23.6 s, scans 39.5 s, second opinion
6.3 s, curvature, profile and fit quality 30.4 s, most of it the forward-mode Jacobian's
compilation, the curvature's: 17.0 s of 28.6 on a family-25 EPYC, 2026-12-24), the long logs'
in ``bench/identify_long_*results.json`` (second opinion 0.4 to 0.6 of Levenberg-Marquardt's
time)."""
REST_FIXED = 0.3
"""The share of the rest of a long log (:mod:`identify.stretches`) for its compilations ..."""
REST_PER_FIT = 0.004
"""... and per length of the fit it checks (a chunk of the fit's segment count). Measured on a
random rig's open-loop PRBS fitted on 15 s (``bench.identify_long --rig 5``): the rest took
0.99 times Levenberg-Marquardt's time for 105 s of rest (7 chunks), 1.31 times for 585 s (39)."""
FIT_QUALITY_AFTER_REST = 0.12
"""The fit quality's share on long logs (the same long logs: curvature and fit quality 22 s
against Levenberg-Marquardt's 61 s, after the rest had compiled the forward-mode Jacobian;
since the curvature runs before the rest, its compilation is the curvature's and the rest's
share is not measured again: an estimate on the long side)."""


def shares(rest_chunks: float | None) -> dict[str, float]:
    """Each stage's share: :data:`STAGES`', with ``rest_chunks`` (the rest's length over the
    fit's, None: no stretches) the rest's and the fit quality's set as they then are."""
    out = dict(STAGES)
    if rest_chunks is not None:
        out["rest of the logs"] = REST_FIXED + REST_PER_FIT * rest_chunks
        out["fit quality"] = FIT_QUALITY_AFTER_REST
    return out


class Progress:
    """One line per stage on ``stream``: its name, the time elapsed and an estimate of what is
    left, not one line per iteration. The estimate scales the time of the stages since the
    search by the typical shares of the rest (:func:`shares`; ``rest_chunks``: the rest of a
    long log over the fit's length, None when the logs are fitted whole); before that there
    is none."""

    def __init__(self, stream: TextIO | None, skip: tuple[str, ...] = (),
                 rest_chunks: float | None = None):  # fmt: skip
        self.stream = stream
        if rest_chunks is None:  # the logs fitted whole: no rest to check
            skip = (*skip, "rest of the logs")
        self.stages = [(n, w) for n, w in shares(rest_chunks).items() if n not in skip]
        self.total = sum(w for _, w in self.stages)
        self.done = 0.0
        self.t0 = time.perf_counter()
        self.mark: tuple[float, float] | None = None  # (time, share done) after the search
        self.k = 0

    def start(self, name: str) -> None:
        if self.stream is None:
            return
        now = time.perf_counter()
        left = ""
        if self.mark is not None and self.done > self.mark[1]:
            rate = (now - self.mark[0]) / (self.done - self.mark[1])
            left = f", about {rate * (self.total - self.done):.0f} s left"
        self.k += 1
        print(
            f"identify [{self.k}/{len(self.stages)}] {name} (elapsed {now - self.t0:.0f} s{left})",
            file=self.stream,
            flush=True,
        )

    def finish(self, name: str) -> None:
        self.done += dict(self.stages).get(name, 0.0)
        if name == "search":
            self.mark = (time.perf_counter(), self.done)
