"""Figures of a closed-loop run, laid out like the paper's (Figs. of section VI).

Every function takes arrays (or a :class:`~thermorust.store.run_store.RunData`) and returns a matplotlib
``Figure``; :func:`save_run_figures` writes the set as PNG. The non-interactive Agg backend is used
so reports render on headless lab PCs and CI.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from thermorust.analysis.metrics import late_mask  # noqa: E402
from thermorust.store.run_store import RunData  # noqa: E402


def _colors(n: int) -> list[tuple[float, float, float, float]]:
    cmap = plt.get_cmap("tab20")
    return [cmap(i % 20) for i in range(n)]


def zone_errors_figure(
    time_s: npt.ArrayLike,
    temperatures_c: npt.ArrayLike,
    reference_c: npt.ArrayLike,
    band_c: float = 10.0,
    settling_time_s: float | None = None,
) -> Figure:
    """Error r_i - T_i(t) of every zone with the +-band (paper: +-10 C)."""
    t = np.asarray(time_s, dtype=float)
    err = np.asarray(reference_c, dtype=float) - np.asarray(temperatures_c, dtype=float)
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    for z, c in zip(range(err.shape[1]), _colors(err.shape[1]), strict=False):
        ax.plot(t, err[:, z], color=c, lw=1.1, label=f"Z{z + 1}")
    ax.axhline(band_c, color="k", ls="--", lw=0.9)
    ax.axhline(-band_c, color="k", ls="--", lw=0.9, label=f"\u00b1{band_c:g} \u00b0C")
    ax.axhline(0.0, color="0.6", lw=0.6)
    if settling_time_s is not None:
        ax.axvline(settling_time_s, color="tab:red", ls=":", lw=1.0, label=f"settled {settling_time_s:g} s")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("error $r - T$ [\u00b0C]")
    ax.set_title("Zone errors")
    ax.grid(alpha=0.3)
    ax.legend(ncol=6, fontsize=7, loc="upper right")
    return fig


def zone_error_zoom_figure(
    time_s: npt.ArrayLike, temperatures_c: npt.ArrayLike, reference_c: npt.ArrayLike, after_s: float = 1000.0
) -> Figure | None:
    """The same errors from ``after_s`` on, where the steady-state metrics are taken."""
    t = np.asarray(time_s, dtype=float)
    late = late_mask(t, after_s)
    if not np.any(late):
        return None
    err = np.asarray(reference_c, dtype=float) - np.asarray(temperatures_c, dtype=float)
    fig, ax = plt.subplots(figsize=(8, 3.5), constrained_layout=True)
    for z, c in zip(range(err.shape[1]), _colors(err.shape[1]), strict=False):
        ax.plot(t[late], err[late, z], color=c, lw=1.1, label=f"Z{z + 1}")
    ax.axhline(0.0, color="0.6", lw=0.6)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("error $r - T$ [\u00b0C]")
    ax.set_title(f"Zone errors after {after_s:g} s")
    ax.grid(alpha=0.3)
    ax.legend(ncol=8, fontsize=7)
    return fig


def heater_inputs_figure(time_s: npt.ArrayLike, powers_w: npt.ArrayLike, p_max_w: float = 500.0) -> Figure:
    """Heater commands (held over each sample, drawn as steps) within [0, P_max]."""
    t = np.asarray(time_s, dtype=float)
    p = np.asarray(powers_w, dtype=float)
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    for h, c in zip(range(p.shape[1]), _colors(p.shape[1]), strict=False):
        ax.step(t, p[:, h], where="post", color=c, lw=1.0, label=f"H{h + 1}")
    ax.set_ylim(-0.03 * p_max_w, 1.05 * p_max_w)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("heater power [W]")
    ax.set_title("Heater inputs")
    ax.grid(alpha=0.3)
    ax.legend(ncol=8, fontsize=7, loc="lower right")
    return fig


def temperatures_figure(time_s: npt.ArrayLike, temperatures_c: npt.ArrayLike, reference_c: npt.ArrayLike) -> Figure:
    """Zone temperatures against their references (dashed)."""
    t = np.asarray(time_s, dtype=float)
    y = np.asarray(temperatures_c, dtype=float)
    r = np.asarray(reference_c, dtype=float)
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    for z, c in zip(range(y.shape[1]), _colors(y.shape[1]), strict=False):
        ax.plot(t, y[:, z], color=c, lw=1.1, label=f"Z{z + 1}")
        ax.plot(t, r[:, z], color=c, lw=0.8, ls="--")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("zone temperature [\u00b0C]")
    ax.set_title("Zone temperatures (dashed: references)")
    ax.grid(alpha=0.3)
    ax.legend(ncol=8, fontsize=7, loc="lower right")
    return fig


def sheet_maps_figure(snapshots: Sequence[tuple[float, npt.ArrayLike]], title: str) -> Figure:
    """Temperature maps of the sheet at the stored times (paper: 100, 200 and 900 s), one colour scale."""
    n = len(snapshots)
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.6), constrained_layout=True, squeeze=False)
    fields = [np.asarray(f, dtype=float) for _, f in snapshots]
    lo = min(float(np.min(f)) for f in fields)
    hi = max(float(np.max(f)) for f in fields)
    im = None
    for ax, (t, _), f in zip(axes[0], snapshots, fields, strict=False):
        im = ax.imshow(f, origin="lower", cmap="inferno", vmin=lo, vmax=hi, aspect="auto")
        ax.set_title(f"t = {t:g} s")
        ax.set_xticks([])
        ax.set_yticks([])
    assert im is not None
    fig.colorbar(im, ax=list(axes[0]), label="\u00b0C", shrink=0.9)
    fig.suptitle(title)
    return fig


def save_run_figures(
    run: RunData, out_dir: str | Path, p_max_w: float = 500.0, settling_time_s: float | None = None
) -> dict[str, Path]:
    """Write the run's figures into ``out_dir``; returns {figure name: path}."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}

    def save(name: str, fig: Figure | None) -> None:
        if fig is None:
            return
        path = out / f"{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written[name] = path

    if run.n_samples:
        save(
            "zone_errors",
            zone_errors_figure(run.time_s, run.temperatures_c, run.reference_c, settling_time_s=settling_time_s),
        )
        save("zone_errors_after_1000s", zone_error_zoom_figure(run.time_s, run.temperatures_c, run.reference_c))
        save("heater_inputs", heater_inputs_figure(run.time_s, run.powers_w, p_max_w))
        save("zone_temperatures", temperatures_figure(run.time_s, run.temperatures_c, run.reference_c))
    by_kind: dict[str, list[tuple[float, npt.NDArray[np.float32]]]] = {}
    for t, kind, field in run.snapshots:
        by_kind.setdefault(kind, []).append((t, field))
    titles = {"camera_c": "Sheet temperature seen by the IR camera", "sheet_c": "Simulated sheet temperature"}
    for kind, snaps in by_kind.items():
        save(f"sheet_maps_{kind.removesuffix('_c')}", sheet_maps_figure(snaps, titles.get(kind, kind)))
    return written
