"""What a suite measures on each configuration, and the references errors are taken against.

A measure has a *level*, the part of the pipeline it needs built:

- ``"quadrature"``: geometry, tessellation and the volume quadrature only;
- ``"kinematics"``: the whole preprocessing (:func:`smem_core.pipeline.build`);
- ``"mechanics"``: the kinematics plus the mechanics (:mod:`smem_core.bench.mechanics`).

and computes scalar ``values`` (and, for comparisons between configurations,
``arrays``) from the built artefacts. A :class:`Reference` turns values into
``errors`` (dimensionless, >= 0; the suite's ``error`` names the one plotted).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, ClassVar

import numpy as np

from ..errors import SmemError
from . import references
from .mechanics import FREQUENCIES

LEVELS = ("quadrature", "kinematics", "mechanics")


@dataclass(frozen=True)
class Measure:
    name: str
    level: str
    doc: str
    compute: Callable[[dict], tuple[dict, dict]]


def _quadrature(ctx: dict):
    return ctx["kin"].quadrature if "kin" in ctx else ctx["quadrature"]


def _volume(ctx):
    q = _quadrature(ctx)
    return {"volume": q.total_volume, "quadrature_points": len(q)}, {}


def _centroid(ctx):
    return {"centroid": _quadrature(ctx).centroid().tolist()}, {}


def _inertia(ctx):
    return {"inertia": _quadrature(ctx).inertia().tolist()}, {}


def _patch(ctx):
    err = references.affine_patch_error(ctx["kin"])
    return {"patch_position": err["position"], "patch_gradient": err["gradient"]}, {}


def _weights(ctx):
    kin = ctx["kin"]
    w = kin.weights
    arrays = {"weights": w.values.tocsr(), "weight_gradients": w.gradients, "size": float(kin.rest.size)}
    values = {"weight_sparsity": float(w.nonzero_fraction()), "fallback_points": int(np.count_nonzero(w.fallback))}
    return values, arrays


def _mechanics(name):
    def compute(ctx):
        return ctx["mechanics"].values(name), {}

    return compute


MEASURES: dict[str, Measure] = {
    m.name: m
    for m in (
        Measure("volume", "quadrature", "total volume of the quadrature (and its number of points)", _volume),
        Measure("centroid", "quadrature", "volume centroid of the quadrature", _centroid),
        Measure("inertia", "quadrature", "inertia tensor per unit density about the centroid", _inertia),
        Measure("patch_test", "kinematics", "largest errors of x and F on an affine motion (exact: 0)", _patch),
        Measure("weights", "kinematics", "blending weights and their gradients (compared between configurations)",
                _weights),
        Measure("tip_deflection", "mechanics", "static tip deflection of a cantilever under gravity [m]",
                _mechanics("tip_deflection")),
        Measure("end_deflection", "mechanics", "static deflection of a cantilever's free end face along the gravity, "
                "area mean [m]", _mechanics("end_deflection")),
        Measure("reaction_force", "mechanics", "static force of the moving held control points (a plate pressed "
                "into the model) on the body along their displacement [N]", _mechanics("reaction_force")),
        Measure("first_frequency", "mechanics", "first eigenfrequency of the pinned model [Hz]",
                _mechanics("first_frequency")),
        Measure("second_frequency", "mechanics", "second eigenfrequency of the pinned model [Hz]",
                _mechanics("second_frequency")),
        Measure("third_frequency", "mechanics", "third eigenfrequency of the pinned model [Hz]",
                _mechanics("third_frequency")),
        Measure("steps", "mechanics", "seconds per time step (median and spread)", _mechanics("steps")),
        Measure("twist_energy", "mechanics", "elastic energy of a small prescribed end twist [J]",
                _mechanics("twist_energy")),
    )
}


def level_of(names) -> str:
    """The deepest level the measures need."""
    unknown = [n for n in names if n not in MEASURES]
    if unknown:
        raise SmemError(f"unknown measure(s) {', '.join(unknown)}; known: {', '.join(MEASURES)}")
    return max((MEASURES[n].level for n in names), key=LEVELS.index, default="quadrature")


# ---------------------------------------------------------------------- references
class Reference:
    """Errors of a configuration's values. ``summary()``: what the reference is, for the report."""

    type = "none"
    #: the value of each config key a suite leaves out (read through :meth:`setting`)
    defaults: ClassVar[dict] = {}

    def __init__(self, config: dict):
        self.config = config

    def setting(self, key: str) -> Any:
        """Config key ``key``: the suite's value, else the class's declared default (None: none)."""
        return self.config[key] if key in self.config else self.defaults.get(key)

    def values(self, scene: dict) -> dict:
        """Reference values for a configuration's (resolved) scene."""
        return {}

    def errors(self, values: dict, scene: dict) -> dict:
        out = {}
        ref = self.values(scene)
        for key, exact in ref.items():
            if key in values and values[key] is not None and exact is not None:
                out[key] = relative_error(values[key], exact)
                if np.ndim(exact) == 0 and exact != 0:
                    out[key + "_signed"] = float(values[key]) / float(exact) - 1.0
        # errors that are their own reference (exact answer 0)
        for key in ("patch_position", "patch_gradient"):
            if key in values:
                out[key] = abs(float(values[key]))
        return out

    def summary(self, scene: dict) -> dict:
        return {"type": self.type, **_json_values(self.values(scene))}


def relative_error(value, exact) -> float:
    v, e = np.asarray(value, dtype=float), np.asarray(exact, dtype=float)
    scale = np.linalg.norm(e)
    if scale == 0.0:
        return float(np.linalg.norm(v - e))
    return float(np.linalg.norm(v - e) / scale)


def _json_values(d: dict) -> dict:
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()}


class ExactSolidReference(Reference):
    """Exact volume, centroid and inertia of the generated solid of each configuration's geometry."""

    type = "exact_solid"

    def values(self, scene):
        s = references.exact_solid(scene["geometry"])
        return {"volume": s.volume, "centroid": s.centroid, "inertia": s.inertia}

    def errors(self, values, scene):
        s = references.exact_solid(scene["geometry"])
        out = {}
        if "volume" in values:
            out["volume"] = abs(values["volume"] - s.volume) / s.volume
        if "centroid" in values:
            out["centroid"] = float(np.linalg.norm(np.asarray(values["centroid"]) - s.centroid)) / s.volume ** (1 / 3)
        if "inertia" in values:
            out["inertia"] = relative_error(values["inertia"], s.inertia)
        return out


#: a reference setting whose default depends on the beam (:meth:`CantileverReference._pick` resolves it)
BY_BEAM = object()


class CantileverReference(Reference):
    """The cantilever of each configuration's scene (:meth:`Cantilever.from_scene`).

    Config keys ``tip_deflection`` and ``first_frequency`` pick the reference value: a number,
    ``"design"`` (the converged 3-D values of docs/design.md section 13; the default for that beam),
    ``"timoshenko"``, ``"euler_bernoulli"`` or ``"peer"`` (the in-run FEM P2 extrapolation,
    set by the harness; the default for other beams). With ``twist_angle`` [rad], ``twist_energy``
    is referenced too: ``"saint_venant"`` (free-warping torsion, the default), ``"peer"`` (the in-run
    FEM P2 extrapolation of the warping-restrained twist) or a number. ``second_frequency`` and
    ``third_frequency`` are referenced when the config names them: ``"peer"`` or a number.
    """

    type = "cantilever"
    #: tip_deflection and first_frequency default by the beam (:data:`BY_BEAM`): "design" for the design beam,
    #: else "peer"
    defaults = {"tip_deflection": BY_BEAM, "first_frequency": BY_BEAM, "twist_energy": "saint_venant"}

    def __init__(self, config):
        super().__init__(config)
        self.peer_values: dict = {}

    def beam(self, scene) -> references.Cantilever:
        try:
            return references.Cantilever.from_scene(scene)
        except (ValueError, KeyError) as exc:
            raise SmemError(f"reference cantilever: {exc}") from None

    def _pick(self, key, beam):
        choice = self.setting(key)
        if choice is BY_BEAM:
            choice = "design" if beam.is_design_beam() else "peer"
        if isinstance(choice, (int, float)):
            return float(choice)
        analytic = {
            "tip_deflection": {"timoshenko": beam.timoshenko_tip_deflection,
                               "euler_bernoulli": beam.euler_bernoulli_tip_deflection},
            "first_frequency": {"timoshenko": beam.timoshenko_frequency,
                                "euler_bernoulli": beam.euler_bernoulli_frequency},
        }[key]
        if choice == "design":
            if not beam.is_design_beam():
                raise SmemError(f"reference {key}: 'design' holds for the reference cantilever of docs/design.md only; use 'peer' or "
                                "'timoshenko'")
            return references.DESIGN_TIP_DEFLECTION if key == "tip_deflection" else references.DESIGN_FIRST_FREQUENCY
        if choice == "peer":
            return self.peer_values.get(key)
        if choice in analytic:
            return analytic[choice]()
        raise SmemError(f"reference {key}: unknown choice {choice!r}; use a number, design, timoshenko, "
                        "euler_bernoulli or peer")

    def values(self, scene):
        beam = self.beam(scene)
        out = {"tip_deflection": self._pick("tip_deflection", beam),
               "first_frequency": self._pick("first_frequency", beam)}
        for key in FREQUENCIES[1:]:
            if key in self.config:
                out[key] = number_or_peer(key, self.config[key], self.peer_values)
        if "twist_angle" in self.config:
            choice = self.setting("twist_energy")
            if isinstance(choice, (int, float)):
                out["twist_energy"] = float(choice)
            elif choice == "peer":
                out["twist_energy"] = self.peer_values.get("twist_energy")
            elif choice == "saint_venant":
                out["twist_energy"] = beam.torsion_energy(float(self.config["twist_angle"]))
            else:
                raise SmemError(f"reference twist_energy: unknown choice {choice!r}; use a number, saint_venant "
                                "or peer")
        return out

    def summary(self, scene):
        beam = self.beam(scene)
        analytic = beam.summary()
        if "twist_angle" in self.config:
            analytic["saint_venant_twist_energy"] = beam.torsion_energy(float(self.config["twist_angle"]))
        return {"type": self.type, "choices": dict(self.config), **_json_values(self.values(scene)),
                "analytic": analytic}


class BaselineReference(Reference):
    """Compare arrays with those of a partner configuration: the same sweep point with ``where`` set.

    Errors: ``weights`` = max |w - w_partner|, ``weight_gradients`` = max |grad w - grad w_partner| times the
    model size (both dimensionless). Filled in by the harness once every configuration ran.
    """

    type = "baseline"
    defaults = {"where": {}}

    def errors(self, values, scene):
        return Reference.errors(self, values, scene)

    @staticmethod
    def compare(arrays: dict, partner: dict) -> dict:
        out = {}
        if "weights" in arrays and "weights" in partner:
            a, b = arrays["weights"], partner["weights"]
            if a.shape != b.shape:
                raise SmemError(f"baseline: weights of shape {a.shape} against {b.shape}; the partner must use the "
                                "same quadrature")
            d = (a - b).tocsr()
            out["weights"] = float(np.max(np.abs(d.data))) if d.nnz else 0.0
            ga, gb = arrays.get("weight_gradients"), partner.get("weight_gradients")
            if ga is not None and gb is not None:
                out["weight_gradients"] = _gradient_difference(a, ga, b, gb) * arrays["size"]
        return out

    def summary(self, scene):
        return {"type": self.type, "where": self.config.get("where")}


def _gradient_difference(a, ga, b, gb) -> float:
    """max |grad w_a - grad w_b| over the union of the two sparsity patterns (absent entries: 0)."""
    import scipy.sparse as sp

    best = 0.0
    for d in range(3):
        A = sp.csr_matrix((ga[:, d], a.indices, a.indptr), shape=a.shape)
        B = sp.csr_matrix((gb[:, d], b.indices, b.indptr), shape=b.shape)
        D = (A - B).tocsr()
        if D.nnz:
            best = max(best, float(np.max(np.abs(D.data))))
    return best


def number_or_peer(key: str, choice: Any, peer_values: dict) -> float | None:
    """A reference value chosen as a number or ``"peer"`` (the in-run FEM peer's, None until it has run)."""
    if isinstance(choice, (int, float)) and not isinstance(choice, bool):
        return float(choice)
    if choice == "peer":
        return peer_values.get(key)
    raise SmemError(f"reference {key}: unknown choice {choice!r}; use a number or peer")


class PeerReference(Reference):
    """The in-run FEM peer's answers (set by the harness): for curved solids with no closed form.

    Config keys name the measures it references (``end_deflection``, ``reaction_force``, ``first_frequency``,
    ``second_frequency``, ``third_frequency``, ``twist_energy``): ``"peer"``
    (the P2 peer's Richardson extrapolation in the element size, or its finest answer) or a number.
    """

    type = "peer"

    def __init__(self, config):
        super().__init__(config)
        self.peer_values: dict = {}

    def values(self, scene):
        return {key: number_or_peer(key, choice, self.peer_values) for key, choice in self.config.items()}


class ClosedFormReference(Reference):
    """Values the suite gives, one number per measure (``{"type": "closed_form", "twist_energy": 0.0189}``), for
    a problem with an exact answer that the suite's description derives (Saint-Venant torsion of a round bar)."""

    type = "closed_form"

    def values(self, scene):
        out = {}
        for key, value in self.config.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise SmemError(f"reference {key}: a closed_form reference gives numbers, got {value!r}")
            out[key] = float(value)
        return out


REFERENCES = {cls.type: cls for cls in (Reference, ExactSolidReference, CantileverReference, BaselineReference,
                                        PeerReference, ClosedFormReference)}


def make_reference(config: dict | None) -> Reference:
    """The reference of a suite's ``reference`` object (validated: it has a ``type``; the suite's default is
    ``{"type": "none"}``); None: no reference."""
    if not config:
        return Reference({})
    kind = config.get("type")
    if kind not in REFERENCES:
        raise SmemError(f"unknown reference type {kind!r}; known: {', '.join(REFERENCES)}")
    return REFERENCES[kind]({k: v for k, v in config.items() if k != "type"})


def value_error(values: dict[str, Any], errors: dict, name: str | None) -> float | None:
    """The suite's primary error (``name``), or None."""
    if not name:
        return None
    v = errors.get(name)
    return None if v is None else float(v)
