"""Previews of a run that show its motion: PNG pictures of chosen frames and an animated GIF.

Every picture of a run is drawn at its end, from the control points kept per frame
(:class:`~.frames.FrameStore`), with one camera and one frame of axes for the whole run,
chosen from the model and the way it moves: the screen's up axis is the coordinate axis
along which the model moves most, the view looks mostly along the model's thinnest
other axis, tilted so that the model reads as a solid. The rest shape is drawn as a grey
ghost behind the deformed one, which is coloured by the magnitude of its displacement on
one colour scale for the whole run.

The triangles are projected orthographically and drawn back to front with matplotlib's 2-D
Agg canvas (no pyplot): its 3-D axes rescale to each picture's contents and sort by
centroid depth anyway, and a fixed camera for a whole run needs the projection in hand.
The GIF is assembled with Pillow (a dependency of matplotlib).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smem_core.params import Param
from smem_core.stages import Writer

from .frames import FrameStore, length_unit
from .tessellated import ModelMesh

#: name of the animated preview in the writer's folder
ANIMATION_NAME = "preview.gif"


@dataclass(frozen=True)
class Camera:
    """An orthographic view: screen axes ``right``, ``up`` and ``toward`` the viewer (unit (3,) vectors,
    right-handed) and the fixed picture window ``lo``, ``hi`` (2,) in screen coordinates [model units]."""

    right: np.ndarray
    up: np.ndarray
    toward: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    def project(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Screen coordinates (nv, 2) and depth (nv,) (larger: nearer the viewer) of points ``x`` (nv, 3)."""
        return np.stack([x @ self.right, x @ self.up], axis=1), x @ self.toward


def _direction(up: np.ndarray, depth: np.ndarray, side: np.ndarray, elevation: float, azimuth: float) -> np.ndarray:
    """Unit vector toward the viewer: ``elevation`` [deg] above the plane normal to ``up``,
    turned ``azimuth`` [deg] from ``depth`` toward ``side``."""
    el, az = np.radians(elevation), np.radians(azimuth)
    w = np.cos(el) * (np.cos(az) * depth + np.sin(az) * side) + np.sin(el) * up
    return w / np.linalg.norm(w)


def choose_camera(rest: np.ndarray, frames: list[np.ndarray], elevation: float = 20.0, azimuth: float = 0.0,
                  margin: float = 0.06) -> Camera:
    """The camera of a run: ``rest`` (nv, 3) vertices as given, ``frames`` the deformed vertices
    (nv, 3) of the frames drawn; view angles [deg] relative to the chosen axes (see the module docs)."""
    disp = np.concatenate([x - rest for x in frames]) if frames else np.zeros((1, 3))
    extent = np.ptp(rest, axis=0)
    size = max(float(extent.max()), 1e-300)
    if np.abs(disp).max() > 1e-9 * size:
        # the principal direction of every displacement of every frame drawn
        d = np.linalg.svd(disp, full_matrices=False)[2][0]
        a = int(np.argmax(np.abs(d)))
    else:
        a = 2
    others = [i for i in range(3) if i != a]
    b = min(others, key=lambda i: extent[i])  # look along the thinnest other axis
    eye = np.eye(3)
    up, depth = eye[a], eye[b]
    side = np.cross(up, depth)  # so that (side, up, depth) is right-handed
    w = _direction(up, depth, -side, elevation, azimuth)
    right = np.cross(up, w)
    right /= np.linalg.norm(right)
    up_s = np.cross(w, right)
    pts = np.concatenate([rest, *frames]) if frames else rest
    s = np.stack([pts @ right, pts @ up_s], axis=1)
    lo, hi = s.min(axis=0), s.max(axis=0)
    pad = margin * max(float(np.max(hi - lo)), 1e-300)
    return Camera(right, up_s, w, lo - pad, hi + pad)


class Renderer:
    """Draws the pictures of one run: the camera, the ghost of the rest shape, the colour scale and
    the frame are drawn once (then kept as the background); each picture adds the deformed shape
    and its title (matplotlib's Agg canvas, no pyplot).

    rest: (nv, 3) vertices as given; triangles: (nt, 3); umax: the top of the displacement
    colour scale [model units]; size_px: width [pixels] (the height follows the camera's window);
    factor: how much the displacements of the shapes drawn are magnified (the colours show
    the displacement itself).
    """

    def __init__(self, camera: Camera, rest: np.ndarray, triangles: np.ndarray, umax: float, unit: str = "m",
                 size_px: int = 800, factor: float = 1.0):
        from matplotlib import colormaps
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.cm import ScalarMappable
        from matplotlib.collections import PolyCollection
        from matplotlib.colors import Normalize
        from matplotlib.figure import Figure

        self.camera, self.rest, self.triangles, self.factor = camera, rest, triangles, float(factor)
        w, h = camera.hi - camera.lo
        height = int(round(size_px * min(1.0, max(0.45, 0.82 * h / max(w, 1e-300) / 0.78 + 0.14))))
        self.fig = Figure(figsize=(size_px / 100, height / 100), dpi=100)
        self.canvas = FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes((0.03, 0.03, 0.79, 0.84))
        self.norm = Normalize(0.0, umax if umax > 0 else 1.0)
        self.cmap = colormaps["viridis"]
        self._poly = PolyCollection
        g, gf, _ = self._polys(rest)
        ghost = np.clip(np.array([0.8, 0.8, 0.82]) * (0.85 + 0.15 * gf)[:, None], 0, 1)  # opaque: no seams
        self.ax.add_collection(PolyCollection(g, facecolors=ghost, edgecolors=ghost, linewidths=0.3))
        self.ax.set_xlim(camera.lo[0], camera.hi[0])
        self.ax.set_ylim(camera.lo[1], camera.hi[1])
        self.ax.set_aspect("equal", adjustable="box")
        self.ax.set_xticks([])
        self.ax.set_yticks([])
        cax = self.fig.add_axes((0.85, 0.08, 0.025, 0.76))
        fs = max(5.0, 10.0 * size_px / 800)
        bar = self.fig.colorbar(ScalarMappable(norm=self.norm, cmap=self.cmap), cax=cax)
        bar.set_label(f"displacement [{unit}]", fontsize=fs)
        bar.ax.tick_params(labelsize=fs * 0.9)
        self.title = self.fig.text(0.5, 0.94, "", ha="center", va="center", fontsize=fs)
        self.canvas.draw()
        self.background = self.canvas.copy_from_bbox(self.fig.bbox)

    def _polys(self, v: np.ndarray):
        """Screen triangles (nt, 3, 2) far to near, how squarely each faces the viewer (nt,), and
        the order (nt,) of the triangles drawn."""
        s, depth = self.camera.project(v)
        t = self.triangles
        order = np.argsort(depth[t].mean(axis=1), kind="stable")
        n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
        ln = np.linalg.norm(n, axis=1)
        facing = np.abs(n @ self.camera.toward) / np.where(ln > 0, ln, 1.0)
        return s[t][order], facing[order], order

    def picture(self, x: np.ndarray, title: str = "") -> np.ndarray:
        """(size, size, 3) uint8 RGB picture of the deformed vertices ``x`` (nv, 3)."""
        d, facing, order = self._polys(x)
        mag = np.linalg.norm(x - self.rest, axis=1)[self.triangles].mean(axis=1)[order] / self.factor
        colors = self.cmap(self.norm(mag))[:, :3] * (0.6 + 0.4 * facing)[:, None]
        coll = self._poly(d, facecolors=np.clip(colors, 0, 1), edgecolors=(0, 0, 0, 0.08), linewidths=0.2)
        self.ax.add_collection(coll)
        self.canvas.restore_region(self.background)
        self.ax.draw_artist(coll)
        self.title.set_text(title)
        self.fig.draw_artist(self.title)
        image = np.asarray(self.canvas.buffer_rgba())[..., :3].copy()
        coll.remove()
        return image


def _save_png(image: np.ndarray, path) -> None:
    from PIL import Image

    Image.fromarray(image).save(path, format="PNG")


class PngWriter(Writer):
    """Previews of the run's motion: PNG pictures of chosen frames and an animated GIF, drawn at the end."""

    type = "png"
    params = {
        "frames": Param("json", "frame numbers to draw (negative counts from the end)", default=[0, -1],
                        schema={"type": "array", "items": {"type": "integer"}, "minItems": 1}),
        "elevation": Param("number", "view elevation above the plane normal to the screen's up axis (the axis the "
                           "model moves along most)", default=20.0, unit="degree", minimum=-90, maximum=90),
        "azimuth": Param("number", "view azimuth about the up axis, from the model's thinnest other axis",
                         default=0.0, unit="degree"),
        "exaggerate": Param("json", "factor the displacements are drawn magnified by (said in the titles); "
                            "null: 1, or what makes the run's largest displacement 15 % of the model's size "
                            "when it is smaller", default=None, schema={"type": ["number", "null"],
                                                                         "exclusiveMinimum": 0}),
        "size": Param("integer", "width of the pictures (the height follows the view)", default=800,
                      unit="pixel", minimum=64, maximum=8192),
        "animation": Param("boolean", "also write preview.gif, the run as an animation", default=True),
        "animation_frames": Param("integer", "most frames in preview.gif (the run's frames, evenly picked, the "
                                  "first and last included)", default=30, minimum=2, maximum=1000),
        "animation_fps": Param("number", "frames per second of preview.gif", default=10.0, exclusive_minimum=0,
                               maximum=50),
        "animation_size": Param("integer", "width of preview.gif", default=400, unit="pixel",
                                minimum=64, maximum=2048),
    }

    def setup(self) -> None:
        self.mesh = ModelMesh(self.model, self.tessellation_resolution)
        self.store = FrameStore(self)

    def wants(self, frame: int) -> bool:
        return True  # every frame is kept: the camera and the animation need the whole run

    def write(self, frame: int, time: float, q: np.ndarray) -> None:
        self.store.save(frame, time, q)

    @property
    def animation_path(self) -> Path:
        return self.folder / ANIMATION_NAME

    def close(self) -> None:
        """Draw the pictures and the animation from the kept frames, now that the run's motion is known."""
        kept = self.store.frames()
        if not kept:
            return
        cfg = self.config
        count = self.run.last_complete_frame() + 1
        still, missing = [], []
        for k in dict.fromkeys(int(f) for f in cfg["frames"]):
            frame = k if k >= 0 else count + k
            if not 0 <= frame < count:
                missing.append(f"{k} (the run has {count} frames)")
            elif frame not in kept:
                missing.append(f"{k} (frame {frame} was not kept)")
            elif frame not in still:
                still.append(frame)
        pick = np.unique(np.round(np.linspace(0, len(kept) - 1, min(len(kept), cfg["animation_frames"]))).astype(int))
        animated = [kept[i] for i in pick] if cfg["animation"] else []
        drawn = sorted(set(still) | set(animated))
        data = {k: self.store.load(k) for k in drawn}
        rest = self.mesh.rest
        # the camera, the colour scale and the magnification see every kept frame, not only those drawn
        every = {k: self.mesh.vertices(self.store.load(k)[1]) for k in kept}
        umax = max(float(np.linalg.norm(x - rest, axis=1).max()) for x in every.values())
        size = float(np.linalg.norm(np.ptp(rest, axis=0)))
        factor = cfg["exaggerate"]
        if factor is None:
            factor = max(1.0, 0.15 * size / umax) if umax > 0 else 1.0
            factor = float(f"{factor:.2g}")  # a round number for the titles
        factor = float(factor)

        def drawn_shape(x):
            return rest + factor * (x - rest)

        verts = {k: drawn_shape(every[k]) for k in drawn}
        cam = choose_camera(rest, [drawn_shape(x) for x in every.values()], cfg["elevation"], cfg["azimuth"])
        unit = length_unit(self.scene)
        name = (self.scene.get("name") if self.scene is not None else "") or ""
        scaled = f", drawn x{factor:g}" if factor != 1.0 else ""

        def title(k: int) -> str:
            t = data[k][0]
            u = float(np.linalg.norm(every[k] - rest, axis=1).max())
            return f"{name + ': ' if name else ''}frame {k}, t = {t:.4g} s, max |u| = {u:.3g} {unit}{scaled}"

        if still:
            r = Renderer(cam, rest, self.mesh.triangles, umax, unit, cfg["size"], factor)
            for k in still:
                image = r.picture(verts[k], title(k))
                self.run.write_file(self.frame_path(k, ".png"), lambda tmp, im=image: _save_png(im, tmp), frame=k)
        if animated:
            from PIL import Image

            r = Renderer(cam, rest, self.mesh.triangles, umax, unit, cfg["animation_size"], factor)
            images = [Image.fromarray(r.picture(verts[k], title(k))) for k in animated]
            ms = int(round(1000.0 / float(cfg["animation_fps"])))

            def save(tmp):
                images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=ms, loop=0)

            self.run.write_file(self.animation_path, save)
        if missing:
            warnings.warn(f'writer "png": frames not drawn: {", ".join(missing)}', stacklevel=2)
