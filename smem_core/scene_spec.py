"""The shape of a scene: its sections, plain parameters and stage slots.

Stage slots hold ``{"type": <registered name>, ...}`` objects whose parameters
come from the registered class; everything else is declared here, so the
validator, ``smem schema`` and ``docs/scene.md`` all read one description.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .monitor import MONITOR_PARAMS
from .formulations import DEFAULT, FORMULATIONS
from .params import Param


@dataclass(frozen=True)
class Slot:
    """A place in the scene that selects stages of one kind.

    path: dotted location (``"kinematics.weights"``); many: a list of stages;
    default: what an absent slot becomes (``None``: stays absent; a list for a ``many`` slot).
    """

    path: str
    kind: str
    doc: str
    many: bool = False
    default: Any = None
    required: bool = False


SLOTS: tuple[Slot, ...] = (
    Slot("geometry", "geometry", "where the model comes from: a model file or a generated solid", required=True),
    Slot("kinematics.origins", "origins", "which parts share a translation (default: from kinematics.formulation)",
         default=FORMULATIONS[DEFAULT]["kinematics.origins"]),
    Slot("kinematics.weights", "weighting", "blending weights of the parts' polynomials (default: from "
         "kinematics.formulation)", default=FORMULATIONS[DEFAULT]["kinematics.weights"]),
    Slot("quadrature", "quadrature", "volume quadrature points inside the model (default: from "
         "kinematics.formulation)", default=FORMULATIONS[DEFAULT]["quadrature"]),
    Slot("materials", "material", "materials, each assigned to parts", many=True),
    Slot("boundary_conditions", "boundary_condition", "pinned or prescribed control points", many=True),
    Slot("loads", "load", "external forces", many=True),
    Slot("terms", "term", "energy terms added to elasticity, the coupling error and the loads (contact, "
         "springs, damping); each is summed by the integrator", many=True),
    Slot("integrator", "integrator", "time integrator or static solver; a scene without one is preprocessed only"),
    Slot("output", "writer", "what a run writes, frame by frame; absent: the run as one USD file, the last "
         "frame as .3dm (its NURBS parts) and previews of the motion (PNG, GIF); [] writes only checkpoints",
         many=True, default=[{"type": "usd"}, {"type": "rhino3dm", "last_only": True, "other_parts": "skip"},
                             {"type": "png"}]),
)

#: what a body of a multi-body scene (``bodies``) may hold besides its ``name``: the keys that describe one
#: model; every other key (loads, terms, coupling, integrator, output, steps, ...) stays top-level for all bodies
BODY_KEYS: tuple[str, ...] = ("geometry", "kinematics", "quadrature", "materials", "boundary_conditions",
                              "initial_velocity", "initial_angular_velocity")

#: a body's own plain parameters (its other keys are those of :data:`BODY_KEYS`, as at the top level)
BODY_PARAMS: dict[str, Param] = {
    "name": Param("string", "the body's name (unique in the scene; default body<i>): summaries, info and the USD "
                  "prim of the body use it", default=None, extra={"type": ["string", "null"]}),
}

BODIES_PARAM = Param(
    "json",
    "several bodies in one scene: a list of objects, each with its own geometry (required), and optionally name, "
    "kinematics, quadrature, materials, boundary_conditions, initial_velocity and initial_angular_velocity, as the "
    "top level takes them for one body (those keys are then refused at the top level). Each body is preprocessed "
    "on its own (its own cache entry, no kinematic coupling between bodies); loads, terms, coupling, integrator, "
    "output and the other top-level keys apply to every body. Region boxes, centres and positions stay in scene "
    "coordinates; part indices and names are the body's own. null: one body, given by the top-level keys",
    default=None, schema={"type": ["array", "null"], "minItems": 1, "items": {"type": "object"}},
)


#: plain parameters, by section ("" = top level)
SECTIONS: dict[str, dict[str, Param]] = {
    "": {
        "name": Param("string", "a name for the scene (used in outputs)", default=""),
        "description": Param("string", "free text", default=""),
        "steps": Param("integer", "number of time steps (or load steps) a run takes (at most 1e8: a run of more "
                       "steps would take days even at a millisecond a step)", default=100, minimum=0, maximum=10 ** 8),
        "steps_per_frame": Param("integer", "time steps between written frames (frame 0 is the initial state)",
                                 default=1, minimum=1),
        "initial_velocity": Param("vector3", "velocity of the model at t = 0 (a rigid translation; pinned points "
                                  "follow their conditions)", unit="m/s", default=[0.0, 0.0, 0.0]),
        "initial_angular_velocity": Param("vector3", "angular velocity of the model at t = 0 about its centre of mass "
                                          "(a rigid rotation, added to initial_velocity)", unit="rad/s",
                                          default=[0.0, 0.0, 0.0]),
        "length_unit": Param(
            "string",
            "the model's length unit; materials, gravity and forces stay in SI units (Pa, kg/m^3, m/s^2, N), "
            "positions in the scene (boxes, centres) are in model units",
            default="m", choices=("m", "cm", "mm", "in", "ft"),
        ),
        "bodies": BODIES_PARAM,
    },
    "coupling": {
        "kappa": Param(
            "number",
            "error-term stiffness: gamma = kappa E / l (dimensionless; small leaves unjoined parts loosely coupled, "
            "large locks)",
            default=1.0, minimum=0,
        ),
        "kappa_mass": Param(
            "json", "error-term mass: mu_E = kappa_mass rho l (dimensionless); null: 0.001 kappa with the kernel error "
            "term, 0.1 kappa with blend or own, so that the motions only the error term holds keep their frequencies, "
            "sqrt(kappa E / (kappa_mass rho)) / l, whatever kappa (with kernel, above a stocky body's first modes)",
            default=None, schema={"type": ["number", "null"], "minimum": 0},
        ),
        "length": Param(
            "json", "the model length l of gamma and mu_E; null: the bounding-box diagonal", default=None,
            unit="model length", schema={"type": ["number", "null"], "exclusiveMinimum": 0},
        ),
        "error": Param(
            "string", "what the error term compares with the surface: blend (the paper: the blended map), own "
            "(each part's own polynomial; held parts keep the blended map with kappa_held) or kernel (own, "
            "restricted to what surface modes the fits do not see can change, so the answer does not depend on "
            "kappa; docs/convergence.md). Default: from kinematics.formulation",
            default=FORMULATIONS[DEFAULT]["coupling.error"], choices=("blend", "own", "kernel"),
        ),
        "surface": Param(
            "string", "the surface the writers write and the contact terms touch: map (per part, the NURBS surface "
            "that fits the deformation map best over the part's surface samples, area-weighted, prescribed control "
            "points kept: the body the mechanics moves) or control_points (the control points as solved; with the "
            "kernel error term nothing ties them to the map, and a contact moves them along motions the map "
            "barely carries: a block on a slope had them 1.1 cm inside the plane while its map stayed 0.74 mm "
            "above). Default: from kinematics.formulation (convergent: map; paper: control_points, whose blend "
            "error term ties them to the map)",
            default=FORMULATIONS[DEFAULT]["coupling.surface"], choices=("map", "control_points"),
        ),
        "kappa_held": Param(
            "number", "with error = own or kernel: the held parts' term gamma_D = kappa_held E / l_p (l_p: the "
            "part's size); a penalty that acts as a constraint from 1e4 on with held = moments",
            default=1e4, exclusive_minimum=0,
        ),
        "held": Param(
            "string", "with error = own or kernel: what the held parts' term compares, the blended map against "
            "the prescribed surface: moments (its mismatch's moments up to the fit order on each held part; "
            "does not lock) or samples (the mismatch at every sample: locks as kappa_held grows); "
            "docs/convergence.md",
            default="moments", choices=("moments", "samples"),
        ),
    },
    "kinematics": {
        "order": Param("integer", "polynomial order of each part's fit (1 linear, 2 quadratic)", default=2, choices=(1, 2)),
        "formulation": Param(
            "string", "the preset that fills fit, origins, weights, quadrature and coupling.error where the scene "
            "leaves them out: convergent (converges under geometry.refine on curved multi-patch models) or paper "
            "(the published method); docs/convergence.md", default=DEFAULT, choices=tuple(FORMULATIONS),
        ),
        "fit": Param(
            "string", "per_part: one polynomial per part (the paper); shared: one per origin, fitted to all its "
            "parts (reproduces quadratic motions of a cell; docs/convergence.md); shared_local: shared plus "
            "each part's own fit of what the shared polynomial leaves at its samples (lets a section warp). "
            "Default: from kinematics.formulation",
            default=FORMULATIONS[DEFAULT]["kinematics.fit"], choices=("per_part", "shared", "shared_local"),
        ),
        "weight_gradients": Param(
            "boolean",
            "include the gradients of the blending weights in F (false: the paper's F, which is not the gradient of x)",
            default=True,
        ),
    },
    "kinematics.samples": {
        "rule": Param(
            "string", "1-D rule per knot span of the surface samples", default="gauss_legendre",
            choices=("gauss_legendre", "gauss_lobatto"),
        ),
        "extra": Param("integer", "sample points per span and direction beyond degree + 1", default=1, minimum=0, maximum=16),
    },
    "monitor": MONITOR_PARAMS,
    "runtime": {
        "arch": Param(
            "json", "the taichi backend the kernels (per-point materials, ray caster) run on: cpu, cuda, vulkan, "
            "or gpu (whichever GPU backend is found); always in double precision, and a backend without it or "
            "absent on the machine is an error; the sparse solves stay on the CPU; null: the SMEM_ARCH "
            "environment variable, else cpu (SMEM_ARCH also wins over a value given here)",
            default=None, schema={"enum": [None, "cpu", "cuda", "vulkan", "gpu"]},
        ),
    },
    "tessellation": {
        "resolution": Param(
            "integer", "triangles' subdivisions per knot span, for ray casting and display", default=8, minimum=1, maximum=256
        ),
    },
}

SECTION_DOCS = {
    "": "the scene",
    "kinematics": "the shape-matching kinematics: fit order, samples, weights and origins",
    "kinematics.samples": "surface samples used for fitting and area integrals",
    "monitor": "limits a run is checked against; a run that breaks one stops as diverged (exit status 3), "
               "every frame before it kept",
    "runtime": "where the kernels run (taichi backend)",
    "tessellation": "triangle meshes of the parts, used for ray casting and output",
    "coupling": "the error term that couples the parts' fits to their surfaces (docs/design.md section 10.2)",
}


def section_keys(section: str) -> list[str]:
    """Every key allowed in a section: its parameters, sub-sections and slots."""
    prefix = f"{section}." if section else ""
    keys = list(SECTIONS.get(section, {}))
    for name in SECTIONS:
        if name.startswith(prefix) and name != section and "." not in name[len(prefix):]:
            keys.append(name[len(prefix):])
    for slot in SLOTS:
        if slot.path.startswith(prefix) and "." not in slot.path[len(prefix):]:
            keys.append(slot.path[len(prefix):])
    return keys
