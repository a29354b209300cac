"""Figures of a stored result, PNG or SVG (matplotlib, Agg/SVG canvases; no pyplot, so safe in
threads and processes).

- velocity: projectile speed (m/s) and contact force (kN) against time (µs), a legend, and a
  marker at the time the stop rule decided the outcome (or the cap, undecided).
- energy: the ledger terms the sheet holds or dissipated, stacked against time (J, µs), with the
  projectile's loss of kinetic energy they must add up to (the gap is the balance error).
- snapshot k: plate damage at that time, a top view and a section through the impact axis (the
  lattice layer nearest the y = 0 plane) at equal aspect or with its vertical exaggeration in its
  title, axes in mm, damage colour scale fixed at 0..1. The axes are grey where there is no
  material, a colour the damage map (viridis) never takes, so broken points never pass for holes.
PNG sizes are fixed so clients can lay them out: VELOCITY_SIZE, ENERGY_SIZE and SNAPSHOT_SIZE
(width, height) px. SVGs have the same layout (1 px = 1/100 in); their point clouds are embedded
rasters at RASTER_DPI, the rest is vector, and their text is text (svg.fonttype none: editable,
searchable). Options (Figure options: the routes' ?width_in=&dpi=&scheme=): a width in inches
(the height keeps the aspect), the resolution, and a dark scheme (the lab page's dark mode).
Every file names its scene (hash and canonical JSON), the engine version and the result's date in
its metadata (PNG text chunks, SVG Dublin Core).
"""
from __future__ import annotations

import functools
import io
import json
import os
import threading
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import h5py
import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Patch
from matplotlib.typing import RcKeyType

from engine.columns import HISTORY_UNITS, LEDGER_TERMS, LEDGER_UNIT, column
from engine.io.hdf5 import mirror_to_full, read_history, read_result, read_snapshot

DPI = 100
RASTER_DPI = 200               # point clouds inside an SVG
VELOCITY_SIZE = (900, 500)     # px
ENERGY_SIZE = (900, 500)       # px
SNAPSHOT_SIZE = (1200, 520)    # px
MEDIA_TYPES = {"png": "image/png", "svg": "image/svg+xml"}
KINDS = ("velocity", "energy", "snapshot")
NO_MATERIAL = "0.6"            # axes background: mid grey, outside viridis
CLAMP = "0.88"                 # the clamped ring: light grey
DAMAGE_CMAP = "viridis"        # dark purple (intact) to yellow (broken), no greys
# the ledger's colours, by the engine's names (engine.columns.LEDGER_TERMS); presentation, so here.
# The lab page's are the same, by the terms' place in the engine's order (static/lab.css --e0..--e5),
# and it takes the names from GET /jobs/{id}/velocity (labels): tested in the browser
LEDGER_COLOURS = {"ke_projectile": "#1f77b4", "ke_plate": "#9467bd", "elastic": "#2ca02c", "plastic": "#ff7f0e",
                  "broken": "#d62728", "contact_loss": "#8c564b"}
# the ledger's terms in the engine's order: history column -> (label, colour), labels the engine's
LEDGER_STYLE = {k: (column(k).label, LEDGER_COLOURS[k]) for k in LEDGER_TERMS}
# the sheet's ledger terms, bottom to top of the energy figure: (history column, label)
SHEET_STACK = ("elastic", "plastic", "broken", "ke_plate", "contact_loss")
LEDGER = tuple((k, LEDGER_STYLE[k][0]) for k in SHEET_STACK)
WIDTH_IN = (1.0, 20.0)  # the range of ?width_in=, inches
DPI_RANGE = (50, 600)   # the range of ?dpi=
SCHEMES = ("light", "dark")
# the dark scheme: the lab page's dark colours (static/lab.css), the damage map and greys unchanged
DARK: dict[RcKeyType, Any] = {"figure.facecolor": "#16181d", "savefig.facecolor": "#16181d", "axes.facecolor": "#16181d",
        "text.color": "#e4e6eb", "axes.labelcolor": "#e4e6eb", "axes.edgecolor": "#9aa0aa",
        "xtick.color": "#c9ccd2", "ytick.color": "#c9ccd2", "grid.color": "#5a5f69",
        "legend.facecolor": "#23262d", "legend.edgecolor": "#5a5f69"}


@dataclass(frozen=True)
class Options:
    """How a figure is drawn: width in inches (None: the fixed pixel size), resolution, scheme."""
    width_in: float | None = None
    dpi: int | None = None
    scheme: str = "light"

    def suffix(self) -> str:
        """The part of the cached file's name that tells these options apart ("" for the defaults)."""
        parts = ([f"w{self.width_in:g}"] if self.width_in else []) + ([f"d{self.dpi}"] if self.dpi else []) \
            + (["dark"] if self.scheme == "dark" else [])
        return "".join(f"-{p}" for p in parts)


DEFAULT = Options()
NICE_EXAGGERATIONS = (1, 2, 5, 10, 20, 50, 100)


_options = threading.local()  # the Options of the figure being drawn (render() sets them)


def _figure(size: tuple) -> Figure:
    opt = getattr(_options, "value", DEFAULT)
    w, h = size[0] / DPI, size[1] / DPI
    if opt.width_in:  # the layout is in figure fractions: only the size changes
        w, h = opt.width_in, opt.width_in * h / w
    fig = Figure(figsize=(w, h), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def provenance(h5_path: str | os.PathLike) -> dict:
    """Scene hash and JSON, engine version and the result's date (its file's creation attribute,
    else its modification time): what the figure's metadata name."""
    with h5py.File(h5_path, "r") as f:
        summary, scene = json.loads(f.attrs["summary"]), str(f.attrs["scene"])
        created = f.attrs.get("created")
        version = f.attrs.get("engine_version", summary.get("engine_version"))
    if created is None:
        created = datetime.fromtimestamp(os.stat(h5_path).st_mtime, timezone.utc).isoformat(timespec="seconds")
    return {"scene_hash": summary.get("scene_hash"), "scene": scene, "engine_version": str(version),
            "date": str(created)}


def _bytes(fig: Figure, fmt: str, meta: dict | None = None, title: str = "") -> bytes:
    opt = getattr(_options, "value", DEFAULT)
    meta = meta or {}
    creator = f"pdimpact {meta.get('engine_version', '')}".strip()
    buf = io.BytesIO()
    if fmt == "png":  # no bbox 'tight': keep the advertised pixel size
        info = {"Title": title, "Software": creator, "Creation Time": meta.get("date"),
                "Source": f"scene {meta.get('scene_hash')}", "Description": meta.get("scene")}
        fig.savefig(buf, format="png", dpi=opt.dpi or DPI, metadata={k: v for k, v in info.items() if v})
    else:  # the result's date, not now: the same result gives the same file
        info = {"Title": title, "Creator": creator, "Date": meta.get("date"),
                "Identifier": f"scene {meta.get('scene_hash')}", "Description": meta.get("scene")}
        with matplotlib.rc_context({"svg.fonttype": "none", "svg.hashsalt": "pdimpact"}):
            fig.savefig(buf, format="svg", dpi=opt.dpi or RASTER_DPI,
                        metadata={k: (v or None) for k, v in info.items()})
    return buf.getvalue()


def _us(t: float) -> str:
    return f"{t * 1e6:.1f} µs"


def _decided_label(s: dict) -> str:
    if s.get("decided", True) and s.get("decided_time") is not None:
        return f"decided: {s['outcome']} at {_us(s['decided_time'])}"
    return f"undecided at the cap ({_us(s['simulated_time'])})"


def _mark_decided(ax, s: dict) -> None:
    """Vertical line at the decided time (or the cap, undecided), in the legend."""
    t = s["decided_time"] if s.get("decided", True) and s.get("decided_time") is not None else s["simulated_time"]
    dark = getattr(_options, "value", DEFAULT).scheme == "dark"
    ax.axvline(t * 1e6, color="0.75" if dark else "0.25", lw=1.2, ls="--", label=_decided_label(s))


def _title(s: dict) -> str:
    if s.get("decided", True):
        u = s.get("residual_velocity_uncertainty")
        head = f"{s['outcome']}, residual {s['residual_velocity']:.1f}" + (f" ± {u:.1f}" if u else "") + " m/s"
    else:
        head = f"UNDECIDED at the cap: speed {s['residual_velocity']:.1f} m/s, provisional"
    return f"{s['nose']} nose at {s['impact_velocity']:g} m/s: {head}"


def _axis(name: str, unit: str | None = None) -> str:
    """The engine's label of a history column and its unit, or the unit it is drawn in (µs, kN)."""
    return f"{column(name).label} ({unit or HISTORY_UNITS[name]})"


def velocity(h5_path: str | os.PathLike, fmt: str = "png") -> bytes:
    s, h = read_history(h5_path)  # the figures of the history need no point fields
    t_us = h["time"] * 1e6
    fig = _figure(VELOCITY_SIZE)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(t_us, h["velocity"], color="tab:blue", lw=2, label=_axis("velocity"))
    ax.set_xlabel(_axis("time", "µs"))
    ax.set_ylabel(f"velocity ({HISTORY_UNITS['velocity']})", color="tab:blue")
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    ax2.plot(t_us, h["contact_force"] / 1e3, color="tab:red", lw=1, alpha=0.8, label=_axis("contact_force", "kN"))
    ax2.set_ylabel(_axis("contact_force", "kN"), color="tab:red")
    _mark_decided(ax, s)
    lines = ax.get_legend_handles_labels()
    more = ax2.get_legend_handles_labels()
    # on the twin axes, drawn last: the force curve never covers it
    ax2.legend(lines[0] + more[0], lines[1] + more[1], loc="upper right", framealpha=0.9)
    ax.set_title(_title(s))
    fig.subplots_adjust(left=0.09, right=0.9, top=0.9, bottom=0.11)
    return _bytes(fig, fmt, provenance(h5_path), "projectile velocity and contact force: " + _title(s))


def energy(h5_path: str | os.PathLike, fmt: str = "png") -> bytes:
    """The sheet's ledger terms stacked, against what the projectile lost: the energy balance."""
    stored = read_result(h5_path, snapshots=False)  # the scene too: the projectile's mass
    h, s = stored.history, stored.summary
    t_us = h["time"] * 1e6
    terms = [(k, label) for k, label in LEDGER if k in h]
    fig = _figure(ENERGY_SIZE)
    ax = fig.add_subplot(1, 1, 1)
    ax.stackplot(t_us, *[h[k] for k, _ in terms], labels=[label for _, label in terms],
                 colors=[LEDGER_STYLE[k][1] for k, _ in terms], alpha=0.85, lw=0)
    e0 = 0.5 * float(stored.scene["projectile"]["mass"]) * float(s["impact_velocity"]) ** 2  # 1/2 M v0^2
    ax.plot(t_us, e0 - h["ke_projectile"], color=matplotlib.rcParams["text.color"], lw=1.2, ls=":",
            label="projectile's loss of kinetic energy")
    _mark_decided(ax, s)
    ax.set_xlabel(_axis("time", "µs"))
    ax.set_ylabel(f"energy ({LEDGER_UNIT})")
    ax.set_xlim(t_us[0], 1.02 * t_us[-1])  # room for the decided marker at the end
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()  # the stack top first, as drawn
    order = list(range(len(terms)))[::-1] + list(range(len(terms), len(labels)))
    ax.legend([handles[i] for i in order], [labels[i] for i in order], loc="upper left", framealpha=0.9,
              fontsize="small")
    err = s.get("energy_balance_error_max")
    worst = "" if err is None else f"; worst balance error {100 * err:.2g} % of it"
    ax.set_title(f"energy the sheet took, of {e0:.3g} J impact energy{worst}")
    fig.subplots_adjust(left=0.09, right=0.97, top=0.9, bottom=0.11)
    return _bytes(fig, fmt, provenance(h5_path), f"energy ledger: {_title(s)}")


def _exaggeration(x_span: float, z_span: float, box_w: float, box_h: float) -> int:
    """The largest nice factor by which z can be stretched and the section still fit its box."""
    fit = (x_span * box_h / box_w) / max(z_span, 1e-12)  # times the z range fits at equal aspect
    return max(n for n in NICE_EXAGGERATIONS if n <= max(fit, 1.0))


def _layer_z_range(h5_path, layer: np.ndarray, sym: str) -> tuple[float, float]:
    """Lowest and highest z of the section's points over all snapshots, m (every snapshot's PNG
    asks: read once per file and process, positions only)."""
    stat = os.stat(h5_path)
    return _z_range(str(h5_path), stat.st_mtime_ns, stat.st_size, layer.tobytes(), sym)


@functools.lru_cache(maxsize=32)
def _z_range(path: str, _mtime_ns: int, _size: int, layer_bytes: bytes, sym: str) -> tuple[float, float]:
    layer = np.frombuffer(layer_bytes, dtype=bool)
    lo, hi = np.inf, -np.inf
    with h5py.File(path, "r") as f:
        for k in f["snapshots"]:
            pos, _ = mirror_to_full(f["snapshots"][k]["position"][()], None, sym)
            z = pos[layer, 2]
            lo, hi = min(lo, float(z.min())), max(hi, float(z.max()))
    return lo, hi


def snapshot(h5_path: str | os.PathLike, k: int, fmt: str = "png") -> bytes:
    """Raises KeyError for a snapshot index the file does not hold."""
    stored = read_result(h5_path, snapshots=False)
    snap = read_snapshot(h5_path, k)
    assert snap.position is not None  # read_snapshot reads the fields (only read_result may skip them)
    s, sym = stored.summary, stored.symmetry
    pos, dmg = mirror_to_full(snap.position, snap.damage, sym)
    ref, _ = mirror_to_full(stored.reference, None, sym)
    clamped = np.tile(stored.fixed, len(ref) // len(stored.reference)).astype(bool)
    dx = float(s["dx"])
    mm = 1e3
    fig = _figure(SNAPSHOT_SIZE)
    top = fig.add_axes((0.05, 0.17, 0.36, 0.70))
    sec = fig.add_axes((0.47, 0.17, 0.42, 0.70))
    cax = fig.add_axes((0.92, 0.17, 0.015, 0.70))
    extent = float(np.max(np.abs(ref[:, :2]))) * mm + dx * mm
    side_pt = top.bbox.width / (2 * extent / (dx * mm)) * 72 / DPI  # a marker about one lattice cell wide
    free = ~clamped
    order = np.flatnonzero(free)[np.argsort(dmg[free], kind="stable")]  # damaged points drawn last, on top
    style: dict[str, Any] = dict(vmin=0.0, vmax=1.0, cmap=DAMAGE_CMAP, marker="s", linewidths=0, rasterized=True)
    for ax in (top, sec):
        ax.set_facecolor(NO_MATERIAL)
    sc = top.scatter(pos[order, 0] * mm, pos[order, 1] * mm, c=dmg[order], s=max(0.5, side_pt ** 2), **style)
    top.scatter(pos[clamped, 0] * mm, pos[clamped, 1] * mm, color=CLAMP, s=max(0.5, side_pt ** 2), marker="s",
                linewidths=0, rasterized=True)
    top.set_aspect("equal")
    top.set_xlim(-extent, extent)
    top.set_ylim(-extent, extent)
    top.set_xlabel("x (mm)")
    top.set_ylabel("y (mm)")
    top.set_title("top view (all layers)")
    # section: the first row of points at or above the impact axis, in the lattice's frame
    # (Scene.model_axis: the impact point plus the registration shift)
    scene = stored.scene
    y_axis = float(scene["projectile"].get("axis_y", 0.0)) + float(scene["numerics"].get("registration", [0, 0])[1]) * dx
    row = float(ref[ref[:, 1] >= y_axis - 1e-9 * dx, 1].min())
    layer = np.abs(ref[:, 1] - row) < 0.25 * dx
    # the section's z range over every snapshot of the run: one frame and scale on the whole slider
    z_lo, z_hi = _layer_z_range(h5_path, layer, sym)
    z_lo, z_hi = z_lo * mm - dx * mm, z_hi * mm + dx * mm
    n = _exaggeration(2 * extent, z_hi - z_lo, sec.bbox.width, sec.bbox.height)
    half_z = extent * sec.bbox.height / sec.bbox.width / n
    zc = 0.5 * (z_lo + z_hi)
    sec.set_xlim(-extent, extent)
    sec.set_ylim(zc - max(half_z, 0.5 * (z_hi - z_lo)), zc + max(half_z, 0.5 * (z_hi - z_lo)))
    sec.set_aspect(n, adjustable="datalim")
    side_sec = sec.bbox.width / (2 * extent / (dx * mm)) * 72 / DPI
    lf, lc = layer & free, layer & clamped
    sec.scatter(pos[lf, 0] * mm, pos[lf, 2] * mm, c=dmg[lf], s=max(2.0, side_sec ** 2), **style)
    sec.scatter(pos[lc, 0] * mm, pos[lc, 2] * mm, color=CLAMP, s=max(2.0, side_sec ** 2), marker="s",
                linewidths=0, rasterized=True)
    sec.set_xlabel("x (mm)")
    sec.set_ylabel("z (mm)")
    where = "y = 0" if y_axis == 0.0 else f"y = {y_axis * mm:g} mm"
    sec.set_title(f"section {where} (impact axis), " + ("equal aspect" if n == 1 else f"z exaggerated ×{n}"))
    sec.grid(alpha=0.3)
    cb = fig.colorbar(sc, cax=cax)
    cb.set_label("damage (-): 0 intact, 1 all bonds broken")
    fig.legend(handles=[Patch(color=NO_MATERIAL, label="no material (hole, outside)"),
                        Patch(color=CLAMP, label="clamped ring")],
               loc="lower center", ncols=2, frameon=False, bbox_to_anchor=(0.5, 0.0))
    title = f"damage at t = {_us(snap.time)} ({s['nose']} nose, {s['impact_velocity']:g} m/s; {_decided_label(s)})"
    fig.suptitle(title)
    return _bytes(fig, fmt, provenance(h5_path), title)


def render(kind: str, fmt: str, h5_path: str | os.PathLike, k: int | None = None,
           options: Options = DEFAULT) -> bytes:
    """One figure: kind in KINDS, fmt in MEDIA_TYPES (k: the snapshot index), drawn with options."""
    if fmt not in MEDIA_TYPES:
        raise ValueError(f"format {fmt!r} is not one of {', '.join(MEDIA_TYPES)}")
    if kind not in KINDS:
        raise ValueError(f"figure {kind!r} is not one of {', '.join(KINDS)}")
    if kind == "snapshot" and k is None:
        raise ValueError("a snapshot figure needs the snapshot's index k")
    if options.scheme not in SCHEMES:
        raise ValueError(f"scheme {options.scheme!r} is not one of {', '.join(SCHEMES)}")
    _options.value = options
    try:  # rcParams are read as the artists are made: the scheme holds for the whole drawing
        with matplotlib.rc_context(DARK if options.scheme == "dark" else None):
            if kind == "velocity":
                return velocity(h5_path, fmt)
            if kind == "energy":
                return energy(h5_path, fmt)
            return snapshot(h5_path, int(k or 0), fmt)
    finally:
        _options.value = DEFAULT


def cached_figure(path: Path, make) -> bytes:
    """The figure at path (PNG or SVG), rendering it with make() the first time (written atomically)."""
    if path.exists():
        return path.read_bytes()
    data = make()
    tmp = path.with_name(f"{path.name}.{os.getpid()}.{threading.get_ident()}.part")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except OSError:  # a full disk: serve the picture anyway, render it again next time
        tmp.unlink(missing_ok=True)
    return data
