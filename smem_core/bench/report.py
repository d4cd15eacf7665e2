"""Writing a suite's results: JSON, CSV, a markdown table and PNG plots (matplotlib, Agg).

A result row is a dict (see :mod:`smem_core.bench.harness`); nested keys are
addressed with dots (``"seconds.total"``, ``"errors.volume"``). Plots put one
row key against another on log-log axes, one marker per series (a sweep path
or the FEM peers), optionally only the rows a ``where`` selects, and mark the Pareto front: the rows that no other row beats
in both coordinates (lower is better on both axes).

The results files, the stress suite's and the profiler's too, are written atomically
(:func:`write_text`, :func:`write_rows`): an interrupted run leaves whole files.
"""
from __future__ import annotations

import csv
import json
import math
import os
import secrets
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from ..output import json_safe
from .sweep import format_value


# ---------------------------------------------------------------------- pareto
def pareto_front(x, y) -> np.ndarray:
    """(n,) bool: True for the points not dominated by another one (minimising both x and y).

    Point j dominates point i when ``x_j <= x_i`` and ``y_j <= y_i`` with one of them strict;
    equal points do not dominate each other. Non-finite coordinates are never on the front.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    le = (x[None, :] <= x[:, None]) & (y[None, :] <= y[:, None])  # [i, j]: j at most i in both
    lt = (x[None, :] < x[:, None]) | (y[None, :] < y[:, None])
    dominated = np.any(le & lt & ok[None, :], axis=1)
    return ok & ~dominated


# ---------------------------------------------------------------------- row access
def get(row: dict, key: str, default: Any = None) -> Any:
    """``row["a"]["b"]`` for ``"a.b"``; sweep paths (which contain dots) are looked up in ``row["point"]``,
    then in ``row["settings"]`` (the value the configuration had where its point did not set it),
    descending into a swept object (``"quadrature.grid"`` inside a swept ``"quadrature"``)."""
    for where in ("point", "settings"):
        values = row.get(where, {})
        if key in values:
            return values[key]
        parts = key.split(".")
        for n in range(len(parts) - 1, 0, -1):  # a swept object: "quadrature" for "quadrature.grid"
            head = ".".join(parts[:n])
            if head in values:
                cur = values[head]
                for part in parts[n:]:
                    if not isinstance(cur, dict) or part not in cur:
                        return default
                    cur = cur[part]
                return cur
    cur: Any = row
    for part in key.split("."):
        if isinstance(cur, dict) and part in cur:
            cur = cur[part]
        else:
            return default
    return cur


def flatten(d: dict, prefix: str = "") -> dict:
    """Nested dicts to one level with dotted keys; lists and other values kept (as JSON in CSV)."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and k not in ("point", "settings"):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _number(v) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return math.nan
    return f


# ---------------------------------------------------------------------- files
def write_text(path: Path, text: str) -> None:
    """Write a results file (UTF-8) atomically: into a temporary file beside ``path``, then moved onto it,
    so that an interrupted run leaves the previous file or the new one, never half of one."""
    _write_atomically(path, lambda fh: fh.write(text), newline=None)


def write_rows(path: Path, rows: Iterable[list]) -> None:
    """Write CSV lines (the header first) atomically, as :func:`write_text` does."""
    _write_atomically(path, lambda fh: csv.writer(fh).writerows(rows), newline="")


def _write_atomically(path: Path, write: Callable[[Any], Any], newline: str | None) -> None:
    """``write(file)`` into ``.<name>.<pid>.<random>.tmp`` beside ``path``, then :func:`os.replace` it onto ``path``.

    The temporary file is created as :func:`open` creates one (mode 0o666 less the umask), so the result has
    the permissions a plain write gives it; if ``write`` fails, ``path`` is unchanged and no file is left.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with open(fd, "w", encoding="utf-8", newline=newline) as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_json(path: Path, result: dict) -> None:
    write_text(path, json.dumps(json_safe(result), indent=2) + "\n")


def _csv_cell(v):
    if v is None:
        return ""
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(json_safe(v))
    if isinstance(v, float):
        return repr(v)
    return v


def write_csv(path: Path, rows: list[dict]) -> None:
    """One line per row; sweep paths as their own columns (the configuration's value, set by its sweep
    point or not), then every other key flattened."""
    paths: list[str] = []
    for r in rows:
        for p in list(r.get("point", {})) + list(r.get("settings", {})):
            if p not in paths:
                paths.append(p)
    flat = [flatten({k: v for k, v in r.items() if k not in ("point", "settings")}) for r in rows]
    cols: list[str] = []
    for f in flat:
        for k in f:
            if k not in cols:
                cols.append(k)
    write_rows(path, [paths + cols] + [[_csv_cell(get(r, p)) for p in paths] + [_csv_cell(f.get(c)) for c in cols]
                                       for r, f in zip(rows, flat)])


def _fmt(v, digits=5) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else ""
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        if v == 0:
            return "0"
        if abs(v) >= 1e4 or abs(v) < 1e-3:
            return f"{v:.{digits - 1}e}"
        return f"{v:.{digits}g}"
    return str(v)


def markdown_table(rows: list[dict], columns: list[tuple[str, str]]) -> str:
    """A markdown table of ``(header, row key)`` columns; empty columns are dropped."""
    cols = [(h, k) for h, k in columns if any(get(r, k) is not None for r in rows)]
    lines = ["| " + " | ".join(h for h, _ in cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(get(r, k)).replace("|", "/") for _, k in cols) + " |")
    return "\n".join(lines)


def default_columns(result: dict) -> list[tuple[str, str]]:
    rows = result["rows"]
    stage_keys: list[str] = []
    for r in rows:
        for k in r.get("seconds", {}):
            if k not in stage_keys and k != "total":
                stage_keys.append(k)
    cols = [("configuration", "label"), ("status", "status"), ("DOFs", "sizes.dofs"), ("parts", "sizes.parts"),
            ("quad. points", "sizes.quadrature_points")]
    cols += [(f"{k} (s)", f"seconds.{k}") for k in stage_keys]
    cols += [("total (s)", "seconds.total"), ("step median (s)", "step.median"), ("step IQR (s)", "step.iqr"),
             ("peak RSS (MiB)", "memory.peak_mib"), ("+RSS (MiB)", "memory.increase_mib")]
    value_keys: list[str] = []
    error_keys: list[str] = []
    for r in rows:
        for k, v in r.get("values", {}).items():
            if (k not in value_keys and isinstance(v, (int, float)) and k != "quadrature_points"
                    and k not in r.get("errors", {})):
                value_keys.append(k)
        for k in r.get("errors", {}):
            if k not in error_keys:
                error_keys.append(k)
    cols += [(k, f"values.{k}") for k in value_keys]
    cols += [(f"err {k}", f"errors.{k}") for k in error_keys]
    cols += [("time ratio", "ratio.time"), ("error ratio", "ratio.error"), ("as accurate peer", "ratio.peer"),
             ("time / peer's", "ratio.peer_time"), ("Pareto", "pareto")]
    return cols


def write_markdown(path: Path, result: dict, plots: list[str]) -> None:
    env = result["environment"]
    m, v = env["machine"], env["versions"]
    against = json.dumps(result.get("baseline")) if result.get("baseline") else "the first configuration"
    lines = [f"# Benchmark: {result['suite']}", ""]
    if result.get("description"):
        lines += [result["description"], ""]
    lines += [
        f"- date: {env['date']}; wall time {result['wall_seconds']:.1f} s",
        f"- machine: {m['cpu']}, {m['cores']} cores ({m['usable_cores']} usable), {m['memory_gib']} GiB, "
        f"{m['platform']}, Python {m['python']}, load average {m['load_average_1min']} at the start, "
        f"{m.get('load_average_1min_at_end')} at the end (other work on the machine slows the timings)",
        "- versions: " + ", ".join(f"{k} {val}" for k, val in v.items() if val),
        f"- git commit: {env['git_commit']}",
        f"- threads: {json.dumps(json_safe(env['threads']))}",
        f"- executor: {json.dumps(json_safe(env.get('executor', {'type': 'serial'})))}",
        f"- primary error: {result.get('error') or 'none'}; time for ratios and the Pareto front: "
        f"{result.get('time')}; ratios against: {against}; repeats {result['repeats']}, warm-up builds "
        f"{result['warmup']}; times are medians over the repeats",
        f"- reference: `{json.dumps(json_safe(result['reference']))}`",
        "",
    ]
    if result["rows"]:
        columns = [("configuration", "label"), ("status", "status")] + [tuple(c) for c in result["table"]] \
            if result.get("table") else default_columns(result)
        if env.get("executor", {}).get("type", "serial") != "serial":  # where each configuration ran
            columns = columns + [("host", "machine.hostname"), ("pid", "machine.pid"), ("worker", "machine.worker")]
        lines += ["## Configurations", "", markdown_table(result["rows"], columns), "",
                  "Every measured value, stage time and error is in results.csv and results.json.", ""]
    failed = [r for r in result["rows"] if r["status"] != "ok"]
    if failed:
        lines += ["Not measured:", ""] + [f"- {r['label']}: {r.get('message', '')}" for r in failed] + [""]
    if result.get("peers"):
        peers = result["peers"]
        value_keys = list(dict.fromkeys(k for p in peers for k in p.get("values", {})))
        error_keys = list(dict.fromkeys(k for p in peers for k in p.get("errors", {})))
        time_keys = [k for k in ("assembly", "factor", "static", "modal") if any(k in p["seconds"] for p in peers)]
        cols = [("mesh", "label"), ("tets", "sizes.tetrahedra"), ("DOFs", "sizes.dofs")]
        cols += [(k, f"values.{k}") for k in value_keys] + [(f"err {k}", f"errors.{k}") for k in error_keys]
        cols += [(f"{k} (s)", f"seconds.{k}") for k in time_keys]
        cols += [("peak RSS (MiB)", "memory.peak_mib"), ("Pareto", "pareto")]
        lines += ["## FEM peer (scikit-fem, measured in the same run)", "", markdown_table(peers, cols), ""]
        if result.get("peer_extrapolation"):
            lines += ["Richardson extrapolation of the finest three meshes of each element:", ""]
            for name, ext in result["peer_extrapolation"].items():
                lines.append(f"- {name}: " + ", ".join(
                    f"{k} -> {_fmt(e.get('value'), 6)} (order {_fmt(e.get('order'), 3)})" for k, e in ext.items()))
            lines.append("")
    for note in result.get("notes", []):
        lines.append(f"> {note}")
    if plots:
        lines += ["", "## Plots", ""] + [f"![{p}]({p})" for p in plots]
    write_text(path, "\n".join(lines) + "\n")


# ---------------------------------------------------------------------- plots
_MARKERS = "osD^v<>phX*"


def _short_value(v) -> str:
    """A compact legend text: stage objects by their type only."""
    if isinstance(v, dict) and "type" in v:
        return str(v["type"])
    if isinstance(v, list) and v and all(isinstance(x, dict) and "type" in x for x in v):
        return "+".join(str(x["type"]) for x in v)
    return format_value(v)


def _series_name(row: dict, series) -> str:
    """The legend entry of a row: the peer's series, or ``path=value`` of the ``series`` path(s)."""
    if row.get("kind") == "peer":
        return row.get("series", "FEM")
    if not series:
        return "smem"
    paths = [series] if isinstance(series, str) else list(series)
    return " ".join(f"{p.split('.')[-1]}={_short_value(get(row, p))}" for p in paths)


def selected(row: dict, where: dict | None) -> bool:
    """Whether a row passes a plot's ``where``: for every ``path: [values]`` its value (sweep point,
    then settings, then the row's own keys; None where it has none) is one of the values (as JSON).
    Peer rows always pass."""
    if not where or row.get("kind") == "peer":
        return True
    for path, allowed in where.items():
        value = json.dumps(get(row, path), sort_keys=True)
        if value not in {json.dumps(a, sort_keys=True) for a in allowed}:
            return False
    return True


def plot(path: Path, rows: list[dict], spec: dict) -> bool:
    """One plot (see the module docstring); False when no row has both coordinates. With ``panels`` (a list
    of ``{"x", "xlabel", "pareto", "logx", "title"}``), one panel per entry side by side, sharing the y axis
    and the plot's other keys (the same rows and series in each: error against DOFs and against time)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [{**spec, **p} for p in spec["panels"]] if spec.get("panels") else [spec]
    use = [r for r in rows if r.get("status") == "ok" and (spec.get("peers", True) or r.get("kind") != "peer")
           and selected(r, spec.get("where"))]
    fig, axes = plt.subplots(1, len(panels), figsize=(7.0 * len(panels), 5.0), dpi=110, sharey=True,
                             squeeze=False)
    drawn = [_panel(ax, use, p) for ax, p in zip(axes[0], panels)]
    if not any(drawn):
        plt.close(fig)
        return False
    if len(panels) > 1:
        fig.suptitle(spec.get("title", spec.get("name", "")), fontsize=10)
        for ax, p in zip(axes[0], spec["panels"]):  # the figure has the plot's title, a panel only its own
            ax.set_title(p.get("title", ""), fontsize=9)
        for ax in axes[0][1:]:
            ax.set_ylabel("")
    fig.tight_layout()
    from ..output import atomic_write

    # like the results files: an interrupted run leaves the previous plot or the new one, never half of one
    try:
        atomic_write(path, lambda tmp: fig.savefig(tmp, format=Path(path).suffix.lstrip(".") or "png"), sync=False)
    finally:
        plt.close(fig)
    return True


def _panel(ax, use: list[dict], spec: dict) -> bool:
    """Draw one panel of :func:`plot` on ``ax``; False when no row has both coordinates."""
    xkey = spec["x"]
    ykeys = spec["y"] if isinstance(spec["y"], list) else [spec["y"]]
    series = spec.get("series")
    drawn = False
    for yi, ykey in enumerate(ykeys):
        pts = [(r, _number(get(r, xkey)), _number(get(r, ykey))) for r in use]
        pts = [(r, x, y) for r, x, y in pts if math.isfinite(x) and math.isfinite(y) and x > 0 and y > 0]
        if not pts:
            continue
        drawn = True
        groups: dict[str, list] = {}
        is_peer: dict[str, bool] = {}
        for r, x, y in pts:
            name = _series_name(r, series)
            if len(ykeys) > 1:
                name = f"{ykey} {name}" if name != "smem" else ykey
            groups.setdefault(name, []).append((x, y))
            is_peer[name] = r.get("kind") == "peer"
        for gi, (name, xy) in enumerate(groups.items()):
            xy = sorted(xy)
            joined = spec.get("lines", True) or is_peer[name]  # a peer series is a mesh refinement: joined
            ax.plot([p[0] for p in xy], [p[1] for p in xy], marker=_MARKERS[(gi + yi) % len(_MARKERS)],
                    linestyle="-" if joined else "none", linewidth=0.8, markersize=5, label=name)
        if spec.get("pareto", True) and len(ykeys) == 1:
            xs = np.array([p[1] for p in pts])
            ys = np.array([p[2] for p in pts])
            front = pareto_front(xs, ys)
            order = np.argsort(xs[front])
            ax.plot(xs[front][order], ys[front][order], color="k", linestyle=":", linewidth=1.0, drawstyle="steps-post")
            ax.scatter(xs[front], ys[front], s=110, facecolors="none", edgecolors="k", linewidths=1.2,
                       label="Pareto front", zorder=5)
    if not drawn:
        return False
    if spec.get("logx", True):
        ax.set_xscale("log")
    if spec.get("logy", True):
        ax.set_yscale("log")
    ax.set_xlabel(spec.get("xlabel", xkey))
    ax.set_ylabel(spec.get("ylabel", ", ".join(ykeys)))
    ax.set_title(spec.get("title", spec.get("name", "")), fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    return True
