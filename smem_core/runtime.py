"""Taichi start-up, done once by the application (CLI, ``smem.build``, a test session).

Library modules never call ``ti.init`` at import time; code that launches a
kernel calls :func:`ensure_taichi` first. The backend is, in order: the
``SMEM_ARCH`` environment variable, the scene's ``runtime.arch`` (given by
:func:`~smem_core.simulation.simulate`), ``cpu``. ``SMEM_THREADS`` sets the CPU
threads. Kernels always run in double precision (f64): a backend or device
without f64, or an arch the machine lacks, is a :class:`~smem_core.errors.SmemError`
(taichi itself would fall back to the CPU silently), and without taichi's fast math:
kernels round as IEEE arithmetic does, each operation as written (no fused multiply-adds, no
reordering), so a kernel that mirrors a numpy computation reproduces it bit for bit. The sparse solves run on
the CPU (SciPy) on every arch; the per-point kernels and the ray caster run on it.
"""
from __future__ import annotations

import contextlib
import io
import os

from .errors import SmemError

#: the taichi backends smem accepts (``gpu``: whichever GPU backend taichi finds)
ARCHS = ("cpu", "cuda", "vulkan", "gpu")

_initialised: str | None = None  # the arch name taichi was started on


class ArchError(SmemError):
    """A backend that cannot be used on this machine (names it and what is available)."""


def requested_arch(scene_arch: str | None = None) -> str:
    """The arch a run uses: ``$SMEM_ARCH``, else ``scene_arch``, else ``cpu`` (lower case, validated)."""
    env = os.environ.get("SMEM_ARCH", "").strip()
    name = (env or scene_arch or "cpu").lower()
    if name not in ARCHS:
        where = "SMEM_ARCH" if env else "runtime.arch"
        raise ArchError(f"{where}={name!r}: not a taichi backend smem runs on; use one of {', '.join(ARCHS)}")
    return name


def available_archs() -> list[str]:
    """The backends this machine can start: ``cpu`` and those of ``cuda``, ``vulkan`` that taichi finds."""
    import taichi as ti

    out = ["cpu"]
    for name in ("cuda", "vulkan"):
        try:
            if ti.lang.misc.is_arch_supported(getattr(ti, name)):
                out.append(name)
        except Exception:  # noqa: BLE001 - a probe that fails means the backend is not usable
            pass
    return out


def current_arch() -> str | None:
    """The arch name taichi was started on by :func:`ensure_taichi` (None: not started yet)."""
    return _initialised


def ensure_taichi(arch: str | None = None) -> None:
    """Initialise taichi with f64 defaults and the offline kernel cache, once per process.

    arch: the scene's ``runtime.arch`` (``$SMEM_ARCH`` wins over it; default ``cpu``).
    A second call asking for another arch than the one taichi runs on raises
    :class:`ArchError` (taichi starts once per process).
    """
    global _initialised
    if _initialised is not None:
        if arch is not None and not os.environ.get("SMEM_ARCH", "").strip():
            name = requested_arch(arch)
            if not _same_arch(name, _initialised):
                raise ArchError(f"runtime.arch={name!r}: taichi already runs on {_initialised} in this process "
                                "(it starts once); run the scene in a new process, or set SMEM_ARCH")
        return
    import taichi as ti

    name = requested_arch(arch)
    if name != "cpu":
        have = available_archs()
        if name == "gpu" and len(have) == 1 or name not in ("gpu", *have):
            raise ArchError(f"arch {name!r}: this machine has no usable {name} backend (taichi finds: "
                            f"{', '.join(have)}); set SMEM_ARCH or runtime.arch to one of those")
    kwargs = dict(arch=getattr(ti, name), default_fp=ti.f64, default_ip=ti.i32, offline_cache=True,
                  fast_math=False)
    threads = os.environ.get("SMEM_THREADS")
    if threads:
        kwargs["cpu_max_num_threads"] = int(threads)  # CPU backend only; the CPU side of a GPU run too
    # ti.init prints "[Taichi] Starting on arch=..." to stdout unconditionally;
    # keep stdout clean for the CLI's JSON output.
    with contextlib.redirect_stdout(io.StringIO()):
        ti.init(**kwargs)
    got = _arch_name(ti.lang.impl.current_cfg().arch)
    if name != "gpu" and not _same_arch(name, got) or name == "gpu" and got == "cpu":
        raise ArchError(f"arch {name!r}: taichi started on {got} instead (it falls back to the CPU when the "
                        f"backend cannot start); available: {', '.join(available_archs())}")
    if got != "cpu":
        _check_f64(got)
    _initialised = got


def _arch_name(arch) -> str:
    n = getattr(arch, "name", str(arch)).lower()
    return "cpu" if n in ("x64", "arm64", "cpu") else n


def _same_arch(a: str, b: str) -> bool:
    return a == b or (a == "gpu" and b != "cpu")


def _check_f64(arch: str) -> None:
    """Raise :class:`ArchError` unless a tiny f64 kernel on ``arch`` keeps f64 precision.

    A device without 64-bit floats (e.g. many Vulkan drivers) either fails to compile
    the kernel or computes in 32 bits; 1 + 2^-40 tells the two apart (f32 rounds it to 1).
    """
    import taichi as ti

    eps = 2.0 ** -40
    try:
        x = ti.field(ti.f64, shape=())

        @ti.kernel
        def probe(e: ti.f64):
            x[None] = 1.0 + e

        probe(eps)
        ok = float(x[None]) - 1.0 == eps
    except Exception as exc:  # noqa: BLE001 - any failure of the probe means no usable f64
        raise ArchError(f"arch {arch!r}: this device has no double precision (a f64 kernel failed: {exc}); "
                        "smem needs f64: use cpu or cuda") from None
    if not ok:
        raise ArchError(f"arch {arch!r}: this device computes f64 in lower precision; smem needs f64: "
                        "use cpu or cuda")
