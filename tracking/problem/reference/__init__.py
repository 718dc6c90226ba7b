"""Reference trajectories: one module per kind, listed in ``KINDS``."""

from tracking.problem.reference.base import MAX_ANGLE, Reference
from tracking.problem.reference.circle import Circle
from tracking.problem.reference.csv_file import CsvReference
from tracking.problem.reference.lissajous import Lissajous

KINDS: dict[str, type[Reference]] = {cls.kind: cls for cls in (Lissajous, Circle, CsvReference)}

__all__ = ["KINDS", "MAX_ANGLE", "Circle", "CsvReference", "Lissajous", "Reference"]
