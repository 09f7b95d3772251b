"""The dataset's PSF map: ``OUT/psf/`` for the recon baselines, once per lens/scene configuration.

For every distinct ``(scene, lens, render defines)`` of a ``trace``/``fast`` job whose lens is
refractive (the thin-plate presets; ``render.psf = true``, the default) the driver traces a band PSF
map and turns it into per-channel PSFs on the capture grid in the space of ``capture_rgb.exr``
(:mod:`simcapture.psf.channels`). The display pose is the scene's nominal one: the pose jitter of
``[variations]`` moves the display, not the lens axis (the optical centre stays the film centre),
and its focus change (yaw, distance; ≤ 1 % of 1200 mm) is not in the map.

Layout::

    OUT/psf/                   the map (one configuration): psf_map.json, psf_NN.exr, psf_record.json
    OUT/psf/<key>/             the same per configuration when a job has several (no OUT/psf/psf_map.json
                               then: recon needs ``--psf OUT/psf/<key>``-style selection by the user)
    OUT/.tmp-psf-*/            a map being written (deleted by the next generate)

``psf_record.json``: the configuration (scene, scene sha256, lens, defines), ``inputs_sha256`` (hash of
everything the map depends on), the settings, the figures (captured energy, times) and ``files``
``{name: {bytes, sha256}}``; :func:`simcapture.dataset.inspection.verify` re-hashes them.

Atomicity and resume: the folder is written under a temporary name, fsynced and renamed into place;
a rerun reuses a map whose record has the same ``inputs_sha256`` and whose files have the recorded
sizes. The driver computes the map itself (seeded, before any sample is dispatched), so its bytes do
not depend on the executor or the worker count.
"""

from __future__ import annotations

import datetime
import json
import os
import shutil
import time
import uuid
from dataclasses import asdict, dataclass
from pathlib import Path

from simcapture import io

from .manifest import files_have_recorded_sizes

__all__ = ["PSF_DIR", "PSF_RECORD", "PSF_TMP_PREFIX", "PSFExportSettings", "psf_configurations", "build_psf_map",
           "export_psf_maps", "psf_records", "verify_psf"]

PSF_DIR = "psf"
PSF_RECORD = "psf_record.json"
PSF_TMP_PREFIX = ".tmp-psf-"
_POSE_KEYS = ("display_x", "display_y", "display_roll", "display_yaw", "display_distance", "noise")


@dataclass(frozen=True)
class PSFExportSettings:
    """Knobs of the exported map (fixed per job; part of ``inputs_sha256``).

    n_fields : PSFs on equally spaced film radii from the axis to the film corner.
    rays_per_psf : rays per traced PSF and band.
    support_energy : energy the kernel should hold (capped by the recon baselines' largest kernel).
    space : ``"capture_rgb"`` (after WB and colour matrix: what the baselines deconvolve) or ``"camera"``.
    seed : RNG seed of the trace.
    """

    n_fields: int = 8
    rays_per_psf: int = 32768
    support_energy: float = 0.999
    space: str = "capture_rgb"
    seed: int = 0


def psf_configurations(specs) -> list[dict]:
    """Distinct ``(method, scene, lens, defines without the pose)`` of ``trace``/``fast`` samples, plan order."""
    seen, out = set(), []
    for s in specs:
        p = s.params
        if p["method"] not in ("trace", "fast"):
            continue
        defines = {k: v for k, v in sorted(p["defines"].items()) if k not in _POSE_KEYS}
        key = json.dumps([p["scene"], p.get("scene_sha256"), defines], sort_keys=True)
        if key in seen:
            continue
        seen.add(key)
        out.append({"scene": p["scene"], "scene_sha256": p.get("scene_sha256"), "lens": p["lens"], "defines": defines})
    return out


def _slug(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in text)[:60]


def build_psf_map(scene: str, defines: dict, settings: PSFExportSettings = PSFExportSettings()):
    """The scene's per-channel PSF map (:class:`simcapture.psf.channels.ChannelPSFMap`) and its inputs.

    Resolves the scene as :class:`simcapture.render.CaptureSession` does (parameters, plan, kept bands,
    display-weighted QE, display white balance and colour matrix), without loading it into Mitsuba.
    Returns ``(cmap, band_map, inputs)``; ``inputs`` is JSON-able. ``None`` for a non-refractive lens.
    """
    from simcapture.camera import get_sensor
    from simcapture.camera.sensitivities import get_camera_sensitivity
    from simcapture.display import display_spectra
    from simcapture.psf.channels import channel_psf_map, display_channel_weighting, trace_band_psf_map
    from simcapture.render.params import resolve_params
    from simcapture.render.scene import plan_scene
    from simcapture.spectral import get_bands, select_bands

    p = resolve_params(scene, dict(defines))
    plan = plan_scene(p)
    if plan.lens.kind != "refractive":
        return None
    lcd = plan.display["lcd"]
    W, H = p.resolution
    cfg = get_sensor("sony_ilce7m2", width_px=W, height_px=H, iso=p.iso, exposure_s=p.exposure_s)
    cam = get_camera_sensitivity(cfg.sensitivity, peak_qe=cfg.peak_qe)
    spec = display_spectra(lcd)
    bands = select_bands((spec.wavelength_nm, spec.white[:, None]), cam.table, get_bands(p.bands)).bands
    # the map's space is the capture's: colour_space (camera_rgb: white-balanced camera RGB, no matrix)
    output = p.isp_output
    weighting = display_channel_weighting(bands, lcd, cfg, space=settings.space, output=output)
    t0 = time.perf_counter()
    band_map = trace_band_psf_map(plan.lens, sensor_z_mm=plan.sensor_z_mm, object_distance_mm=p.display_distance_mm,
                                  film_shape_px=(H, W), pixel_pitch_um=p.pixel_pitch_um,
                                  wavelengths_nm=bands.center_nm, n_fields=settings.n_fields,
                                  rays_per_psf=settings.rays_per_psf, seed=settings.seed,
                                  max_interfaces=max(1, p.max_depth - 1),
                                  exit_aperture_mm=(plan.aperture_z_mm, plan.aperture_diameter_mm),
                                  image_point=plan.image_point(), psf_model=p.psf_model)
    trace_s = time.perf_counter() - t0
    cmap = channel_psf_map(band_map, bands=bands, qe=weighting.qe, white_radiance=weighting.white_radiance,
                           film_shape_px=(H, W), pixel_pitch_um=p.pixel_pitch_um,
                           reference_wavelength_nm=p.focus_wavelength_nm, mix=weighting.mix, space=settings.space,
                           support_energy=settings.support_energy)
    inputs = {"lens": p.lens, "sensor_z_mm": plan.sensor_z_mm, "object_distance_mm": p.display_distance_mm,
              "resolution": [W, H], "pixel_pitch_um": p.pixel_pitch_um, "bands_nm": bands.edges_nm.tolist(),
              "focus_wavelength_nm": p.focus_wavelength_nm, "max_interfaces": max(1, p.max_depth - 1),
              "exit_aperture_mm": [plan.aperture_z_mm, plan.aperture_diameter_mm],
              "wb_gains": weighting.wb_gains.tolist(), "colour_matrix": None if weighting.colour_matrix is None else weighting.colour_matrix.tolist(),
              "settings": asdict(settings), "trace_s": trace_s, "build_s": cmap.info["build_s"],
              **({"psf_model": p.psf_model} if p.psf_model != "geometric" else {})}
    return cmap, band_map, inputs


def _inputs_sha256(conf: dict, settings: PSFExportSettings) -> str:
    return io.sha256_json([conf, asdict(settings)])


def _reusable(folder: Path, inputs_sha: str) -> bool:
    rec_path = folder / PSF_RECORD
    try:
        rec = io.read_json(rec_path)
    except (OSError, ValueError):
        return False
    if rec.get("inputs_sha256") != inputs_sha:
        return False
    return files_have_recorded_sizes(folder, rec.get("files", {}))


def export_psf_maps(out: Path, specs, settings: PSFExportSettings = PSFExportSettings(), *, log=None) -> list[dict]:
    """Write (or reuse) the PSF map of every configuration of ``specs`` under ``out/psf``.

    Returns one entry per configuration: ``{"folder", "reused", "record" | "skipped"}``.
    """
    from .worker import file_digests

    out = Path(out)
    for p in out.glob(f"{PSF_TMP_PREFIX}*"):
        shutil.rmtree(p, ignore_errors=True)
    confs = psf_configurations(specs)
    many = len(confs) > 1
    results = []
    for conf in confs:
        folder = out / PSF_DIR / _slug(f"{Path(conf['scene']).stem}-{conf['lens']}-"
                                      f"{_inputs_sha256(conf, settings)[:8]}") if many else out / PSF_DIR
        inputs_sha = _inputs_sha256(conf, settings)
        if _reusable(folder, inputs_sha):
            results.append({"folder": str(folder), "reused": True, "record": io.read_json(folder / PSF_RECORD)})
            continue
        t0 = time.perf_counter()
        built = build_psf_map(conf["scene"], conf["defines"], settings)
        if built is None:
            results.append({"folder": None, "reused": False, "skipped": f"lens {conf['lens']!r} is not refractive"})
            continue
        cmap, band_map, inputs = built
        tmp = out / f"{PSF_TMP_PREFIX}{uuid.uuid4().hex[:8]}"
        tmp.mkdir(parents=True)
        try:
            from simcapture.psf.channels import write_channel_psf_map

            write_channel_psf_map(tmp, cmap, extra={"lens": conf["lens"], "scene": conf["scene"]})
            files = file_digests(tmp)
            for name in files:
                with open(tmp / name, "rb") as fh:
                    os.fsync(fh.fileno())
            ce = cmap.captured_energy
            record = {"schema": 1, "inputs_sha256": inputs_sha, "configuration": conf, "inputs": inputs,
                      "files": files, "captured_energy_min": float(ce.min()),
                      "captured_energy": ce.tolist(), "half_px": cmap.half_px,
                      "needed_half_px": cmap.info["needed_half_px"],
                      "negative_fraction": cmap.info["negative_fraction"],
                      "field_radius_px": cmap.field_radius_px.tolist(), "space": cmap.space,
                      "time_s": time.perf_counter() - t0,
                      "finished_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="milliseconds")}
            io.write_json(tmp / PSF_RECORD, record)
            io.fsync_dir(tmp)
            if folder.exists():
                shutil.rmtree(folder)      # an older map (other inputs, or incomplete): replaced
            folder.parent.mkdir(parents=True, exist_ok=True)
            os.rename(tmp, folder)
            io.fsync_dir(folder.parent)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        if log:
            log(f"psf map {folder}: captured energy >= {record['captured_energy_min']:.4f}, "
                f"{cmap.psfs.shape[-1]} px kernels, {record['time_s']:.1f} s")
        results.append({"folder": str(folder), "reused": False, "record": record})
    return results


def psf_records(out: Path) -> list[tuple[Path, dict | None]]:
    """``(folder, record or None if unreadable)`` of every PSF map under ``out/psf``."""
    base = Path(out) / PSF_DIR
    if not base.is_dir():
        return []
    folders = [base] + sorted(p for p in base.iterdir() if p.is_dir())
    res = []
    for f in folders:
        if (f / PSF_RECORD).exists():
            try:
                res.append((f, io.read_json(f / PSF_RECORD)))
            except (OSError, ValueError):
                res.append((f, None))
    return res


def verify_psf(out: Path) -> tuple[int, list[str]]:
    """Re-hash every PSF map file against its record; returns ``(files checked, problems)``."""
    out = Path(out)
    checked, problems = 0, []
    for folder, rec in psf_records(out):
        rel = folder.relative_to(out)
        if rec is None:
            problems.append(f"{rel / PSF_RECORD}: unreadable")
            continue
        for name, f in sorted(rec.get("files", {}).items()):
            path = folder / name
            checked += 1
            if not path.is_file():
                problems.append(f"{rel / name}: missing")
                continue
            if path.stat().st_size != f["bytes"]:
                problems.append(f"{rel / name}: {path.stat().st_size} bytes, the PSF record says {f['bytes']}")
                continue
            sha = io.sha256_file(path)
            if sha != f["sha256"]:
                problems.append(f"{rel / name}: sha256 {sha} does not match the PSF record's {f['sha256']}")
    return checked, problems
