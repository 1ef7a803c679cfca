"""Field metadata for stage parameters: the one helper every stage's config dataclass uses, so
app/config.py can validate and document each setting (unit, inclusive bounds, a note).

    voxel_size: float = field(default=0.004, metadata=spec("m", 0.001, 0.05, "carving resolution"))
"""
from __future__ import annotations


def spec(unit: str = "", lo: float | None = None, hi: float | None = None, doc: str = "") -> dict:
    """Metadata of one setting: its unit, inclusive bounds (each element of a tuple) and a note."""
    return {"unit": unit, "lo": lo, "hi": hi, "doc": doc}
