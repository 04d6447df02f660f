"""The identification's progress display: one line per stage with an estimate of what is left."""

from __future__ import annotations

import time
from typing import TextIO

STAGES = (
    ("equation-error start", 0.005),
    ("search", 0.06),
    ("Levenberg-Marquardt", 0.34),
    ("scans", 0.6),
    ("second opinion", 0.1),
    ("rest of the logs", 0.1),
    ("curvature and fit quality", 0.05),
)
"""The stages and their typical shares of the time after compilation (the bundled logs; the
stages' seconds are in ``bench/identify_results.json``, ``stages_last_run_s``). The "rest of the
logs" runs only for logs fitted on stretches (:mod:`identify.stretches`); its share is a guess."""


class Progress:
    """One line per stage on ``stream``: its name, the time elapsed and an estimate of what is
    left, not one line per iteration. The estimate scales the time of the stages since the
    search (which holds most of the compilation) by the typical shares of the rest
    (:data:`STAGES`); before that there is none."""

    def __init__(self, stream: TextIO | None, skip: tuple[str, ...] = ()):
        self.stream = stream
        self.stages = [(n, w) for n, w in STAGES if n not in skip]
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
