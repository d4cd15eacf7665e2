"""Geometry sources: where a scene's model comes from (a file, or a generator).

Every source also takes the options shared by all sources (:data:`SHARED_PARAMS`), applied by
:meth:`GeometrySource.model` after :meth:`GeometrySource.load`: today ``refine`` (split parts
by knot insertion, exact in geometry).
"""
from __future__ import annotations

from abc import abstractmethod
from pathlib import Path

from ..geometry import Model
from ..params import Param
from ..refinement import refine_model
from .base import Stage

REFINE_SCHEMA = {
    "type": ["object", "null"],
    "additionalProperties": False,
    "properties": {
        "u": {"type": "integer", "minimum": 1, "maximum": 256},
        "v": {"type": "integer", "minimum": 1, "maximum": 256},
        "length": {"type": ["number", "null"], "exclusiveMinimum": 0},
        "parts": {"type": ["array", "null"], "items": {"type": "string"}},
    },
}

#: options every geometry source takes, whatever its own parameters
SHARED_PARAMS: dict[str, Param] = {
    "refine": Param(
        "json",
        "split every NURBS part by knot insertion (the geometry is unchanged; more parts and DOFs): "
        '{"u": n, "v": m} pieces of equal parameter length per direction, or {"length": h} pieces no longer '
        'than h along each direction; "parts": [names] limits it to those parts; null: no refinement. '
        "The knob that trades accuracy for speed on every model (docs/convergence.md)",
        default=None, unit="pieces or model length", schema=REFINE_SCHEMA,
    ),
}


class GeometrySource(Stage):
    """Produces the model (list of parts) of a scene."""

    kind = "geometry"
    params = dict(SHARED_PARAMS)

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        # every source takes the shared options (a subclass's own declaration of one wins)
        own = cls.__dict__.get("params")
        if own is not None:
            cls.params = {**SHARED_PARAMS, **own}

    @abstractmethod
    def load(self) -> Model:
        """The model as the source gives it; file paths in ``self.config`` are already absolute."""

    def model(self) -> Model:
        """The model with the shared options applied (refinement); what a scene simulates."""
        model, report = refine_model(self.load(), self.config.get("refine"))
        if report:
            model.refinement = report
        return model


class ModelFileSource(GeometrySource):
    """A geometry source that reads one model file given by ``path``."""

    #: file suffixes (lower case, with dot) this source reads
    suffixes: tuple[str, ...] = ()

    @abstractmethod
    def read(self, path: Path) -> Model:
        """Read the file at ``path``."""

    def load(self) -> Model:
        return self.read(Path(self.config["path"]))
