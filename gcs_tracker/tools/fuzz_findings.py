"""What a fuzz run found: crashes, state corruptions and throughput, per target.

A *crash* is an exception that escaped the code under test (anything but the
documented typed rejection) or an error the code caught in a last-resort handler (a
bug it survived). A *corruption* is a broken invariant after an input: counters that do
not add up, state left non-finite or out of bounds, a refused input that changed state.
Each finding names the seed and the index of the input that revealed it; the input's
bytes are written to ``OUT/<target>-seed<S>-<index>.bin`` (a fix's topic beside it in
``.topic``), so ``gcs-tracker fuzz --target T --seed S`` reproduces it.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

#: findings kept in full per kind (all are counted)
MAX_KEPT = 20


@dataclass(frozen=True)
class Finding:
    """One crash or corruption, with what reproduces it."""

    kind: str  # "crash" or "corruption"
    target: str
    seed: int
    index: int
    mutation: str
    what: str
    saved: str | None  # file holding the input's bytes

    def as_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "target": self.target,
            "seed": self.seed,
            "index": self.index,
            "mutation": self.mutation,
            "what": self.what,
            "saved": self.saved,
        }


@dataclass
class TargetReport:
    """The outcome of fuzzing one target."""

    target: str
    seed: int
    out: Path
    n_inputs: int = 0
    n_crashes: int = 0
    n_corruptions: int = 0
    elapsed_s: float = 0.0
    findings: list[Finding] = field(default_factory=list)
    outcomes: Counter[str] = field(default_factory=Counter)  # what became of the inputs
    mutations: Counter[str] = field(default_factory=Counter)  # how the inputs were made
    _t0: float = field(default_factory=time.perf_counter, repr=False)

    @property
    def inputs_per_s(self) -> float:
        return self.n_inputs / self.elapsed_s if self.elapsed_s > 0 else 0.0

    def finish(self) -> TargetReport:
        self.elapsed_s = time.perf_counter() - self._t0
        return self

    def record(
        self, kind: str, index: int, mutation: str, what: str, data: bytes, topic: str | None
    ) -> None:
        """Count a finding; keep the first few in full with the input saved to a file."""
        if kind == "crash":
            self.n_crashes += 1
        else:
            self.n_corruptions += 1
        saved = None
        if sum(1 for f in self.findings if f.kind == kind) < MAX_KEPT:
            saved = str(self._save(index, data, topic))
            self.findings.append(
                Finding(kind, self.target, self.seed, index, mutation, what[:400], saved)
            )

    def _save(self, index: int, data: bytes, topic: str | None) -> Path:
        self.out.mkdir(parents=True, exist_ok=True)
        stem = self.out / f"{self.target}-seed{self.seed}-{index}"
        path = stem.with_suffix(".bin")
        path.write_bytes(data)
        if topic is not None:
            stem.with_suffix(".topic").write_text(topic, "utf-8", errors="surrogatepass")
        return path

    def as_dict(self) -> dict[str, Any]:
        return {
            "target": self.target,
            "seed": self.seed,
            "n_inputs": self.n_inputs,
            "elapsed_s": round(self.elapsed_s, 3),
            "inputs_per_s": round(self.inputs_per_s, 1),
            "crashes": self.n_crashes,
            "corruptions": self.n_corruptions,
            "findings": [f.as_dict() for f in self.findings],
            "outcomes": dict(sorted(self.outcomes.items())),
            "mutations": dict(sorted(self.mutations.items())),
        }


def all_finite(value: object) -> bool:
    """True if every number in ``value`` (floats, arrays, dataclasses, tuples) is finite."""
    if isinstance(value, bool | int | str | type(None)):
        return True
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, np.ndarray):
        return value.dtype.kind not in "fc" or bool(np.all(np.isfinite(value)))
    if isinstance(value, np.generic):
        return bool(np.all(np.isfinite(value))) if value.dtype.kind in "fc" else True
    if isinstance(value, tuple | list):
        return all(all_finite(v) for v in value)
    if isinstance(value, dict):
        return all(all_finite(v) for v in value.values())
    fields = getattr(value, "__dataclass_fields__", None)
    if fields is not None:
        return all(all_finite(getattr(value, name)) for name in fields)
    return True
