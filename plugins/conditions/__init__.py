"""Built-in Dirichlet conditions: pinned control points, a prescribed translation and a prescribed rigid rotation."""
import numpy as np

from smem_core import hookimpl
from smem_core.errors import SmemError
from smem_core.params import Param
from smem_core.stages import BoundaryCondition
from smem_core.stages.conditions import REGION_PARAM


class Pin(BoundaryCondition):
    """Holds the selected control points at their rest positions."""

    type = "pin"
    params = {"region": REGION_PARAM}

    def motion(self, rest, unit, where):
        rest = np.array(rest, dtype=float)
        zero = np.zeros_like(rest)
        return lambda t: (rest, zero)


class PrescribedTranslation(BoundaryCondition):
    """Moves the selected control points together: a translation at a constant velocity (a plate pressed into
    the model, a clamp pulled), until it has gone ``total_distance``."""

    type = "prescribed_translation"
    params = {
        "region": REGION_PARAM,
        "velocity": Param("vector3", "velocity of the translation", default=[0.0, 0.0, 0.0],
                          unit="model length/s"),
        "total_distance": Param("number", "distance after which the motion holds; null for none", default=None,
                                unit="model length", extra={"type": ["number", "null"], "minimum": 0}),
    }

    def displacement(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``(displacement (3,), velocity (3,))`` [model length, model length/s] at time t [s]: ``velocity t``
        until its length reaches ``total_distance``, then held there."""
        v = np.asarray(self.config["velocity"], dtype=float)
        total = self.config["total_distance"]
        d = v * float(t)
        speed = float(np.linalg.norm(v))
        if total is not None and speed > 0.0 and speed * float(t) >= float(total):
            return v / speed * float(total), np.zeros(3)
        return d, v

    def motion(self, rest, unit, where):
        if not np.all(np.isfinite(np.asarray(self.config["velocity"], dtype=float))):
            raise SmemError(f"{where}.velocity: must be three finite numbers, got {self.config['velocity']}")
        rest = np.array(rest, dtype=float)

        def at(t: float):
            d, v = self.displacement(t)
            return rest + d * unit, np.broadcast_to(v * unit, rest.shape).copy()

        return at


def rotation_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation by ``angle`` [rad] about the unit vector ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=float)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


class PrescribedRotation(BoundaryCondition):
    """Moves the selected control points rigidly: a rotation about an axis at a constant rate."""

    type = "prescribed_rotation"
    params = {
        "region": REGION_PARAM,
        "axis": Param("vector3", "rotation axis (any length; right-handed)", default=[1.0, 0.0, 0.0]),
        "center": Param("vector3", "a point on the axis", default=[0.0, 0.0, 0.0], unit="model length"),
        "angular_velocity": Param("number", "rotation rate", default=1.0, unit="rad/s"),
        "total_angle": Param("number", "angle after which the motion holds; null for none", default=None, unit="rad",
                             extra={"type": ["number", "null"]}),
    }

    def angle(self, t: float) -> tuple[float, float]:
        """``(angle [rad], rate [rad/s])`` at time t: ``omega t`` until ``|angle|`` reaches the total angle."""
        w = float(self.config["angular_velocity"])
        total = self.config["total_angle"]
        theta = w * float(t)
        if total is not None and abs(theta) >= abs(float(total)):
            return float(np.sign(w) * abs(float(total))), 0.0
        return theta, w

    def motion(self, rest, unit, where):
        axis = np.asarray(self.config["axis"], dtype=float)
        norm = float(np.linalg.norm(axis))
        if not np.isfinite(norm) or norm == 0.0:
            raise SmemError(f"{where}.axis: must be a non-zero vector, got {self.config['axis']}")
        axis = axis / norm
        center = np.asarray(self.config["center"], dtype=float) * unit - self.origin  # about the model's origin
        r0 = np.array(rest, dtype=float) - center

        def at(t: float):
            theta, rate = self.angle(t)
            R = rotation_matrix(axis, theta)
            r = r0 @ R.T
            return center + r, rate * np.cross(axis, r)

        return at


CONDITIONS = (Pin, PrescribedTranslation, PrescribedRotation)


@hookimpl
def smem_register(registry):
    for cls in CONDITIONS:
        registry.add_boundary_condition(cls)
