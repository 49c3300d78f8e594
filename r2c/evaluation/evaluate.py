"""Restoration quality on a camera-shift set, against the nominal (training-camera) render G0.

For every shifted view: the raw shifted image, its re-render into the training camera (``r2c.runtime.reproject``),
the re-render inpainted with OpenCV Telea (the classical baseline), the re-render with its holes copied from a
reference frame of the same scene ("ref-fill", when the set has references; "ref-fill-shaded" after the gate and
shading steps the model's input gets), and the re-render restored by R2C
(``r2c.runtime.Restorer``); a reference-guided model runs with the scene's reference, with an unrelated scene's
reference and with none. Whole-frame metrics, and the same metrics on the re-render's missing pixels only.
"""

from __future__ import annotations

import csv
import io
import math
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from r2c.atomic import atomic_write_bytes, atomic_write_text
from r2c.data.pair_store import encode_png
from r2c.evaluation.metrics import score
from r2c.evaluation.shiftset import ShiftItem, ShiftSet
from r2c.runtime.inpaint import TELEA_RADIUS as TELEA_RADIUS
from r2c.runtime.inpaint import telea as telea
from r2c.runtime.keep_valid import KEEP_VALID_BELOW
from r2c.runtime.pipeline import restore_rendered
from r2c.runtime.reference import MIN_REFERENCE_AGREEMENT, usable_reference
from r2c.runtime.reproject import RUNTIME_INTERPOLATION, RUNTIME_VISIBILITY_CHECK, reproject
from r2c.runtime.restorer import Restorer
from r2c.runtime.shading import DEFAULT_SHADING, ShadingConfig, correct_shading

METHODS = ("raw", "rerender", "telea", "ref-fill", "ref-fill-shaded", "r2c", "r2c-unrelated", "r2c-noref")
# Everything a results folder holds (evaluate + write_reports); `r2c eval` replaces only folders made of these.
RESULT_NAMES = frozenset({"views.csv", "summary.csv", "summary.md", "metrics.png", "grids"})


@dataclass(frozen=True)
class Row:
    """One (view, method) measurement."""

    scene: str
    family: str
    displacement: float
    item: str
    method: str
    psnr: float
    ssim: float
    psnr_missing: float
    ssim_missing: float
    missing_fraction: float


def displacement_bin(displacement: float) -> float:
    """Views are grouped by camera-centre displacement to the nearest 0.1 m: the shift family's protocol steps,
    and comparable bins for the LIBERO-Plus families, whose displacement follows from their angles and scales."""
    return round(round(float(displacement) * 10) / 10, 1)


def ref_fill(image: np.ndarray, missing: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """The re-render (uint8 HxWx3) with its ``missing`` (bool HxW) pixels copied from ``reference`` (uint8 HxWx3,
    a nominal-camera frame of the same scene at another moment): restoration with no learning at all."""
    if reference.shape != image.shape:
        raise ValueError(f"reference {reference.shape} and image {image.shape} must have the same shape")
    return np.where(missing[..., None], reference, image)


def ref_fill_shaded(
    image: np.ndarray, valid: np.ndarray, reference: np.ndarray,
    min_agreement: float = MIN_REFERENCE_AGREEMENT, shading: ShadingConfig | None = DEFAULT_SHADING,
) -> np.ndarray:
    """ref-fill after the same non-learned steps a reference-guided model's input gets: the agreement gate
    (:func:`r2c.runtime.reference.usable_reference`; a refused reference leaves the holes to Telea, as no model is
    involved) and the reference's shading on the valid pixels (None = as re-rendered). So that the table shows
    the learned part of R2C's gain alone. uint8 (H, W, 3) re-render, bool (H, W) valid, uint8 (H, W, 3)
    reference -> uint8 (H, W, 3)."""
    usable = usable_reference(image, valid, reference, min_agreement)[0]
    if usable is None:
        return telea(image, ~valid)
    if shading is not None:
        image = correct_shading(image, valid, usable, shading)
    return ref_fill(image, ~valid, usable)


def restore_outputs(
    restorer: Restorer, image: np.ndarray, valid: np.ndarray, view: ShiftItem,
    min_agreement: float = MIN_REFERENCE_AGREEMENT, fallback: Restorer | None = None,
    shading: ShadingConfig | None = DEFAULT_SHADING, keep_valid_below: float = KEEP_VALID_BELOW,
) -> dict[str, np.ndarray]:
    """The model's methods for one view: ``r2c`` for an image-only model; for a reference-guided one ``r2c`` (the
    scene's first reference; only when the scene has references), ``r2c-unrelated`` (another task's reference;
    only when the set has one) and ``r2c-noref`` (no reference). A model that takes the mask gets ``valid``.
    References pass the same agreement gate as in ``RestorePipeline`` (``usable_reference``): one that does not
    fit the view is not given to the model (``min_agreement`` 0 turns the gate off). With an image-only
    ``fallback`` model, a view left without a usable reference is restored by it, as ``RestorePipeline`` does.
    ``shading``: with a usable reference, the re-render's valid pixels first get its shading
    (:func:`r2c.runtime.shading.correct_shading`, ``RestorePipeline``'s default); None = as re-rendered.
    ``keep_valid_below``: an image-only restoration (the model's or the fallback's) of a view with fewer missing
    pixels than this share keeps the re-render's valid pixels (:func:`r2c.runtime.keep_valid.keep_valid_pixels`,
    ``RestorePipeline``'s default); 0 = the model's output as it is."""
    def run(reference: np.ndarray | None) -> np.ndarray:
        return restore_rendered(restorer, image, valid, reference, fallback=fallback, shading=shading,
                                keep_valid_below=keep_valid_below)[0]

    if "reference" not in getattr(restorer, "inputs", ("image",)):  # duck-typed restorers may predate the inputs
        return {"r2c": run(None)}

    out = {}
    if view.references:
        out["r2c"] = run(usable_reference(image, valid, view.references[0], min_agreement)[0])
    if view.unrelated_reference is not None:
        out["r2c-unrelated"] = run(usable_reference(image, valid, view.unrelated_reference, min_agreement)[0])
    out["r2c-noref"] = run(None)
    return out


def _grid(images: list[np.ndarray]) -> np.ndarray:
    h = images[0].shape[0]
    tiles = [cv2.resize(im, (im.shape[1] * h // im.shape[0], h), interpolation=cv2.INTER_AREA) for im in images]
    return np.concatenate(tiles, axis=1)


def evaluate(
    shiftset: ShiftSet, restorer: Restorer | None, out: Path, grids_per_group: int = 1,
    min_reference_agreement: float = MIN_REFERENCE_AGREEMENT, fallback: Restorer | None = None,
    visibility_check: bool = RUNTIME_VISIBILITY_CHECK,
    interpolation: str = RUNTIME_INTERPOLATION,
    shading: ShadingConfig | None = DEFAULT_SHADING,
    keep_valid_below: float = KEEP_VALID_BELOW,
) -> list[Row]:
    """Evaluate every view of ``shiftset``; writes grids under ``out/grids`` and returns the rows.

    ``min_reference_agreement``: the reference gate of :func:`restore_outputs` (as ``RestorePipeline``'s).
    ``visibility_check``: the re-render drops pixels an unseen surface may hide, as ``RestorePipeline`` does by
    default (:func:`r2c.runtime.visibility.unseen_occlusion`); every method starts from that re-render.
    ``interpolation``: how its pixels get their colour (``RestorePipeline``'s default ``"bilinear"``, or
    ``"nearest"``; :func:`r2c.runtime.reproject`). ``shading``: the reference shading correction a
    reference-guided model's input gets (:func:`restore_outputs`; None = off); the baselines never get it.
    ``keep_valid_below``: image-only restorations of lightly damaged views keep the re-render's valid pixels
    (:func:`restore_outputs`; 0 = off)."""
    rows: list[Row] = []
    grids_done: dict[tuple[str, float], int] = defaultdict(int)
    for view in tqdm(shiftset, total=len(shiftset), desc="eval", unit="view"):
        g0 = view.nominal_rgb
        h, w = g0.shape[:2]
        render = reproject(view.shifted_rgb, view.depth, view.K_src, view.K_dst, view.T_dst_src, (h, w),
                           visibility_check=visibility_check, interpolation=interpolation)
        missing = ~render.valid
        raw = view.shifted_rgb
        if raw.shape != g0.shape:
            raw = cv2.resize(raw, (w, h), interpolation=cv2.INTER_AREA)
        outputs = {"raw": raw, "rerender": render.image, "telea": telea(render.image, missing)}
        if view.references:
            outputs["ref-fill"] = ref_fill(render.image, missing, view.references[0])
            outputs["ref-fill-shaded"] = ref_fill_shaded(
                render.image, render.valid, view.references[0], min_reference_agreement, shading
            )
        if restorer is not None:
            outputs.update(
                restore_outputs(
                    restorer, render.image, render.valid, view, min_reference_agreement, fallback, shading,
                    keep_valid_below,
                )
            )
        for method, image in outputs.items():
            s = score(image, g0, missing)
            rows.append(
                Row(view.scene, view.family, displacement_bin(view.displacement), view.item, method,
                    s.psnr, s.ssim, s.psnr_region, s.ssim_region, float(missing.mean()))
            )
        key = (view.family, displacement_bin(view.displacement))
        if grids_done[key] < grids_per_group:
            grids_done[key] += 1
            name = f"{view.family}_{key[1]:.2f}m_{view.scene}_{view.item}.png".replace("/", "-")
            tiles = [g0, *outputs.values(), *view.references[:1]]  # the reference last, for comparison
            atomic_write_bytes(out / "grids" / name, encode_png(_grid(tiles)))
    return rows


def summarise(rows: list[Row]) -> list[dict[str, object]]:
    """Mean of each metric per (family, displacement, method), in a stable order."""
    groups: dict[tuple[str, float, str], list[Row]] = defaultdict(list)
    for row in rows:
        groups[(row.family, row.displacement, row.method)].append(row)
    order = {m: i for i, m in enumerate(METHODS)}
    summary = []
    for (family, disp, method), items in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1], order[kv[0][2]])):
        entry: dict[str, object] = {"family": family, "displacement": disp, "method": method, "views": len(items)}
        for metric in ("psnr", "ssim", "psnr_missing", "ssim_missing", "missing_fraction"):
            values = [getattr(r, metric) for r in items if not math.isnan(getattr(r, metric))]
            entry[metric] = float(np.mean(values)) if values else float("nan")
        summary.append(entry)
    return summary


def markdown_table(summary: list[dict[str, object]]) -> str:
    """PSNR / SSIM per displacement (rows) and method (columns), whole frame and missing pixels."""
    methods = [m for m in METHODS if any(e["method"] == m for e in summary)]
    lines = []
    for family in sorted({str(e["family"]) for e in summary}):
        lines += [f"### {family}", "", "| displacement (m) | missing % | "
                  + " | ".join(f"{m} PSNR / SSIM" for m in methods) + " | "
                  + " | ".join(f"{m} PSNR / SSIM (missing px)" for m in methods if m != "raw") + " |"]
        lines.append("|" + "---|" * (2 + len(methods) + len(methods) - ("raw" in methods)))
        for disp in sorted({float(e["displacement"]) for e in summary if e["family"] == family}):
            cells = {e["method"]: e for e in summary if e["family"] == family and e["displacement"] == disp}
            miss = 100 * float(next(iter(cells.values()))["missing_fraction"])
            # A method can miss a group (e.g. no unrelated reference for some scenes): its cell reads "-".
            whole = [f"{cells[m]['psnr']:.2f} / {cells[m]['ssim']:.3f}" if m in cells else "-" for m in methods]
            region = [f"{cells[m]['psnr_missing']:.2f} / {cells[m]['ssim_missing']:.3f}" if m in cells else "-"
                      for m in methods if m != "raw"]
            lines.append(f"| {disp:.2f} | {miss:.1f} | " + " | ".join(whole + region) + " |")
        lines.append("")
    return "\n".join(lines)


def write_reports(rows: list[Row], out: Path) -> list[dict[str, object]]:
    """Per-view CSV, summary CSV, markdown table and the metrics-vs-displacement plot."""
    out.mkdir(parents=True, exist_ok=True)
    summary = summarise(rows)
    for name, records in (("views.csv", [asdict(r) for r in rows]), ("summary.csv", summary)):
        if not records:
            continue
        text = io.StringIO()
        writer = csv.DictWriter(text, fieldnames=list(records[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(records)
        atomic_write_text(out / name, text.getvalue())
    atomic_write_text(out / "summary.md", markdown_table(summary))
    _plot(summary, out / "metrics.png")
    return summary


def _plot(summary: list[dict[str, object]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    families = sorted({str(e["family"]) for e in summary})
    fig, axes = plt.subplots(len(families), 2, figsize=(10, 3.6 * len(families)), squeeze=False)
    for row_axes, family in zip(axes, families, strict=True):
        for ax, metric, label in zip(row_axes, ("psnr", "ssim"), ("PSNR (dB)", "SSIM"), strict=True):
            for method in METHODS:
                pts = sorted((float(e["displacement"]), float(e[metric])) for e in summary
                             if e["family"] == family and e["method"] == method)
                if pts:
                    xs, ys = zip(*pts, strict=True)
                    ax.plot(xs, [min(y, 60.0) if metric == "psnr" else y for y in ys], marker="o", label=method)
            ax.set_xlabel("camera displacement (m)")
            ax.set_ylabel(label)
            ax.set_title(f"{family}: {label} against G0")
            ax.grid(alpha=0.3)
            ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
