"""The identification's report as a typed record (``identification.json``)."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, fields
from typing import Any


@dataclass
class IdentificationReport(Mapping[str, Any]):
    """What ``identify.identify`` reports, one field per key of ``identification.json`` (in
    its order). :meth:`to_json` gives the file's content; read-only ``report["key"]`` works
    too (a ``Mapping``), for code written against the plain dict."""

    status: str  # "ok", "failed", "inadequate" or "not_determined" (identify.verdict)
    problems: list[str]  # why the fit is not accepted (empty when ok)
    free: list[str]  # the fitted parameters
    logs: list[str]  # names of the fitted logs
    heldout_logs: list[str]
    parameters: dict[str, dict[str, Any]]  # per free parameter: value, unit, ci95, ...
    valve_nulls: dict[str, float]
    flow_gain: dict[str, Any]  # the product Cd Kv Kva, with its interval
    correlation: dict[str, Any]  # names and matrix of the free parameters' correlations
    identifiability: dict[str, Any]  # verdict, pairs, not and poorly determined
    fit: dict[str, Any]  # NRMSE per fitted log (multiple shooting, free run)
    heldout_fit: dict[str, Any]  # NRMSE per held-out log (free run)
    adequacy: dict[str, Any]  # do the residuals look like the logs' noise
    initial_spools: dict[str, Any]
    noise_model: dict[str, Any]  # assumed and estimated noise, interval method and scope
    optimizer: dict[str, Any]  # segments, search, Levenberg-Marquardt, scans
    second_opinion: dict[str, Any]  # scipy.optimize.least_squares
    timing_s: dict[str, float]  # seconds per stage
    params: dict[str, float]  # the identified plant (params.json)
    params_note: str | None = None  # only when the valve nulls were fitted

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_json(self) -> dict[str, Any]:
        """``identification.json``'s content (without the figures' names, which the writer
        adds): every field in order, ``params_note`` only when set."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        if out["params_note"] is None:
            del out["params_note"]
        return out

    def __getitem__(self, key: str) -> Any:
        if key not in self._keys():
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(self._keys())

    def __len__(self) -> int:
        return len(self._keys())

    def _keys(self) -> list[str]:
        return [f.name for f in fields(self) if f.name != "params_note" or self.params_note]
