"""What writers that write at the end of a run (the USD file, previews) keep per frame, and what
they record about the run (frame rate, length unit)."""
from __future__ import annotations

import numpy as np

from smem_core.output import frame_name, frame_of


class FrameStore:
    """The control points of the frames a writer has seen, one ``frame_000042.npz`` per frame
    (arrays ``q`` (N, 3) [model units] and ``time`` [s]) in the writer's folder.

    They are frame files of the run folder, so a resumed run keeps those of the complete
    frames and loses the others, and a writer that builds its output from them at the end
    writes what an uninterrupted run writes.
    """

    def __init__(self, writer):
        self.run = writer.run
        self.folder = writer.folder

    def save(self, frame: int, time: float, q: np.ndarray) -> None:
        """Keep frame ``frame`` (simulated ``time`` [s], control points ``q`` (N, 3))."""
        q = np.asarray(q, dtype=float).reshape(-1, 3)

        def write(tmp):
            with open(tmp, "wb") as f:
                np.savez(f, q=q, time=np.float64(time))

        self.run.write_file(self.folder / frame_name(frame, ".npz"), write, frame=frame)

    def frames(self) -> list[int]:
        """The kept frames that are complete in the run folder, in order."""
        done = {e["frame"] for e in self.run.completed_frames()}
        kept = (frame_of(p.name) for p in self.folder.glob("frame_*.npz"))
        return sorted(k for k in kept if k is not None and k in done)

    def load(self, frame: int) -> tuple[float, np.ndarray]:
        """``(time [s], q (N, 3))`` of a kept frame."""
        with np.load(self.folder / frame_name(frame, ".npz"), allow_pickle=False) as data:
            return float(data["time"]), np.asarray(data["q"], dtype=float)


def frame_rate(scene) -> float | None:
    """Frames per second of a run of ``scene``: ``1 / (dt * steps_per_frame)`` (a static solver:
    its pseudo-time step ``1 / steps``), or None without a scene or an integrator. ``scene``: the run's
    loaded :class:`~smem_core.scene.Scene` (defaults filled)."""
    if scene is None or scene.get("integrator") is None:
        return None
    steps = int(scene.get("steps"))
    dt = scene.stage("integrator").time_step(steps)
    return 1.0 / (dt * int(scene.get("steps_per_frame")))


def length_unit(scene) -> str:
    """The scene's ``length_unit`` (``"m"`` without a scene)."""
    return "m" if scene is None else str(scene.get("length_unit"))


def gravity_axis(scene) -> int | None:
    """Index (0, 1, 2) of the coordinate axis the scene's first gravity load mostly points along."""
    for load in (scene.get("loads") or []) if scene is not None else []:
        if load.get("type") == "gravity":
            a = np.abs(np.asarray(load["acceleration"], dtype=float))
            if a.max() > 0:
                return int(np.argmax(a))
    return None
